"""Generate the simulated datasets (`make data`): demonstrations and captioned video.

    python experiments/make_data.py preset=default out=data what=demos,video \
        [overwrite=false] [progress=true] [demos=N] [tokenizer=CHECKPOINT] [any DataConfig
        key, e.g. demos.singles_per_variant=4 batch=16 video.unachieved=generic]

demos=N asks for about N demonstrations (episodes) over the config's variants: 80% of them from
single-task rollouts, 20% from 5-task chains (which also teach the chain-only tasks), e.g.
`make data PRESET=large ARGS="demos=20000 what=demos"` (gr2jax.data.generate.demo_counts).

Writes <out>/demos_<preset>/ and <out>/video_<preset>/ (gr2jax/data/generate.py; format in
docs/data_format.md). tokenizer=CHECKPOINT (e.g. checkpoints/tokenizer_default) also encodes
every frame in the same pass and writes each dataset's token store beside it, where training
finds it (<dataset>_tokens_<run>_<step>_<hash>/): no separate tokenize step.
A finalized dataset of the same config hash is skipped; an interrupted
run resumes where it stopped. Presets: default (a few minutes on a 2-core CPU) and large (GPU).
Exit status 2: an option or path that is wrong (the message says what was expected); 1: no
successful rollout to write.
"""

import dataclasses
import sys

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax import cli
from gr2jax.config import ConfigError, describe_fields
from gr2jax.data.generate import DataConfig, get_data_config, make_data, with_demo_count


@dataclasses.dataclass(frozen=True)
class Options:
    preset: str = "default"  # the DataConfig preset: default (a CPU's minutes) or large (GPU)
    out: str = "data"  # writes <out>/demos_<preset>/ and <out>/video_<preset>/
    what: tuple[str, ...] = ("demos", "video")
    overwrite: bool = False  # regenerate a finished dataset of the same config hash
    progress: bool = True  # a progress bar (false: a plain line every 30 s)
    demos: int | None = None  # about N demonstrations (80% singles, 20% from 5-task chains)
    # A tokenizer checkpoint: every frame encoded in the same pass, each dataset's token store
    # written beside it ("" = none)
    tokenizer: str = ""

    def __post_init__(self):
        bad = [w for w in self.what if w not in ("demos", "video")]
        if bad or not self.what:
            raise ConfigError(f"what={','.join(self.what)}: expected demos and/or video")


def parse(argv: list[str]) -> tuple[Options, DataConfig]:
    """(the program's options, the DataConfig); every other key is a DataConfig override."""
    args, overrides = cli.parse(Options(), argv, rest=True)
    return args, data_config(args, overrides)


def data_config(args: Options, overrides: list[str]) -> DataConfig:
    cfg = get_data_config(args.preset, overrides)
    if args.demos is not None:  # a size: about N demonstrations, split as demo_counts says
        cfg = with_demo_count(cfg, args.demos)
    return cfg


def config_help(argv) -> str:
    preset = next((a.partition("=")[2] for a in argv if a.startswith("preset=")), "default")
    keys = describe_fields(get_data_config(preset, []))
    return f"DataConfig keys (preset {preset!r}, dotted for demos./video.):\n{keys}"


def main(argv: list[str]) -> int:
    def job(args: Options, overrides: list[str]) -> int:
        return run(args, data_config(args, overrides))

    return cli.main("make_data", __doc__, Options(), job, argv, rest=True, config_help=config_help)


def run(args: Options, cfg: DataConfig) -> int:
    results = make_data(
        cfg,
        args.out,
        preset=args.preset,
        what=args.what,
        overwrite=args.overwrite,
        progress=args.progress,
        tokenizer=args.tokenizer or None,
    )
    for what, r in results.items():
        state = "existing (skipped)" if r.skipped else f"written in {r.seconds:.0f} s"
        codes = f"; codes in {r.token_store}" if r.token_store else ""
        print(f"{what}: {r.path} - {r.num_episodes} episodes, {state}{codes}")
        if r.timing:
            print(f"{what}: where the time went: {timing_line(r.timing)}")
    return 0


def timing_line(t: dict) -> str:
    """One line of run_rollouts' timing: the device-bound wait, the host's work, occupancy."""
    occupancy = t["world_chunks"] / max(t["chunks"], 1)
    return (
        f"{t['rollouts_s']:.0f} s of rollouts in {t['chunks']} chunks ({occupancy:.0f} worlds "
        f"busy on average, {t['live_steps']} live steps): waiting on the device "
        f"{t['wait_s']:.0f} s, refilling {t['prepare_s']:.0f} s, cutting and writing "
        f"{t['cut_s']:.0f} s; finalizing {t['finalize_s']:.0f} s"
    )


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
