"""Train the VQ image tokenizer, resume if the run dir has checkpoints, then write its report.

    python experiments/train_tokenizer.py [preset=default] [key=value ...]

    python experiments/train_tokenizer.py data=corpus/episodes run_dir=runs/tokenizer
    python experiments/train_tokenizer.py preset=tiny data=synthetic:512 steps=300
    python experiments/train_tokenizer.py data=frames.npz model.quantizer=vq model.dtype=float32

Keys are the fields of gr2jax.tokenizer.config.TokenizerTrainConfig (model.* for the
TokenizerConfig); presets: tiny, default (16 x 16 codes per 64 x 64 frame; f4 is its old
name), default_gan, f8 (8 x 8 codes).
Its own keys: stop_at, max_seconds, report_on_pause (-h lists them, and the config's).
Exit status 2: an option, path, dataset or checkpoint that is wrong (the message says what was
expected); 1: a loss or state gone non-finite (the last good checkpoint is kept).
"""

import dataclasses
import json
import sys

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax import cli
from gr2jax.config import ConfigError, apply_overrides, describe_fields, get_preset, preset_names
from gr2jax.errors import PAUSED_EXIT_STATUS
from gr2jax.tokenizer.train import train


@dataclasses.dataclass(frozen=True)
class Options:
    preset: str = "default"  # the TokenizerTrainConfig preset (tiny, default, default_gan, f8)
    stop_at: int | None = None  # stop after this step (a checkpoint; rerun to go on)
    # Stop with a checkpoint after this many seconds (exit status 75; rerun to resume)
    max_seconds: float | None = None
    report_on_pause: bool = False  # a paused run still writes its report at the step it reached

    def __post_init__(self):
        if self.max_seconds is not None and self.max_seconds <= 0:
            raise ConfigError(f"max_seconds must be > 0, got {self.max_seconds}")


def parse(argv: list[str]):
    """(the TokenizerTrainConfig, train()'s options); the other keys override the config."""
    o, overrides = cli.parse(Options(), argv, rest=True)
    return training_config(o, overrides), _train_options(o)


def training_config(o: Options, overrides: list[str]):
    if o.preset not in preset_names("tokenizer_train"):
        raise ConfigError(
            f"unknown preset {o.preset!r}; choose one of "
            f"{', '.join(preset_names('tokenizer_train'))}"
        )
    return apply_overrides(get_preset("tokenizer_train", o.preset), overrides)


def _train_options(o: Options) -> dict:
    return {
        "stop_at": o.stop_at,
        "max_seconds": o.max_seconds,
        "report_on_pause": o.report_on_pause,
    }


def config_help(argv) -> str:
    import gr2jax.tokenizer.config  # noqa: F401  (registers the presets)

    preset = next((a.partition("=")[2] for a in argv if a.startswith("preset=")), "default")
    keys = describe_fields(get_preset("tokenizer_train", preset))
    return f"TokenizerTrainConfig keys (preset {preset!r}):\n{keys}"


def main(argv: list[str]) -> int:
    def job(o: Options, overrides: list[str]) -> int:
        return run(training_config(o, overrides), _train_options(o))

    return cli.main(
        "train_tokenizer", __doc__, Options(), job, argv, rest=True, config_help=config_help
    )


def run(cfg, options: dict) -> int:
    summary = train(cfg, **options)
    report = summary.get("report")
    if report:
        print(f"report: {cfg.run_dir}/report.md")
        print(
            json.dumps(
                {
                    "psnr_db": report["psnr_db"],
                    "ssim": report["ssim"],
                    "usage": {v: r["usage"] for v, r in report["views"].items()},
                    "encode_frames_per_s": report["throughput"]["frames_per_s"],
                    "device": report["throughput"]["device"],
                },
                indent=1,
            )
        )
    if not summary["complete"]:
        print(f"stopped at step {summary['step']} of {cfg.steps}; rerun to resume")
    return PAUSED_EXIT_STATUS if summary["paused"] else 0


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
