"""Does wrapping the TCP euler angles in the state's normalisation change what fine-tuning learns?

    python benchmarks/ablate_state_wrap.py [data=data/demos_default] [init=runs/pretrain_tiny]
        [preset=tiny] [steps=600] [seeds=0] [val_episodes=6] [val_every=100] [batch_size=4]
        [work=/tmp/ablate_state_wrap] [out=benchmarks/results/state_wrap_cpu]

Two fine-tunes per seed, identical (data, init, order, seed) except for the robot_obs stats the
state is z-scored with:
  plain    the linear mean and std of every dim (the stats written before the wrapped angles:
           the roll, pointing down at about +-pi, flips sign and gets a std of about 3 rad)
  wrapped  the dataset's stats, the euler angles with their circular mean and wrapped std
           (`Dataset.normalization_stats`, what a fine-tune uses now)
The action stats are the same in both, so the validation losses (arm Smooth-L1 on normalised
actions, gripper BCE) compare directly. Writes <out>.json and <out>.md.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.data.store import compute_stats, open_dataset
from gr2jax.train import pipeline

VARIANTS = ("plain", "wrapped")
DEFAULTS = {
    "data": "data/demos_default",
    "init": "runs/pretrain_tiny",
    "preset": "tiny",
    "steps": "600",
    "seeds": "0",
    "val_episodes": "6",
    "val_every": "100",
    "batch_size": "4",
    "work": "/tmp/ablate_state_wrap",
    "out": "benchmarks/results/state_wrap_cpu",
}


def plain_stats(ds) -> dict:
    """The dataset's stats with robot_obs replaced by its linear (unwrapped) stats."""
    stats, _ = ds.normalization_stats()

    def arrays():
        return (ds.episode(i, mmap=True)["robot_obs"] for i in range(len(ds)))

    return {**stats, "robot_obs": compute_stats(arrays)}


def val_curve(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r.get("split") == "val"]


def run_one(opts: dict, variant: str, seed: int, stats: dict) -> dict:
    run_dir = Path(opts["work"]) / f"{variant}_seed{seed}"
    cfg = pipeline.FinetuneConfig(
        preset=opts["preset"],
        data=opts["data"],
        init=opts["init"],
        run_dir=str(run_dir),
        steps=int(opts["steps"]),
        batch_size=int(opts["batch_size"]),
        val_episodes=int(opts["val_episodes"]),
        val_every=int(opts["val_every"]),
        ckpt_every=int(opts["steps"]),
        seed=seed,
        record=False,
    )
    real = pipeline.training_stats
    pipeline.training_stats = lambda ds, run: stats  # the one thing that differs
    t0 = time.perf_counter()
    try:
        pipeline.run_finetune(cfg)
    finally:
        pipeline.training_stats = real
    curve = val_curve(run_dir)
    last = curve[-1]
    return {
        "variant": variant,
        "seed": seed,
        "wall_s": time.perf_counter() - t0,
        "final_val": {k: last[k] for k in ("loss", "arm_l1", "gripper_bce", "kl", "video_ce")},
        "val_curve": [{"step": r["step"], "loss": r["loss"], "arm_l1": r["arm_l1"]} for r in curve],
    }


def markdown(res: dict) -> str:
    o = res["options"]
    lines = [
        f"# State normalisation: plain vs wrapped euler angles ({res['device']})",
        "",
        f"Fine-tune `{o['preset']}` from `{o['init']}` on `{o['data']}` ({res['episodes']} "
        f"episodes, {o['val_episodes']} held out), {o['steps']} steps x {o['batch_size']} "
        f"windows, the same seed, data order and init in both; only the robot_obs stats differ "
        f"(roll std: plain {res['roll_std']['plain']:.3f} rad, wrapped "
        f"{res['roll_std']['wrapped']:.4f} rad).",
        "",
        "| seed | variant | val loss | val arm Smooth-L1 | val gripper BCE | val KL | wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in res["runs"]:
        v = r["final_val"]
        lines.append(
            f"| {r['seed']} | {r['variant']} | {v['loss']:.4f} | {v['arm_l1']:.4f} | "
            f"{v['gripper_bce']:.4f} | {v['kl']:.4f} | {r['wall_s']:.0f} |"
        )
    lines += ["", "Validation arm Smooth-L1 along the run:", ""]
    steps = [p["step"] for p in res["runs"][0]["val_curve"]]
    lines.append("| seed | variant | " + " | ".join(f"step {s}" for s in steps) + " |")
    lines.append("|---|---|" + "---|" * len(steps))
    for r in res["runs"]:
        cells = " | ".join(f"{p['arm_l1']:.4f}" for p in r["val_curve"])
        lines.append(f"| {r['seed']} | {r['variant']} | {cells} |")
    lines += ["", f"Command: `python benchmarks/ablate_state_wrap.py {res['argv']}`", ""]
    return "\n".join(lines)


def main(argv: list[str]) -> dict:
    opts = dict(DEFAULTS)
    for a in argv:
        key, _, value = a.partition("=")
        if key not in opts:
            raise SystemExit(f"unknown argument {a!r}; expected one of {sorted(opts)}")
        opts[key] = value
    ds = open_dataset(opts["data"])
    stats = {"wrapped": ds.normalization_stats()[0], "plain": plain_stats(ds)}
    runs = []
    for seed in (int(s) for s in opts["seeds"].split(",")):
        for variant in VARIANTS:
            runs.append(run_one(opts, variant, seed, stats[variant]))
    import jax

    res = {
        "device": f"{jax.devices()[0].platform} ({platform.machine()}, {jax.device_count()} dev)",
        "options": opts,
        "argv": " ".join(argv),
        "episodes": len(ds),
        "roll_std": {v: float(stats[v]["robot_obs"]["std"][3]) for v in VARIANTS},
        "runs": runs,
    }
    out = Path(opts["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(res))
    print(markdown(res))
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
