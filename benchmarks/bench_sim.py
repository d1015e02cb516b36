"""Benchmark the batched desk world: world-steps/s and rendered frames/s.

    python benchmarks/bench_sim.py --worlds 1 64 --steps 5 --out bench_sim.json

A world-step is one physics step of one world (7 per 30 Hz control step by default); a frame
is one camera image of one world at the configured resolution. Compile time is reported apart
from the timed runs. Results (with the device named) go to --out as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import jax
import jax.numpy as jnp

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.sim import env as sim_env
from gr2jax.sim import render


def _specs(n: int) -> sim_env.ResetSpec:
    places = [
        ("table", "table", "slider_left"),
        ("table", "slider_right", "table"),
        ("slider_left", "table", "slider_right"),
    ]
    rows = [
        sim_env.make_spec(
            i % 4,
            led=i % 2,
            lightbulb=(i // 2) % 2,
            slider="left" if i % 3 else "right",
            drawer="open" if i % 2 else "closed",
            red=places[i % 3][0],
            blue=places[i % 3][1],
            pink=places[i % 3][2],
            seed=i,
        )
        for i in range(n)
    ]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *rows)


def _timed(fn, *args, repeats: int):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = jax.block_until_ready(fn(*args))
    return out, compile_s, (time.perf_counter() - t0) / repeats


def bench(worlds: list[int], steps: int, resolution: int, wall_contacts: bool = False) -> dict:
    cfg = sim_env.EnvConfig(
        cameras=(
            render.CameraSpec("static", resolution, resolution),
            render.CameraSpec("wrist", resolution, resolution),
        ),
        wall_contacts=wall_contacts,
    )
    env = sim_env.make_env(cfg)

    def rollout(state, actions):  # actions [T, B, 7]
        return jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), None), state, actions)[0]

    rollout = jax.jit(rollout)
    results = {
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.default_backend(),
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "substeps": cfg.substeps,
        "wall_contacts": cfg.wall_contacts,
        "control_hz": cfg.control_hz,
        "resolution": resolution,
        "runs": [],
    }
    for n in worlds:
        state = env.reset_batch(jax.random.split(jax.random.PRNGKey(0), n), _specs(n))
        actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, n, 7), minval=-1, maxval=1)
        _, c_step, t_step = _timed(rollout, state, actions, repeats=2)
        _, c_obs, t_obs = _timed(env.observe_batch, state, repeats=2)
        run = {
            "worlds": n,
            "control_steps": steps,
            "world_steps_per_s": n * steps * cfg.substeps / t_step,
            "control_steps_per_s": n * steps / t_step,
            # one observe renders every camera of every world: n images per camera in t_obs
            "frames_per_s_per_camera": n / t_obs,
            "frames_per_s_all_cameras": n * len(cfg.cameras) / t_obs,
            "observe_s": t_obs,
            "compile_step_s": c_step,
            "compile_observe_s": c_obs,
        }
        print(json.dumps(run), flush=True)
        results["runs"].append(run)
    return results


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worlds", type=int, nargs="+", default=[1, 64])
    p.add_argument("--steps", type=int, default=5, help="control steps per timed rollout")
    p.add_argument("--resolution", type=int, default=64)
    p.add_argument("--out", default="bench_sim.json")
    p.add_argument(
        "--wall-contacts", action="store_true", help="blocks also collide with drawer walls, door"
    )
    return p


def main(argv=None) -> None:
    p = parser()
    args = p.parse_args(argv)
    if any(n < 1 for n in args.worlds) or args.steps < 1 or args.resolution < 8:
        p.error("--worlds and --steps must be >= 1 and --resolution >= 8")
    results = bench(args.worlds, args.steps, args.resolution, args.wall_contacts)
    folder = os.path.dirname(os.path.abspath(args.out))
    with tempfile.NamedTemporaryFile("w", dir=folder, delete=False, suffix=".tmp") as f:
        json.dump(results, f, indent=2)
    os.replace(f.name, args.out)  # atomic: a crash never leaves half a results file
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
