"""Per-task success of the scripted experts over randomised feasible starts.

    python benchmarks/expert_report.py n=100 variants=A,B,C,D out=benchmarks/results/experts.json
    python benchmarks/expert_report.py n=8 variants=D tasks=open_drawer,turn_on_led

Arguments are key=value: n (starts per task per variant), variants, tasks (default all 34),
max_steps (per subtask, 360), batch (worlds per jitted call, default all), seed, wall_contacts
(1: blocks also collide with the drawer walls and door, EnvConfig.wall_contacts), out (JSON;
a Markdown table is written next to it with the .md suffix).

Starts are drawn from CALVIN's symbolic initial states (calvin.md: 1-2 blocks on the table, at
most one block per shelf spot) filtered by the task's precondition, with a random LED, bulb,
door, drawer and yaw seed. Tasks whose CALVIN precondition is a grasped or stacked block run
the expert through the set-up tasks first, as in a CALVIN chain, and count the task itself:
place_in_* and stack_block run after lift_<c>_block_table; unstack_block after a lift and a
stack_block; lift_<c>_block_drawer after lift_<c>_block_table and place_in_drawer (CALVIN's
chains are the only way a block gets into the drawer; env.py's drawer layout puts the inner block
of variants C and D out of the arm's straight-down reach, see experts.py). A start
whose set-up failed counts as a failure of the task (the JSON also gives the set-up success).
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import parse_value
from gr2jax.sim import env as sim_env
from gr2jax.sim import experts, scene
from gr2jax.sim.task_catalog import TASK_INDEX, TASK_NAMES

PLACES = ("table", "slider_right", "slider_left")
N_PRE = 2  # set-up tasks before the measured one (-1 = none)


def calvin_states() -> list[dict]:
    """CALVIN's 192 symbolic initial states (grasped = 0) as dicts."""
    out = []
    for led, bulb, slider, drawer, r, b, p in itertools.product(
        (0, 1), (0, 1), ("right", "left"), ("closed", "open"), PLACES, PLACES, PLACES
    ):
        blocks = (r, b, p)
        n_table = sum(x == "table" for x in blocks)
        if n_table not in (1, 2):
            continue
        if (
            sum(x == "slider_right" for x in blocks) > 1
            or sum(x == "slider_left" for x in blocks) > 1
        ):
            continue
        out.append(
            dict(led=led, lightbulb=bulb, slider=slider, drawer=drawer, red=r, blue=b, pink=p)
        )
    return out


def _feasible(task: str, st: dict) -> list[tuple[dict, list[str]]]:
    """(state, set-up tasks) pairs under which `task` can run from `st`; [] if none."""
    colours = scene.BLOCKS
    table = [c for c in colours if st[c] == "table"]
    parts = task.split("_")
    if task == "push_into_drawer":
        ok = st["drawer"] == "open" and len(table) == 1
        return [(st, [])] if ok else []
    if task.startswith(("rotate_", "push_")):
        return [(st, [])] if st[parts[1]] == "table" else []
    if task == "move_slider_left":
        return [(st, [])] if st["slider"] == "right" else []
    if task == "move_slider_right":
        return [(st, [])] if st["slider"] == "left" else []
    if task == "open_drawer":
        return [(st, [])] if st["drawer"] == "closed" else []
    if task == "close_drawer":
        return [(st, [])] if st["drawer"] == "open" else []
    if task.startswith("lift_"):
        c, where = parts[1], parts[-1]
        if where == "table":
            return [(st, [])] if st[c] == "table" else []
        if where == "slider":
            ok = (st[c] == "slider_left" and st["slider"] == "right") or (
                st[c] == "slider_right" and st["slider"] == "left"
            )
            return [(st, [])] if ok else []
        if st[c] == "table" and st["drawer"] == "open":
            return [(st, [f"lift_{c}_block_table", "place_in_drawer"])]
        return []
    if task == "place_in_slider":
        return [(st, [f"lift_{c}_block_table"]) for c in table]
    if task == "place_in_drawer":
        if st["drawer"] != "open":
            return []
        return [(st, [f"lift_{c}_block_table"]) for c in table]
    if task == "stack_block":
        return [(st, [f"lift_{c}_block_table"]) for c in table] if len(table) == 2 else []
    if task == "unstack_block":
        if len(table) != 2:
            return []
        return [(st, [f"lift_{c}_block_table", "stack_block"]) for c in table]
    if task == "turn_on_lightbulb":
        return [(st, [])] if st["lightbulb"] == 0 else []
    if task == "turn_off_lightbulb":
        return [(st, [])] if st["lightbulb"] == 1 else []
    if task == "turn_on_led":
        return [(st, [])] if st["led"] == 0 else []
    if task == "turn_off_led":
        return [(st, [])] if st["led"] == 1 else []
    raise KeyError(task)


def draw_starts(task: str, variant: str, n: int, rng: np.random.Generator):
    """n (ResetSpec, task_ids [N_PRE + 1]) for one task in one variant."""
    options = [o for st in calvin_states() for o in _feasible(task, st)]
    if not options:
        raise ValueError(f"no feasible start for {task}")
    rows = []
    for _ in range(n):
        st, pre = options[rng.integers(len(options))]
        spec = sim_env.make_spec(variant, seed=int(rng.integers(1 << 30)), **st)
        ids = [-1] * (N_PRE - len(pre)) + [TASK_INDEX[t] for t in pre] + [TASK_INDEX[task]]
        rows.append((spec, np.array(ids, np.int32)))
    return rows


