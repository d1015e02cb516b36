"""GR-2 trained end to end inside one GPU lease: data + codes -> fine-tuning -> CALVIN on D.

    python experiments/recipes/one_lease.py root=/tmp/one_lease            # GPU, ~15 minutes
    python experiments/recipes/one_lease.py scale=cpu root=runs/one_lease  # the mechanics, CPU
    make one-lease ARGS="root=... demos=20000 ft_seconds=780"

Stages, in order (each one a command of this repo; a finished stage leaves root/<stage>.done
and is skipped when the recipe is run again, so a stopped lease resumes on a warm machine):

    data      demonstrations of variants A-D (make_data demos=N, the large preset's world),
              every frame encoded in the same pass with the shipped tokenizer
              (checkpoints/tokenizer_default) on the device: the dataset (frames=sample:
              the frames of every 64th rollout's episodes only) and its token store
    finetune  GR-2 from scratch on the codes, actions and states (video + action losses),
              `steps` steps or `ft_seconds` of training, whichever ends first
    export    the weights alone in bf16 (no optimizer state): root/policy, what a lease brings back
    eval      CALVIN's protocol on D: the first `eval_n` of its 1000 sequences, `exec` rule

Every stage's wall-clock is logged to root/stages.jsonl; root/report.json (and report.md) hold
the stage seconds, `device_seconds_total` (first stage's start to the evaluation's end, the
stages' sum), the model, its training throughput and the evaluation's result, beside the
evaluation's own results.json. On a GPU run it detached (scripts/gpu_job.sh, docs/gpu.md).
Options: key=value as below; any other key of the finetune job goes through as `ft.KEY=VALUE`.
`budget_seconds=S` fits the recipe to what a lease has left: when the finetune stage starts,
its time box becomes min(ft_seconds, S - seconds spent so far - eval_reserve), at least
MIN_FT_SECONDS, so that a machine that came late still brings back an evaluated policy.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # run as a script from anywhere
from gr2jax.errors import InputError, report_errors  # noqa: E402
from gr2jax.fileio import atomic_write_text  # noqa: E402

PY = sys.executable
TOKENIZER = ROOT / "checkpoints" / "tokenizer_default"
STAGES = ("data", "finetune", "export", "eval")
MIN_FT_SECONDS = 60  # below this a time-fitted run is mostly compile: train this long anyway

# The base recipe per scale; every entry can be overridden on the command line.
SCALES = {
    # One H100: the figures of benchmarks/results/one_lease_h100_20k/ (data and codes 6 min,
    # training 13, evaluation 4.5).
    "gpu": {
        "data_preset": "large",
        # 2,048 worlds: 20,650 demonstrations in 146 s on an H200, 164 s at 4,096 (whose
        # chains, all started at once, outlast the singles: benchmarks/results/datagen_h200.json)
        "data_batch": 2048,
        # 12,000 with 7 min of training reached avg len 0.74
        # (benchmarks/results/archive/one_lease_h100/); 20,000 (6 min with their codes since
        # the frames stay on the device) with 13 min, 1.08
        "demos": 20000,
        "frames": "sample",  # codes of every frame; frames of every 64th rollout (disk: 64 GiB)
        # The data's world (gr2jax/sim/settings.py): "augmented" for GR-2's augmentation
        # (issue 41's gr2_augmented), new desk looks and distractors in about half the rollouts
        "data_setting": "simple",
        "preset": "XS",
        "batch": 64,
        "steps": 30000,
        "ft_seconds": 780,
        "lr": 1e-3,
        # Held-out episodes (drawn at random). Until 20k demonstrations the recipe held out
        # the pipeline's default 2, too few to say anything about overfitting.
        "val_episodes": 200,
        "eval_n": 1000,
        "eval_worlds": 500,  # the 1000 sequences streamed through 500 worlds
        "exec": "stride:5",
        "budget_seconds": 0,  # > 0: the whole recipe's wall-clock; training gets what is left
        "eval_reserve": 320,  # seconds kept for export + evaluation (283 s on an H100 at 1.08)
        "gpu": True,
    },
    # The same stages on a 2-core CPU in a few minutes; the numbers mean nothing.
    "cpu": {
        "data_preset": "default",
        "data_batch": 0,
        "demos": 16,
        "frames": "sample",
        "data_setting": "simple",
        "preset": "tiny",
        "batch": 4,
        "steps": 20,
        "ft_seconds": 0,
        "lr": 1e-3,
        "val_episodes": 2,
        "eval_n": 2,
        "eval_worlds": 0,
        "exec": "stride:5",
        "budget_seconds": 0,
        "eval_reserve": 0,
        "gpu": False,
    },
}
OPTIONS = {k: type(v) for k, v in SCALES["gpu"].items()} | {"scale": str, "root": str}


def stage_commands(o: dict, root: Path) -> dict[str, list[str]]:
    from gr2jax.checkpoint import resolve_step_dir
    from gr2jax.tokenizer.store import token_store_path

    data = root / "data" / f"demos_{o['data_preset']}"
    codes = token_store_path(data, resolve_step_dir(TOKENIZER, "tokenizer checkpoint").resolve())
    fast = ["model.backbone.dtype=bfloat16", "model.backbone.attention=cudnn"] if o["gpu"] else []
    every = (
        ["log_every=100", "val_every=1000", "ckpt_every=2000"]
        if o["gpu"]
        else ["log_every=5", "val_every=10", "ckpt_every=10"]
    )
    return {
        "data": [
            *[PY, "experiments/make_data.py", f"preset={o['data_preset']}"],
            *[f"out={root / 'data'}", "what=demos", "progress=false", f"demos={o['demos']}"],
            *([f"batch={o['data_batch']}"] if o["data_batch"] else []),
            f"tokenizer={TOKENIZER}",
            f"frames={o['frames']}",
            *([f"setting={o['data_setting']}"] if o["data_setting"] != "simple" else []),
        ],
        "finetune": [
            *[PY, "experiments/finetune.py", f"preset={o['preset']}", f"data={data}"],
            *[f"token_store={codes}", f"tokenizer={TOKENIZER}", "init="],
            *[f"run_dir={root / 'ft'}", f"steps={o['steps']}", f"batch_size={o['batch']}"],
            *[f"lr={o['lr']}", f"max_seconds={o['ft_seconds']}", "model.gripper_weight=1"],
            f"val_episodes={o['val_episodes']}",
            *[
                "state_in_action_head=true",
                "record=false",
                "fit_schedule=true",
                *fast,
                *every,
                *o["ft_extra"],
            ],
        ],
        "export": [
            *[PY, "experiments/export_policy.py", f"run={root / 'ft'}"],
            *[f"out={root / 'policy'}", "dtype=bfloat16"],
        ],
        "eval": [
            *[PY, "experiments/eval_sim.py", "policy=gr2", f"ckpt={root / 'ft'}", "variant=D"],
            *[f"n={o['eval_n']}", f"exec={o['exec']}", f"out={root / 'eval'}", "progress=false"],
            # Streamed: a world whose sequence is over takes the next one (no parts).
            *([f"worlds={o['eval_worlds']}", "stream=true"] if o["eval_worlds"] else []),
            *fast,
        ],
    }


def run_stage(name: str, cmd: list[str], root: Path) -> int:
    print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
    t0 = time.time()
    rc = subprocess.run(cmd, cwd=ROOT).returncode
    seconds = time.time() - t0
    with open(root / "stages.jsonl", "a") as f:
        f.write(json.dumps({"stage": name, "rc": rc, "seconds": round(seconds, 1)}) + "\n")
    print(f"== {name} ended: exit status {rc} after {seconds:.0f} s", flush=True)
    if rc == 0:
        atomic_write_text(root / f"{name}.done", json.dumps({"seconds": seconds}) + "\n")
    return rc


def _read_json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def stage_seconds(root: Path) -> dict[str, float]:
    """Seconds per stage: the successful run of each (a resumed stage's earlier tries count)."""
    out: dict[str, float] = {}
    log = root / "stages.jsonl"
    for line in log.read_text().splitlines() if log.is_file() else []:
        r = json.loads(line)
        out[r["stage"]] = round(out.get(r["stage"], 0.0) + r["seconds"], 1)
    return out


def training_summary(run_dir: Path) -> dict:
    """Steps, parameters and median training throughput from the run's metrics.jsonl."""
    rows = []
    log = run_dir / "metrics.jsonl"
    for line in log.read_text().splitlines() if log.is_file() else []:
        rows.append(json.loads(line))
    train = [r for r in rows if r.get("split") == "train"]
    val = [r for r in rows if r.get("split") == "val"]
    tps = sorted(r["tokens_per_s"] for r in train[1:] if "tokens_per_s" in r)
    return {
        "steps": train[-1]["step"] if train else None,
        "tokens_per_s": tps[len(tps) // 2] if tps else None,
        "final_train": {k: v for k, v in (train[-1] if train else {}).items() if k != "split"},
        "final_val": {k: v for k, v in (val[-1] if val else {}).items() if k != "split"},
    }


def exported_params(policy_dir: Path) -> tuple[int | None, int | None]:
    """(parameters, bytes) of the bf16 export, read from its safetensors file."""
    from gr2jax import checkpoint

    steps = sorted(policy_dir.glob("step_*"))
    if not steps:
        return None, None
    arrays = checkpoint.read_arrays(steps[-1])
    size = sum(f.stat().st_size for f in checkpoint.array_files(steps[-1]))
    return sum(int(a.size) for a in arrays.values()), size


def write_report(root: Path, o: dict, setup_seconds: float | None) -> dict:
    seconds = stage_seconds(root)
    results = _read_json(root / "eval" / "results.json")
    m = results.get("metrics", {})
    train = training_summary(root / "ft")
    params, size = exported_params(root / "policy")
    report = {
        "device": results.get("config", {}).get("device") or _device(),
        "device_seconds_total": round(sum(seconds.get(s, 0.0) for s in STAGES), 1),
        "setup_seconds": setup_seconds,
        "stages": seconds,
        "preset": o["preset"],
        "params": params,
        "policy_bytes_bf16": size,
        "steps": train["steps"],
        "tokens_per_s": train["tokens_per_s"],
        "demos": o["demos"],
        "episodes": _read_json(root / "data" / f"demos_{o['data_preset']}" / "meta.json").get(
            "num_episodes"
        ),
        "training": {"final_train": train["final_train"], "final_val": train["final_val"]},
        "eval": {
            "avg_len": m.get("avg_len"),
            "success": [m.get("success_rates", {}).get(str(i)) for i in range(1, 6)],
            "n": m.get("n"),
            "variant": "D",
            "exec": o["exec"],
        },
        "options": o,
    }
    atomic_write_text(root / "report.json", json.dumps(report, indent=1) + "\n")
    lines = [
        f"# One lease: GR-2 {o['preset']} from scratch, {o['demos']} demonstrations (A-D)",
        "",
        f"Device: {report['device']}. Stages (s): "
        + ", ".join(f"{k} {v:.0f}" for k, v in seconds.items())
        + f"; total {report['device_seconds_total']:.0f} s.",
        "",
        "| n | 1 | 2 | 3 | 4 | 5 | avg len |",
        "|---|---|---|---|---|---|---|",
    ]
    if m:
        rates = " | ".join(f"{x:.3f}" for x in report["eval"]["success"])
        lines.append(f"| {m['n']} | {rates} | {m['avg_len']:.2f} |")
    atomic_write_text(root / "report.md", "\n".join(lines) + "\n")
    return report


def fitted_ft_seconds(o: dict, spent: float) -> int:
    """The finetune's time box under `budget_seconds`, after `spent` seconds of earlier stages."""
    left = o["budget_seconds"] - spent - o["eval_reserve"]
    cap = o["ft_seconds"] if o["ft_seconds"] > 0 else left
    return int(max(MIN_FT_SECONDS, min(cap, left)))


def _device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')}"


def parse(argv: list[str]) -> tuple[dict, Path, float | None]:
    opts, extra, setup = {}, [], None
    for a in argv:
        key, eq, text = a.partition("=")
        if not eq:
            raise InputError(f"{a!r}: expected key=value (see the docstring)")
        if key.startswith("ft."):
            extra.append(f"{key[3:]}={text}")
        elif key == "setup_seconds":
            try:
                setup = float(text)
            except ValueError:
                raise InputError(f"setup_seconds={text!r}: expected a number of seconds") from None
        elif key not in OPTIONS:
            raise InputError(f"unknown option {key!r}; options: {', '.join(sorted(OPTIONS))}")
        else:
            opts[key] = text
    scale = opts.pop("scale", "gpu")
    if scale not in SCALES:
        raise InputError(f"scale={scale!r}: expected one of {', '.join(SCALES)}")
    root = Path(opts.pop("root", f"runs/one_lease_{scale}")).resolve()
    o = dict(SCALES[scale]) | typed(opts, OPTIONS)
    o["ft_extra"], o["scale"] = extra, scale
    return o, root, setup


def typed(opts: dict[str, str], kinds: dict[str, type]) -> dict:
    """key=value texts -> values of each key's type (bool: 1 / true), or one InputError."""
    out = {}
    for key, text in opts.items():
        kind = kinds[key]
        try:
            out[key] = text.lower() in ("1", "true") if kind is bool else kind(text)
        except ValueError:
            raise InputError(f"{key}={text!r}: expected a {kind.__name__}") from None
    return out


def _main(argv: list[str]) -> int:
    from gr2jax.locks import exclusive

    o, root, setup = parse(argv)
    with exclusive(root, "one-lease recipe", option="root"):
        return _run(o, root, setup)


def read_recipe(saved: Path) -> dict:
    try:
        return json.loads(saved.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError(
            f"{saved} is not the JSON a run of this recipe writes (damaged?): repair or remove "
            "it, or name another root="
        ) from None


def _run(o: dict, root: Path, setup: float | None) -> int:
    root.mkdir(parents=True, exist_ok=True)
    saved = root / "recipe.json"
    if saved.is_file() and read_recipe(saved) != o:
        raise InputError(
            f"root={root} holds the stages of another recipe ({saved}): name another root="
        )
    atomic_write_text(saved, json.dumps(o, indent=1) + "\n")
    commands = stage_commands(o, root)
    t0 = time.time()
    for name in STAGES:
        if (root / f"{name}.done").is_file():
            continue
        if name == "finetune" and o["budget_seconds"] > 0:
            fitted = o.copy()
            fitted["ft_seconds"] = fitted_ft_seconds(o, time.time() - t0)
            commands[name] = stage_commands(fitted, root)[name]
            print(f"== finetune: {fitted['ft_seconds']} s of training fit the budget", flush=True)
        rc = run_stage(name, commands[name], root)
        if rc and not (name == "finetune" and rc == 75):  # 75: stopped by ft_seconds, saved
            write_report(root, o, setup)
            print(f"{name} failed with exit status {rc}; see the output above")
            return rc
        if rc == 75:
            atomic_write_text(root / "finetune.done", json.dumps({"paused": True}) + "\n")
    report = write_report(root, o, setup)
    print(json.dumps({k: report[k] for k in ("device_seconds_total", "stages", "eval")}))
    print(f"report: {root / 'report.json'}")
    return 0


def main(argv: list[str]) -> int:
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    return report_errors("one_lease", lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
