"""The CALVIN-protocol evaluation job (`make eval-sim`, experiments/eval_sim.py): its options,
their checks, the environment and policy they name, and the run that writes results.json and
results.md (gr2jax/eval/parts.py and stream.py run the rollouts)."""

import dataclasses
import time
import typing
from pathlib import Path

from gr2jax import cli
from gr2jax.config import ConfigError, TransformerConfig

# The policy this repository ships (issue 38, under checkpoint.SHIPPED_DIR): what policy=gr2
# evaluates without ckpt=.
SHIPPED_POLICY = "gr2_calvin_abcd"
POLICIES = ("expert", "random", "gr2")
BACKBONE_KEYS = ("dtype", "attention")  # GR-2 inference overrides of TransformerConfig fields


@dataclasses.dataclass(frozen=True)
class Options:
    policy: str = ""  # expert, random or gr2 ("": the expert where the tree has it, else random)
    ckpt: str = ""  # a GR-2 fine-tuning run or step dir (implies policy=gr2)
    tokenizer: str = ""  # a GR-2 policy's tokenizer ("": the one its checkpoint records)
    n: int = 8  # the first n of CALVIN's evaluation list for n (1000: the benchmark)
    variant: str = "D"
    setting: str = "simple"  # an evaluation setting (gr2jax/sim/settings.py; simple: as trained)
    chunk_steps: int = 60  # control steps per jitted call
    out: str = ""  # "": runs/eval/<policy>[_<run>]_<variant>_n<n>
    record: int = 0  # sequences (the first ones) recorded into out/recording.rrd
    exec: str = "first"  # first | chunk:M | stride:M | ensemble[:COEF]
    max_steps: int = 360  # control steps per subtask (CALVIN's 360)
    seed: int = 0
    progress: bool = True
    dtype: str = ""  # GR-2 inference override of the backbone's dtype ("": as trained)
    attention: str = ""  # GR-2 inference override: xla or cudnn ("": as trained)
    policy_batch: int = 256  # worlds per GR-2 transformer pass (0: all at once)
    wall_contacts: bool = False  # blocks also collide with the drawer walls and door
    worlds: int = 0  # sequences run as parallel worlds at once (0: all n)
    stream: bool = False  # with worlds < n: stream the sequences through the worlds
    max_seconds: float = 0.0  # do not start a part that would end past this (0: no limit)


def parse(argv: list[str]) -> dict:
    from gr2jax.eval.policies import experts_available

    options, _ = cli.parse(Options(), argv)
    args = dataclasses.asdict(options)
    args["policy"] = args["policy"] or ("expert" if experts_available() else "random")
    # `make eval-sim CKPT=` passes an empty value: that keeps the default, as if not given
    given = {k for k, sep, text in (a.partition("=") for a in argv) if sep and text != ""}
    if "ckpt" in given and "policy" not in given:
        args["policy"] = "gr2"  # a checkpoint is a GR-2 policy's
    if args["policy"] not in POLICIES:
        raise ConfigError(f"policy={args['policy']!r}; expected one of {', '.join(POLICIES)}")
    if args["policy"] == "gr2" and not args["ckpt"]:
        from gr2jax import checkpoint

        shipped = checkpoint.SHIPPED_DIR / SHIPPED_POLICY
        if checkpoint.latest_step(shipped) is None:
            raise ConfigError(
                f"policy=gr2 needs ckpt=<GR-2 fine-tuning run or step directory> (this checkout "
                f"ships none at {shipped})"
            )
        args["ckpt"] = str(shipped)  # the shipped policy, trained on ABCD
    if args["n"] < 1 or args["chunk_steps"] < 1 or args["max_steps"] < 1:
        raise ConfigError("n, chunk_steps and max_steps must be >= 1")
    if args["policy_batch"] < 0:
        raise ConfigError(f"policy_batch={args['policy_batch']} must be >= 0 (0 = all worlds)")
    for key in BACKBONE_KEYS:  # the choices are TransformerConfig's own (one source)
        choices = typing.get_args(typing.get_type_hints(TransformerConfig)[key])
        if args[key] not in ("", *choices):
            raise ConfigError(f"{key}={args[key]!r}; expected one of {', '.join(choices)}")
    if args["policy"] != "gr2" and (stray := sorted(given & {"ckpt", "tokenizer", *BACKBONE_KEYS})):
        raise ConfigError(
            f"{', '.join(stray)}: GR-2 options, but policy={args['policy']}; use policy=gr2"
        )
    from gr2jax.sim.scene import VARIANTS

    if args["variant"] not in VARIANTS:
        raise ConfigError(f"variant={args['variant']!r}; expected one of {', '.join(VARIANTS)}")
    from gr2jax.sim import settings

    if args["setting"] not in settings.SETTINGS:
        raise ConfigError(
            f"setting={args['setting']!r}; expected one of {', '.join(settings.SETTINGS)}"
        )
    if not 0 <= args["record"] <= args["n"]:
        raise ConfigError(f"record={args['record']} must be in 0..n={args['n']}")
    if args["worlds"] < 0 or args["max_seconds"] < 0:
        raise ConfigError(
            f"worlds={args['worlds']} and max_seconds={args['max_seconds']:g} must be >= 0 "
            "(0 = all n at once / no time limit)"
        )
    if args["stream"] and args["max_seconds"]:
        raise ConfigError(
            "stream=true runs the sequences in one pass, which cannot pause: drop max_seconds= "
            "(or stream=)"
        )
    if args["worlds"] and args["record"] > args["worlds"]:
        raise ConfigError(
            f"record={args['record']} must be <= worlds={args['worlds']}: the recorded "
            "sequences are the first part's"
        )
    if not args["out"]:
        args["out"] = default_out(args)
    return args


