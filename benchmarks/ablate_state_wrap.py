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

import sys
from pathlib import Path

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.data.store import compute_stats, open_dataset
from gr2jax.train import pipeline

sys.path.insert(0, str(Path(__file__).resolve().parent))  # finetune_ablation, from anywhere
from finetune_ablation import (  # noqa: E402
    FINETUNE_OPTIONS,
    curve_table,
    device_name,
    finetune_job,
    parse_options,
    run_job,
    write_results,
)

VARIANTS = ("plain", "wrapped")
DEFAULTS = {
    **FINETUNE_OPTIONS,
    "steps": "600",
    "seeds": "0",
    "val_every": "100",
    "work": "/tmp/ablate_state_wrap",
    "out": "benchmarks/results/state_wrap_cpu",
}


def plain_stats(ds) -> dict:
    """The dataset's stats with robot_obs replaced by its linear (unwrapped) stats."""
    stats, _ = ds.normalization_stats()

    def arrays():
        return (ds.episode(i, mmap=True)["robot_obs"] for i in range(len(ds)))

    return {**stats, "robot_obs": compute_stats(arrays)}


def run_one(opts: dict, variant: str, seed: int, stats: dict) -> dict:
    job = finetune_job(opts, Path(opts["work"]) / f"{variant}_seed{seed}", seed)
    real = pipeline.training_stats
    pipeline.training_stats = lambda ds, run: stats  # the one thing that differs
    try:
        wall, curve = run_job(job)
    finally:
        pipeline.training_stats = real
    last = curve[-1]
    return {
        "variant": variant,
        "seed": seed,
        "wall_s": wall,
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
    labels = {"seed": lambda r: str(r["seed"]), "variant": lambda r: r["variant"]}
    lines += curve_table(res["runs"], "arm_l1", labels)
    lines += ["", f"Command: `python benchmarks/ablate_state_wrap.py {res['argv']}`", ""]
    return "\n".join(lines)


def main(argv: list[str]) -> dict:
    opts = parse_options(argv, DEFAULTS)
    ds = open_dataset(opts["data"])
    stats = {"wrapped": ds.normalization_stats()[0], "plain": plain_stats(ds)}
    runs = []
    for seed in (int(s) for s in opts["seeds"].split(",")):
        for variant in VARIANTS:
            runs.append(run_one(opts, variant, seed, stats[variant]))
    res = {
        "device": device_name(),
        "options": opts,
        "argv": " ".join(argv),
        "episodes": len(ds),
        "roll_std": {v: float(stats[v]["robot_obs"]["std"][3]) for v in VARIANTS},
        "runs": runs,
    }
    return write_results(res, opts["out"], markdown)


if __name__ == "__main__":
    main(sys.argv[1:])
