"""Does GR-2 learn? The tiny preset fine-tuned on one task's demonstrations, then judged on it.

    python benchmarks/learn_one_task.py task=open_drawer variant=D demos=48 steps=1000 \
        episodes=20 work=runs/learn_open_drawer out=benchmarks/results/learn_open_drawer_cpu

Stages (each one of the project's own commands, so each resumes or is skipped when done):
1. `make_data`: `demos` single-task expert rollouts of `task` on `variant` (what=demos);
2. `finetune`: the `preset` from scratch on them (shipped tokenizer, gripper BCE weight 1, the
   state in the action head, as the CPU gripper checks found necessary), `steps` x `batch_size`;
3. evaluation: `episodes` rollouts of `task` alone from CALVIN's evaluation layouts of
   `variant` in which the task applies, for the GR-2 policy and for the random policy (the
   floor), on the same engine as `make eval-sim` (one-task sequences, `exec` rule).
Writes out/results.json and out/results.md (success rates, the training run's last losses,
wall-clock per stage, the device).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import ConfigError, key_value_pairs, parse_value
from gr2jax.errors import report_errors
from gr2jax.fileio import atomic_write_text

KEYS = {
    "task": str,
    "variant": str,
    "demos": int,
    "steps": int,
    "batch_size": int,
    "preset": str,
    "episodes": int,
    "exec": str,
    "work": str,
    "out": str,
    "seed": int,
}
ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def defaults() -> dict:
    return {
        "task": "open_drawer",
        "variant": "D",
        "demos": 48,
        "steps": 1000,
        "batch_size": 8,
        "preset": "tiny",
        "episodes": 20,
        "exec": "first",
        "work": "",
        "out": "",
        "seed": 0,
    }


def _stage(name: str, cmd: list[str], times: dict) -> None:
    print(f"== {name}: {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True)
    times[name] = time.perf_counter() - t0


def start_states(task: str, n: int, seed: int) -> list[dict]:
    """n of CALVIN's evaluation layouts in which `task` can start (drawn with repeats if fewer)."""
    import numpy as np

    from gr2jax.data.plan import _applicable
    from gr2jax.eval.sequences import _initial_states

    ok = [dict(s) for s in _initial_states() if _applicable(dict(s), task)]
    if not ok:
        raise ConfigError(f"task={task}: no CALVIN evaluation layout lets it start")
    pick = np.random.default_rng(seed).choice(len(ok), size=n, replace=n > len(ok))
    return [ok[int(i)] for i in pick]


def judge(args: dict, ckpt: Path | None) -> dict:
    """Success rate of the GR-2 checkpoint (None: the random policy) on `episodes` starts."""
    from gr2jax.eval import benchmark, policies
    from gr2jax.eval.rollout import ExecRule
    from gr2jax.sim import env as sim_env
    from gr2jax.sim import render

    if ckpt is None:
        env = sim_env.make_env(sim_env.EnvConfig(render_images=False))
        policy, params = policies.random_policy(), None
    else:
        policy, params, info = policies.load_gr2(str(ckpt))
        size = info["image_size"]
        cams = tuple(render.CameraSpec(v, size, size) for v in info["views"])
        env = sim_env.make_env(sim_env.EnvConfig(cameras=cams, render_images=True))
    seqs = [
        (s, (args["task"],)) for s in start_states(args["task"], args["episodes"], args["seed"])
    ]
    t0 = time.perf_counter()
    out = benchmark.evaluate(
        policy,
        params,
        env,
        sequences=seqs,
        variant=args["variant"],
        rule=ExecRule.parse(args["exec"]),
        progress=False,
        seed=args["seed"],
    )
    scores = [s["score"] for s in out["sequences"]]
    steps = [s["subtask_steps"][0] for s in out["sequences"] if s["score"]]
    return {
        "episodes": len(scores),
        "successes": int(sum(scores)),
        "success_rate": sum(scores) / len(scores),
        "mean_steps_of_successes": sum(steps) / len(steps) if steps else None,
        "seconds": time.perf_counter() - t0,
    }


def run(args: dict) -> int:
    import jax

    task, v = args["task"], args["variant"]
    work = Path(args["work"] or f"runs/learn_{task}_{v}")
    out = Path(args["out"] or work / "results")
    data, run_dir = work / "data", work / "finetune"
    times: dict = {}
    _stage(
        "data",
        [
            PY, "experiments/make_data.py", f"out={data}", "what=demos", "progress=false",
            f"variants={v}", f"demos.tasks={task}", f"demos.singles_per_variant={args['demos']}",
            "demos.chains_per_variant=0", f"seed={args['seed']}",
        ],
        times,
    )  # fmt: skip
    _stage(
        "finetune",
        [
            PY, "experiments/finetune.py", f"data={data / 'demos_default'}", f"run_dir={run_dir}",
            "init=", f"preset={args['preset']}", f"steps={args['steps']}",
            f"batch_size={args['batch_size']}", "gripper_weight=1", "state_in_action_head=true",
            "record=false", "val_every=100", "ckpt_every=250", "log_every=50",
            f"seed={args['seed']}",
        ],
        times,
    )  # fmt: skip
    gr2 = judge(args, run_dir)
    rand = judge(args, None)
    summary = json.loads((run_dir / "summary.json").read_text())
    device = jax.devices()[0]
    report = {
        "device": f"{device.platform}:{device.device_kind}",
        "config": args,
        "gr2": gr2,
        "random": rand,
        "finetune_summary": summary,
        "stage_seconds": times,
        "target": {"success_rate": 0.5, "met": gr2["success_rate"] >= 0.5},
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "results.json", json.dumps(report, indent=1, default=str))
    md = [
        f"# GR-2 {args['preset']} learns {task} on {v}? ({report['device']})",
        "",
        f"{args['demos']} expert rollouts of {task}, fine-tuned from scratch for {args['steps']} "
        f"steps x {args['batch_size']} windows; judged on {gr2['episodes']} starts from CALVIN "
        f"evaluation layouts of {v} (exec={args['exec']}).",
        "",
        "| policy | success | mean steps of successes |",
        "|---|---|---|",
        f"| GR-2 {args['preset']} | {gr2['successes']}/{gr2['episodes']} "
        f"({100 * gr2['success_rate']:.0f}%) | {gr2['mean_steps_of_successes'] or '-'} |",
        f"| random | {rand['successes']}/{rand['episodes']} "
        f"({100 * rand['success_rate']:.0f}%) | {rand['mean_steps_of_successes'] or '-'} |",
        "",
        "Stage seconds: "
        + ", ".join(f"{k} {s:.0f}" for k, s in times.items())
        + f", evaluation {gr2['seconds']:.0f} + {rand['seconds']:.0f}.",
    ]
    atomic_write_text(out / "results.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


def main(argv: list[str]) -> int:
    def body() -> int:
        args = defaults()
        for k, text in key_value_pairs(argv, KEYS, doc=__doc__):
            args[k] = parse_value(text, KEYS[k], where=k)
        return run(args)

    return report_errors("learn_one_task", body)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