def make_runner(env, max_steps: int):
    """jit(vmap) of the expert chain over (keys, specs, task_ids [B, N_PRE + 1])."""
    total = (N_PRE + 1) * max_steps

    def one(key, spec, ids):
        res, _ = experts.run_chain_full(env, key, spec, ids, max_steps, total, early_exit=True)
        return res

    return jax.jit(jax.vmap(one))


def _device_name() -> str:
    d = jax.devices()[0]
    kind = getattr(d, "device_kind", d.platform)
    if d.platform == "cpu":
        return f"cpu ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"
    return f"{d.platform}: {kind}"


def evaluate(env, task_names, variants, n, max_steps=360, batch=None, seed=0, log=print):
    rng = np.random.default_rng(seed)
    rows = []  # (task, variant, spec, ids)
    for v in variants:
        for t in task_names:
            for spec, ids in draw_starts(t, v, n, rng):
                rows.append((t, v, spec, ids))
    runner = make_runner(env, max_steps)
    batch = len(rows) if batch is None else int(batch)
    succ, steps = [], []
    t0 = time.time()
    for i in range(0, len(rows), batch):
        chunk = rows[i : i + batch]
        pad = batch - len(chunk)
        chunk_p = chunk + [chunk[-1]] * pad
        specs = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[r[2] for r in chunk_p])
        ids = jnp.asarray(np.stack([r[3] for r in chunk_p]))
        keys = jax.random.split(jax.random.PRNGKey(seed + i), len(chunk_p))
        res = runner(keys, specs, ids)
        succ.append(np.asarray(res.success)[: len(chunk)])
        steps.append(np.asarray(res.steps)[: len(chunk)])
        log(f"  {i + len(chunk)}/{len(rows)} episodes, {time.time() - t0:.0f} s")
    succ, steps = np.concatenate(succ), np.concatenate(steps)
    per = {}
    for j, (t, v, _, ids) in enumerate(rows):
        e = per.setdefault(t, {}).setdefault(v, {"n": 0, "success": 0, "setup_ok": 0, "steps": []})
        e["n"] += 1
        has_pre = ids[:-1] >= 0
        setup_ok = bool(np.all(succ[j, :-1][has_pre])) if has_pre.any() else True
        e["setup_ok"] += int(setup_ok)
        e["success"] += int(succ[j, -1])
        if succ[j, -1]:
            e["steps"].append(int(steps[j, -1]))
    for t in per:
        for v in per[t]:
            e = per[t][v]
            e["rate"] = e["success"] / e["n"]
            e["mean_steps"] = float(np.mean(e["steps"])) if e["steps"] else None
            del e["steps"]
    return per, time.time() - t0


def to_markdown(per, variants, device, n) -> str:
    lines = [
        f"Expert success per task (N = {n} starts per task per variant; device: {device})",
        "",
        "| task | " + " | ".join(variants) + " | all | mean steps |",
        "|---|" + "---|" * (len(variants) + 2),
    ]
    for t in TASK_NAMES:
        if t not in per:
            continue
        cells = [f"{per[t][v]['rate']:.2f}" for v in variants]
        tot = sum(per[t][v]["success"] for v in variants) / sum(per[t][v]["n"] for v in variants)
        ms = [per[t][v]["mean_steps"] for v in variants if per[t][v]["mean_steps"] is not None]
        mean_steps = f"{np.mean(ms):.0f}" if ms else "-"
        lines.append(f"| {t} | " + " | ".join(cells) + f" | {tot:.2f} | {mean_steps} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    args = dict(a.split("=", 1) for a in (sys.argv[1:] if argv is None else argv))
    n = int(args.get("n", 8))
    variants = args.get("variants", "A,B,C,D").split(",")
    task_names = args["tasks"].split(",") if "tasks" in args else list(TASK_NAMES)
    max_steps = int(args.get("max_steps", 360))
    batch = args.get("batch")
    seed = int(args.get("seed", 0))
    out = args.get("out")
    wall_contacts = parse_value(args.get("wall_contacts", "false"), bool, where="wall_contacts")
    cfg = sim_env.EnvConfig(render_images=False, wall_contacts=wall_contacts)
    env = sim_env.make_env(cfg)
    device = _device_name()
    print(f"device: {device}; {len(task_names)} tasks x {len(variants)} variants x {n} starts")
    per, wall = evaluate(env, task_names, variants, n, max_steps, batch, seed)
    md = to_markdown(per, variants, device, n)
    print(md)
    low = [t for t in per if min(per[t][v]["rate"] for v in variants) < 0.95]
    print("below 95% in some variant:", low)
    if out:
        os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
        result = {
            "device": device,
            "jax": jax.__version__,
            "n_per_task_per_variant": n,
            "variants": variants,
            "max_steps": max_steps,
            "wall_contacts": wall_contacts,
            "wall_s": wall,
            "per_task": per,
        }
        tmp = out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(result, f, indent=1)
        os.replace(tmp, out)
        with open(os.path.splitext(out)[0] + ".md", "w") as f:
            f.write(md)
        print("wrote", out)


if __name__ == "__main__":
    main()
