"""Where demonstration generation spends its time: one batched Runner, timed per phase.

    python benchmarks/profile_datagen.py batch=1024 chunks=6 out=profile_datagen.json \
        [tokenizer=checkpoints/tokenizer_default]

Phases of one refill loop (gr2jax/rollout/engine.py run_rollouts): reset + merge of refilled
worlds, the jitted chunk (device), copying its records to the host, and the host's cutting of
them into episodes (_Track.add). Then each per-step piece of the chunk alone, vmapped over the
same worlds: observe (render both cameras), the expert's act, the oracle's task_state, env.step.
With tokenizer=, each chunk's live frames are encoded on the device in packs (`encode_s`,
as make_data tokenizer= does it; then the last chunk again with other pack sizes and the views
merged) and only the frames=sample rollouts' frames are copied to the host.
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import key_value_pairs, parse_value
from gr2jax.data import generate as gen
from gr2jax.rollout import engine

KEYS = {"batch": int, "chunks": int, "chunk": int, "out": str, "reps": int, "tokenizer": str}


def _timed(fn, *args, reps: int):
    out = jax.block_until_ready(fn(*args))  # compile
    t0 = time.perf_counter()
    for _ in range(reps):
        out = jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t0) / reps, out


def main(argv):
    args = {"batch": 1024, "chunks": 6, "chunk": 32, "out": "profile_datagen.json", "reps": 5}
    args["tokenizer"] = ""
    for k, v in key_value_pairs(argv, KEYS, doc=__doc__):
        args[k] = parse_value(v, KEYS[k], where=k)
    b = args["batch"]
    cfg = gen.get_data_config(
        "large",
        [
            f"batch={b}",
            f"chunk={args['chunk']}",
            f"demos.singles_per_variant={b}",
            "demos.chains_per_variant=0",
        ],
    )
    t0 = time.perf_counter()
    runner = gen.runner_for(cfg)
    plan = gen.plan_demos(cfg)[:b]
    encode = None
    if args["tokenizer"]:
        from gr2jax.tokenizer import model as tok_model
        from gr2jax.tokenizer.checkpoints import load_tokenizer
        from gr2jax.tokenizer.store import store_views

        tok = load_tokenizer(args["tokenizer"])
        views = store_views(tok, gen.CAMERAS)
        encode = gen.frame_encoder(tok, views)
    wants = [encode is None or gen.keeps_frames("sample", r.rid) for r in plan]
    tracks = [gen._Track(r, cfg.video, w) for r, w in zip(plan, wants, strict=True)]
    t_build = time.perf_counter() - t0
    rows = []
    worlds = None
    for i in range(args["chunks"]):
        t0 = time.perf_counter()
        if worlds is None:
            worlds = runner.begin(runner.reset(*gen.reset_inputs(cfg, plan)))
            jax.block_until_ready(worlds)
        t1 = time.perf_counter()
        worlds, rec = runner.chunk(worlds)
        jax.block_until_ready(rec)
        t2 = time.perf_counter()
        raw = rec  # the last chunk's frames: the encoder variants below are timed on them
        live = int(np.asarray(rec["live"]).sum())
        if encode is not None:
            rec = jax.block_until_ready(engine._with_on_device(rec, encode, live))
        t_enc = time.perf_counter()
        rec = jax.device_get(engine._with_wanted_frames(rec, wants))
        t3 = time.perf_counter()
        finished = sum(bool(t.add(rec, j)) for j, t in enumerate(tracks) if not t.finished)
        t4 = time.perf_counter()
        rows.append(
            {
                "chunk": i,
                "reset_s": t1 - t0,
                "device_chunk_s": t2 - t1,
                "encode_s": t_enc - t2,
                "device_get_s": t3 - t_enc,
                "host_cut_s": t4 - t3,
                "live_steps": live,
                "finished": finished,
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    from gr2jax.sim import tasks

    env, pol = runner.env, runner.policy
    s = worlds.slots
    task = s.params.tasks[:, 0]
    reps = args["reps"]
    pieces = {}
    pieces["observe_s"], _ = _timed(jax.jit(jax.vmap(env.observe)), s.env, reps=reps)
    table = runner.instruction_table[task]
    act = jax.jit(lambda c, e, t: pol.act(None, c, e, None, t, table))
    pieces["expert_act_s"], _ = _timed(act, worlds.policy, s.env, task, reps=reps)
    pieces["task_state_s"], _ = _timed(
        jax.jit(jax.vmap(lambda e: tasks.task_state(env, e))), s.env, reps=reps
    )
    zero = jnp.zeros((b, 7), jnp.float32)
    pieces["env_step_s"], _ = _timed(jax.jit(jax.vmap(env.step)), s.env, zero, reps=reps)
    step = jax.jit(lambda w: runner._step(None, runner.instruction_table, w))
    pieces["one_step_all_s"], _ = _timed(step, worlds, reps=reps)
    if encode is not None:  # the encoder's arithmetic: how close its time is to the card's
        frames = jnp.zeros((b, *runner.cameras["static"], 3), jnp.uint8)
        one = jax.jit(lambda p, f: tok_model.encode(p, f, tok.cfg, "static"))
        # The lowered program's cost: a GPU's compiled cost analysis leaves cuDNN convolutions
        # out (0.03 instead of 3.0 GFLOP a frame on an H200).
        cost = one.lower(tok.params, frames).cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        flops = (cost or {}).get("flops")  # None where jax gives no analysis (0.11 on a GPU)
        gflop = float(flops) / b / 1e9 if flops else None
        pieces["encode_gflop_per_frame"] = gflop
        pieces["encode_one_step_s"], _ = _timed(one, tok.params, frames, reps=reps)
        steady = [r for r in rows[1:]] or rows[:1]
        frames_encoded = np.mean([r["live_steps"] for r in steady]) * len(views)
        pieces["encode_tflop_per_s"] = (
            gflop * frames_encoded / np.mean([r["encode_s"] for r in steady]) / 1e3
            if gflop
            else None
        )
        # The same chunk's live frames encoded with other batchings (packs per chunk, the views
        # in one call): the codes are the same, only the time may differ.
        n_live = int(np.asarray(raw["live"]).sum())
        base = jax.device_get(engine._with_on_device(raw, encode, n_live)["codes"])
        variants = {}
        for packs in (8, 16, 32):
            for merge in (False, True) if tok.cfg.shared_views else (False,):
                fn = gen.frame_encoder(tok, views, merge_views=merge)
                run = lambda r, fn=fn, packs=packs: engine._with_on_device(r, fn, n_live, packs)  # noqa: E731
                secs, out = _timed(run, raw, reps=reps)
                same = np.mean([np.mean(np.asarray(out["codes"][v]) == base[v]) for v in views])
                variants[f"packs{packs}_merge{int(merge)}"] = {
                    "s": secs,
                    "codes_equal": float(same),
                }
        pieces["encode_variants"] = variants
    device = jax.devices()[0]
    report = {
        "device": f"{device.platform}:{device.device_kind}",
        "jax": jax.__version__,
        "batch": b,
        "chunk": args["chunk"],
        "tokenizer": args["tokenizer"] or None,
        "runner_build_s": t_build,
        "chunks": rows,
        "per_step_pieces": pieces,
        "note": "chunk 0 includes compiling reset and the chunk (and the encoder); per-step "
        "pieces are one vmapped call over all worlds (mean of reps after a compile)",
    }
    print(json.dumps(pieces))
    with open(args["out"], "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1:])
