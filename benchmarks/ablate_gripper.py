"""Does a fine-tune learn the gripper? The gripper BCE's weight and the state in the action head.

    python benchmarks/ablate_gripper.py [data=data/demos_default] [init=runs/pretrain_tiny]
        [preset=tiny] [steps=300] [seed=0] [val_episodes=6] [val_every=100] [batch_size=4]
        ["variants=name:overrides;..."] [work=/tmp/ablate_gripper]
        [out=benchmarks/results/gripper_cpu]

The next gripper command is almost always the current one (the state carries the last
command), so a policy that reads its state can predict it; the prior alone (always the more
common command) gives a BCE of H(p). Each variant fine-tunes from the same pre-trained run
with the same seed and data order (a variant's new parameters draw their own values); the
default variants:
  reference     GR-MG's loss (gripper weight 0.01), state through the backbone only
  weight1       gripper weight 1
  head_state    the step's state also as a token of the action head's decoder
  head_state_w1 both
Per variant: validation gripper BCE and accuracy of the first action's gripper against the
held-out episodes' prior, the arm Smooth-L1, and how much flipping the state's gripper sign
moves the predicted gripper logit (0 = the policy ignores it). Writes <out>.json and <out>.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax import checkpoint
from gr2jax.config import from_dict
from gr2jax.data.store import open_dataset
from gr2jax.model import gr2
from gr2jax.model.config import GR2Config
from gr2jax.train import pipeline
from gr2jax.train.batches import model_batch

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

DEFAULT_VARIANTS = (
    "reference:;weight1:gripper_weight=1;head_state:state_in_action_head=true;"
    "head_state_w1:gripper_weight=1 state_in_action_head=true"
)
DEFAULTS = {
    **FINETUNE_OPTIONS,
    "steps": "300",
    "seed": "0",
    "val_every": "100",
    "variants": DEFAULT_VARIANTS,
    "work": "/tmp/ablate_gripper",
    "out": "benchmarks/results/gripper_cpu",
    "probe_batches": "16",
}


def parse_variants(text: str) -> list[tuple[str, list[str]]]:
    out = []
    for item in filter(None, text.split(";")):
        name, _, overrides = item.partition(":")
        out.append((name.strip(), overrides.split()))
    return out


def gripper_prior(ds, episodes: range) -> dict:
    """Fraction of open commands in `episodes` and the BCE of always predicting that rate."""
    g = np.concatenate([ds.episode(i)["actions"][:, 6] > 0 for i in episodes])
    p = float(np.mean(g))
    return {"open_fraction": p, "bce": float(-(p * np.log(p) + (1 - p) * np.log(1 - p)))}


def probe(run_dir: Path, job, batches: int) -> dict:
    """On validation windows: the first action's gripper accuracy (z = 0, as at inference) and
    the mean |change| of its logit when the newest state's gripper sign is flipped."""
    step = checkpoint.latest_step(run_dir)
    state, meta = checkpoint.restore(checkpoint.step_dir(run_dir, step))
    params = state["params"]
    ds = open_dataset(job.data)
    _, codes, _ = pipeline._load_tokens(meta["metadata"]["token_store"])
    mcfg = from_dict(GR2Config, meta["config"]["model"])  # the model the run trained
    text = pipeline._text_table(ds, run_dir)
    stats = pipeline.training_stats(ds, run_dir)
    _, val_s, _ = pipeline._samplers(ds, codes, mcfg, job)

    @jax.jit
    def first_logit(p, obs, txt):
        return gr2.action_outputs(p, mcfg, obs, txt)[1][:, 0]

    right = total = 0
    moved = []
    for i in range(batches):
        b = model_batch(val_s.sample(i), mcfg, text, stats=stats, finetune=True)
        real = b["step_mask"][:, -1] & b["action_mask"][:, -1, 0]
        obs = {k: jnp.asarray(b[k]) for k in ("codes", "state", "step_mask")}
        g0 = np.asarray(first_logit(params, obs, jnp.asarray(b["text"])))
        flipped = dict(obs, state=obs["state"].at[:, -1, 6].multiply(-1.0))
        g1 = np.asarray(first_logit(params, flipped, jnp.asarray(b["text"])))
        target = b["actions"][:, -1, 0, 6] > 0
        right += int(np.sum(((g0 > 0) == target)[real]))
        total += int(np.sum(real))
        moved.append(np.abs(g1 - g0)[real])
    return {
        "first_gripper_accuracy": right / max(total, 1),
        "windows": total,
        "logit_change_on_flip": float(np.mean(np.concatenate(moved))),
    }


