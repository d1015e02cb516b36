"""Wall-clock of the CALVIN-protocol evaluation of a GR-2 policy (n sequences, one world each).

    python benchmarks/bench_eval_gr2.py preset=S n=1000 out=eval_gr2_timing.json

The policy is a GR-2 of the preset with random weights, a default tokenizer with random
weights and a random instruction table: the compute per control step (render both cameras,
tokenise, one transformer pass, step the world) is exactly a trained policy's, only the
outcomes differ. Random weights fail every first subtask, so the run is 360 control steps;
the JSON projects the seconds for a trained policy's steps (the expert used 900 control
steps for n=1000) and for the worst case (5 x 360 steps, plus the waits of exec=stride:M),
from the measured s/step.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
import gr2jax.model.config  # noqa: F401  (registers presets)
import gr2jax.tokenizer.config  # noqa: F401
from gr2jax.config import get_preset, key_value_pairs, parse_value
from gr2jax.data.generate import DataConfig
from gr2jax.eval import benchmark, policies
from gr2jax.eval.rollout import ExecRule, scan_budget
from gr2jax.model import gr2 as gr2_model
from gr2jax.sim import env as sim_env
from gr2jax.sim import render
from gr2jax.sim.task_catalog import TASK_NAMES
from gr2jax.tokenizer import model as tok_model
from gr2jax.train.pipeline import auto_code_patch

KEYS = {"preset": str, "tokenizer": str, "n": int, "chunk_steps": int, "exec": str, "out": str}
KEYS["policy_batch"] = int  # worlds per transformer pass (0 = all at once)
KEYS["steps"] = int  # stop after this many control steps (0 = the full protocol)
# Control steps of the expert's n=1000 run before the chain fixes (H100); the fixed experts
# took 780 (H200), so 900 stays a conservative projection.
EXPERT_STEPS_N1000 = 900


def main(argv: list[str]) -> None:
    args = {"preset": "S", "tokenizer": "default", "n": 1000, "chunk_steps": 60}
    args |= {"exec": "first", "out": "eval_gr2_timing.json", "steps": 0, "policy_batch": 256}
    for k, v in key_value_pairs(argv, KEYS, doc=__doc__):
        args[k] = parse_value(v, KEYS[k], where=k)
    cfg = get_preset("gr2", args["preset"])
    if jax.default_backend() == "gpu":  # as trained and served on a GPU (README)
        cfg = dataclasses.replace(
            cfg, backbone=dataclasses.replace(cfg.backbone, dtype="bfloat16", attention="cudnn")
        )
    tok_cfg = dataclasses.replace(get_preset("tokenizer", args["tokenizer"]), views=cfg.views)
    # The preset fitted to the tokenizer's code grid as the jobs fit it (16x16: 2x2 per token).
    size = DataConfig().image_size  # the cameras of `make data`
    grid = size // tok_cfg.downsample
    cfg = dataclasses.replace(cfg, grid=grid, code_patch=auto_code_patch(grid, cfg.grid))
    key = jax.random.PRNGKey(0)
    params = {
        "model": gr2_model.init_params(key, cfg),
        "tokenizer": tok_model.init_tokenizer(jax.random.fold_in(key, 1), tok_cfg),
    }
    unit = {"mean": np.zeros(15, np.float32), "std": np.ones(15, np.float32)}
    stats = {"robot_obs": unit, "actions": {k: v[:7] for k, v in unit.items()}}
    if args["policy_batch"] < 0:
        raise SystemExit(f"policy_batch={args['policy_batch']} must be >= 0 (0 = all worlds)")
    encode = lambda p, f, v: tok_model.encode(p, f, tok_cfg, v)  # noqa: E731
    policy = policies.gr2_policy(cfg, encode, stats, max_batch=args["policy_batch"] or None)
    cameras = tuple(render.CameraSpec(v, size, size) for v in cfg.views)
    env = sim_env.make_env(sim_env.EnvConfig(cameras=cameras, render_images=True))
    table = np.random.default_rng(0).normal(size=(len(TASK_NAMES), cfg.text_dim))
    table = (table / np.linalg.norm(table, axis=1, keepdims=True)).astype(np.float32)
    t0 = time.perf_counter()
    out = benchmark.evaluate(
        policy,
        params,
        env,
        n=args["n"],
        rule=ExecRule.parse(args["exec"]),
        chunk_steps=args["chunk_steps"],
        table=table,
        progress=False,
        max_total_steps=args["steps"] or None,  # a short run (CPU checks)
    )
    timing = out["timing"]
    per_step = timing["run_s"] / timing["control_steps"]
    worst_steps = scan_budget(5, 360, ExecRule.parse(args["exec"]))
    dev = jax.devices()[0]
    result = {
        "device": f"{dev.platform}:{dev.device_kind}",
        "jax": jax.__version__,
        "preset": args["preset"],
        "params_M": round(sum(x.size for x in jax.tree.leaves(params["model"])) / 1e6, 2),
        "n": args["n"],
        "image_size": size,
        "tokenizer": args["tokenizer"],
        "code_grid": grid,  # codes per side of each view; code_patch x code_patch per token
        "code_patch": cfg.code_patch,
        "views": list(cfg.views),
        "exec": args["exec"],
        "backbone": {"dtype": cfg.backbone.dtype, "attention": cfg.backbone.attention},
        "policy_batch": args["policy_batch"],
        "timing": timing,
        "total_s": round(time.perf_counter() - t0, 2),
        "s_per_control_step": per_step,
        "projected_s_expert_steps": timing["compile_s"] + per_step * EXPERT_STEPS_N1000,
        # Every subtask at its full 360 steps (plus the waits of exec=stride:M).
        "projected_s_worst_case": timing["compile_s"] + per_step * worst_steps,
    }
    print(json.dumps(result, indent=1))
    Path(args["out"]).parent.mkdir(parents=True, exist_ok=True)
    Path(args["out"]).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