def check_writable(out: str) -> None:
    """out= as a directory this process can write (an OSError names it: one line, exit 2)."""
    import tempfile

    Path(out).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryFile(dir=out):
        pass


def default_out(args: dict) -> str:
    """runs/eval/<policy>_<variant>_n<n> (with _<setting> unless simple); a GR-2 policy's also
    names its run (and step), so runs of different names do not overwrite each other's results
    (two runs of one name in different folders still would: name out= for those)."""
    name = args["policy"]
    if name == "gr2":
        ckpt = Path(args["ckpt"]).resolve()
        run = f"{ckpt.parent.name}_{ckpt.name}" if ckpt.name.startswith("step_") else ckpt.name
        name += f"_{run}"
    setting = "" if args.get("setting", "simple") == "simple" else f"_{args['setting']}"
    return f"runs/eval/{name}_{args['variant']}{setting}_n{args['n']}"


def build(args: dict):
    """(env, policy, params, info) for the arguments."""
    from gr2jax.eval import policies
    from gr2jax.sim import env as sim_env
    from gr2jax.sim import render

    if args["policy"] == "gr2":
        backbone = {k: args[k] for k in BACKBONE_KEYS if args[k]}
        policy, params, info = policies.load_gr2(
            args["ckpt"],
            args["tokenizer"] or None,
            backbone=backbone,
            max_batch=args["policy_batch"] or None,
        )
        size = info["image_size"]
        cameras = tuple(render.CameraSpec(v, size, size) for v in info["views"])
        env = sim_env.make_env(
            sim_env.EnvConfig(
                cameras=cameras,
                render_images=True,
                wall_contacts=args["wall_contacts"],
                setting=args["setting"],
            )
        )
        return env, policy, params, info
    # Images are rendered only for recordings (the expert and random policy ignore them).
    env = sim_env.make_env(
        sim_env.EnvConfig(
            render_images=False, wall_contacts=args["wall_contacts"], setting=args["setting"]
        )
    )
    if args["policy"] == "expert":
        if not policies.experts_available():
            raise ConfigError("policy=expert: gr2jax/sim/experts.py does not exist in this tree")
        return env, policies.expert_policy(env), None, {}
    return env, policies.random_policy(), None, {}


def run(args: dict) -> int:
    import jax

    from gr2jax.errors import PAUSED_EXIT_STATUS
    from gr2jax.eval import parts, report
    from gr2jax.eval.rollout import ExecRule

    t0 = time.perf_counter()
    rule = ExecRule.parse(args["exec"])
    config = {
        "policy": args["policy"],
        "n": args["n"],
        "variant": args["variant"],
        "setting": args["setting"],
        "exec": rule.describe(),
        "max_steps": args["max_steps"],
        "chunk_steps": args["chunk_steps"],
        "seed": args["seed"],
        "ckpt": args["ckpt"] or None,
        "wall_contacts": args["wall_contacts"],
        "dtype": args["dtype"] or None,  # GR-2 inference overrides (None: as trained)
        "attention": args["attention"] or None,
        "stream": args["stream"],
    }
    env, policy, params, info = build(args)  # a wrong ckpt= is refused before out= is made
    check_writable(args["out"])  # before minutes of rollouts, not after them
    out = parts.evaluate_in_parts(
        policy,
        params,
        env,
        n=args["n"],
        variant=args["variant"],
        worlds=args["worlds"],
        out_dir=args["out"],
        # Everything besides the plan that changes a part's results: the options, the
        # checkpoint step and tokenizer the policy loaded, the transformer's batch.
        manifest=dict(
            config,
            checkpoint_step=info.get("step"),
            tokenizer=info.get("tokenizer"),
            policy_batch=args["policy_batch"],
        ),
        seed=args["seed"],
        record=args["record"],
        max_seconds=args["max_seconds"],
        stream=args["stream"],
        started=t0,
        imagined_ahead=info.get("delta_t") or 0,
        rule=rule,
        max_steps=args["max_steps"],
        chunk_steps=args["chunk_steps"],
        progress=args["progress"],
    )
    if out is None:
        return PAUSED_EXIT_STATUS
    # total_s: this call's wall-clock (a resumed evaluation's earlier calls are in the parts'
    # summed compile_s / run_s).
    timing = dict(out["timing"], total_s=round(time.perf_counter() - t0, 3))
    devices = jax.devices()
    config["device"] = f"{devices[0].platform}:{devices[0].device_kind}"
    if "parts" in timing or timing.get("streamed"):
        config["worlds"] = timing["worlds"]
    results = {
        "config": config,
        "policy_info": info,
        "metrics": out["metrics"],
        "timing": timing,
        "sequences": out["sequences"],
    }
    js, md = report.write_results(args["out"], results)
    print(report.results_markdown(results))
    print(f"wrote {js} and {md}")
    return 0