def markdown(res: dict) -> str:
    o = res["options"]
    prior = res["val_prior"]
    lines = [
        f"# Does fine-tuning learn the gripper? ({res['device']})",
        "",
        f"Fine-tune `{o['preset']}` from `{o['init']}` on `{o['data']}` ({res['episodes']} "
        f"episodes, {o['val_episodes']} held out), {o['steps']} steps x "
        f"{o['batch_size']} windows, seed {o['seed']}, the same pre-trained run and data order "
        f"in every variant. Held-out episodes: {100 * prior['open_fraction']:.1f}% open "
        "commands, so "
        f"always predicting the more common one scores BCE {prior['bce']:.3f} and "
        f"{100 * max(prior['open_fraction'], 1 - prior['open_fraction']):.1f}% accuracy; the "
        f"state's last command predicts the next one {100 * res['copy_accuracy']:.1f}% of the "
        "time.",
        "",
        "| variant | overrides | val gripper BCE | first-action gripper accuracy | logit change "
        "when the state's gripper flips | val arm Smooth-L1 | val loss | wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["runs"]:
        v, p = r["final_val"], r["probe"]
        lines.append(
            f"| {r['variant']} | `{' '.join(r['overrides']) or '-'}` | {v['gripper_bce']:.3f} | "
            f"{100 * p['first_gripper_accuracy']:.1f}% ({p['windows']}) | "
            f"{p['logit_change_on_flip']:.1e} | {v['arm_l1']:.4f} | {v['loss']:.4f} | "
            f"{r['wall_s']:.0f} |"
        )
    lines += ["", "Validation gripper BCE along the run:", ""]
    lines += curve_table(res["runs"], "gripper_bce", {"variant": lambda r: r["variant"]}, ".3f")
    lines += ["", f"Command: `python benchmarks/ablate_gripper.py {res['argv']}`", ""]
    return "\n".join(lines)


def copy_accuracy(ds, episodes: range) -> float:
    """How often the next command equals the state's last one (robot_obs[14])."""
    same = n = 0
    for i in episodes:
        ep = ds.episode(i)
        same += int(np.sum((ep["robot_obs"][:, 14] > 0) == (ep["actions"][:, 6] > 0)))
        n += len(ep["actions"])
    return same / n


def main(argv: list[str]) -> dict:
    opts = parse_options(argv, DEFAULTS)
    ds = open_dataset(opts["data"])
    held_out = pipeline.FinetuneConfig(val_episodes=int(opts["val_episodes"]))
    val_eps = pipeline.split_episodes(ds, held_out)[1]  # the episodes the fine-tunes validate on
    runs = []
    keys = ("loss", "arm_l1", "gripper_bce", "kl")
    for name, overrides in parse_variants(opts["variants"]):
        job = finetune_job(opts, Path(opts["work"]) / name, int(opts["seed"]), overrides)
        wall, curve = run_job(job)
        runs.append(
            {
                "variant": name,
                "overrides": overrides,
                "wall_s": wall,
                "final_val": {k: curve[-1][k] for k in keys},
                "val_curve": [{"step": c["step"], **{k: c[k] for k in keys}} for c in curve],
                "probe": probe(Path(job.run_dir), job, int(opts["probe_batches"])),
            }
        )
    res = {
        "device": device_name(),
        "options": opts,
        "argv": " ".join(argv),
        "episodes": len(ds),
        "val_prior": gripper_prior(ds, val_eps),
        "copy_accuracy": copy_accuracy(ds, val_eps),
        "runs": runs,
    }
    return write_results(res, opts["out"], markdown)


if __name__ == "__main__":
    main(sys.argv[1:])
