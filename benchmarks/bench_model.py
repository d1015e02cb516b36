"""Training throughput / MFU, peak memory and policy latency of GR-2 presets.

    python benchmarks/bench_model.py presets=S,B batch=16,32 remat=none,full \
        out=benchmarks/results/model_h100.json

Every measurement runs in its own process (peak memory is per configuration).

Counts model FLOPs as 6 * (backbone + head params) * tokens plus attention
(12 * layers * width * L^2 per sequence, the full L x L square, fwd + bwd: the usual convention,
whatever part of it the kernel skips) and reports MFU
against the H100's dense bf16 peak (989 TFLOP/s). Timings are medians over timed steps after
warm-up, synchronised with block_until_ready.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax import optim
from gr2jax.config import get_preset
from gr2jax.model import count_params, finetune_loss, init_params, predict_actions, pretrain_loss
from gr2jax.model.gr2 import make_layout
from gr2jax.nn import STEP_SCHEDULES, effective_unroll
from gr2jax.train.steps import init_train_state, make_train_step

PEAK_BF16 = {"H100": 989e12, "H200": 989e12}


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', 'cpu')}"


def peak_flops() -> float | None:
    kind = getattr(jax.devices()[0], "device_kind", "")
    for k, v in PEAK_BF16.items():
        if k in kind:
            return v
    return None


def synthetic_batch(cfg, b, rng):
    t, v, n, k = cfg.history, len(cfg.views), cfg.codes_per_view, cfg.chunk
    codes = rng.integers(0, cfg.codebook_size, (b, t, v, n)).astype(np.int32)
    return {
        "text": rng.normal(size=(b, cfg.text_dim)).astype(np.float32),
        "codes": codes,
        "step_mask": np.ones((b, t), bool),
        "target_codes": np.roll(codes, 1, axis=-1),
        "target_mask": np.ones((b, t), bool),
        "state": rng.normal(size=(b, t, 7)).astype(np.float32),
        "actions": rng.normal(size=(b, t, k, 7)).astype(np.float32),
        "action_mask": np.ones((b, t, k), bool),
    }


def matmul_params(params) -> int:
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    return int(sum(np.prod(x.shape) for path, x in leaves if getattr(path[-1], "key", "") == "w"))


def attention_flops(cfg, batch: int, seq: int) -> float:
    """The attention part of `train_flops`: the full L x L square, fwd + bwd."""
    return 12 * cfg.backbone.depth * cfg.width * seq**2 * batch


def train_flops(cfg, params, batch: int, seq: int) -> float:
    """Model FLOPs of one training step (fwd + bwd) on [batch, seq] tokens (module docstring)."""
    n_matmul = matmul_params(params)  # embedding lookups cost no FLOPs
    return 6 * n_matmul * batch * seq + attention_flops(cfg, batch, seq)


def time_fn(fn, *args, warmup=2, iters=10):
    for _ in range(warmup):
        out = fn(*args)
        jax.block_until_ready(out)
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        out = fn(*args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def train_setup(cfg, mode: str, batch: int, *, abstract: bool = False):
    """(params, state, jitted step, data): the benchmarks' AdamW training step of `mode`
    (pretrain / finetune) on a synthetic batch. abstract: params and state as shapes only
    (for lowering and compiling without allocating); data then stays on the host."""
    finetune = mode == "finetune"
    opt = optim.adamw(1e-4, weight_decay=0.01)
    init = lambda: init_params(jax.random.key(0), cfg, finetune=finetune)  # noqa: E731
    if abstract:
        params = jax.eval_shape(init)
        state = jax.eval_shape(lambda: init_train_state(init(), opt))
    else:
        params = init()
        state = init_train_state(params, opt)
    loss_fn = finetune_loss if finetune else pretrain_loss
    step = jax.jit(make_train_step(loss_fn, cfg, opt), donate_argnums=(0,))
    data = synthetic_batch(cfg, batch, np.random.default_rng(0))
    return params, state, step, (data if abstract else jax.device_put(data))


def timed_train_steps(step, state, data, iters: int, warmup: int = 0):
    """(median seconds per step, state, last metrics): `iters` steps after `warmup` untimed
    ones, each synchronised; the state is threaded through (it is donated)."""
    for _ in range(warmup):
        state, m = step(state, data)
    if warmup:
        jax.block_until_ready(m)
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        state, m = step(state, data)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), state, m


def bench_train(cfg, mode, batch, iters):
    params, state, step, data = train_setup(cfg, mode, batch)
    t_compile = time.perf_counter()
    state, m = step(state, data)
    jax.block_until_ready(m)
    t_compile = time.perf_counter() - t_compile
    dt, state, m = timed_train_steps(step, state, data, iters)
    layout = make_layout(cfg, finetune=mode == "finetune")
    seq = layout.length
    tokens = batch * seq
    n_params = count_params(params)
    n_backbone = count_params(params["backbone"])
    flops = train_flops(cfg, params, batch, seq)
    peak = peak_flops()
    mem = jax.devices()[0].memory_stats() or {}
    return {
        "mode": mode,
        "batch": batch,
        "seq_len": seq,
        "params": n_params,
        "backbone_params": n_backbone,
        "step_s": dt,
        "tokens_per_s": tokens / dt,
        "tflops": flops / dt / 1e12,
        "mfu": (flops / dt / peak) if peak else None,
        "compile_s": t_compile,
        "loss": float(m["loss"]),
        "peak_mem_gb": mem.get("peak_bytes_in_use", 0) / 1e9,
    }


def bench_latency(cfg, iters=50):
    params = init_params(jax.random.key(0), cfg)
    b = synthetic_batch(cfg, 1, np.random.default_rng(1))
    obs = jax.device_put({k: b[k] for k in ("codes", "state", "step_mask")})
    text = jax.device_put(b["text"])
    dt, _ = time_fn(
        lambda o, t: predict_actions(params, cfg, o, t), obs, text, warmup=3, iters=iters
    )
    return {"batch": 1, "views": len(cfg.views), "latency_ms": dt * 1e3}


def run_isolated(argv: list[str]) -> dict:
    """One measurement in a fresh process, so peak memory and compile caches are its own."""
    proc = subprocess.run(
        [sys.executable, __file__, "single=1", *argv], capture_output=True, text=True
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode or not lines:
        return {"error": (proc.stderr or proc.stdout)[-400:]}
    return json.loads(lines[-1])


def use_diagnostic_mask(kind: str) -> None:
    """Swap the backbone's attention pattern (diagnosis only). step: the StepCausal prefix calls
    the model uses; dense: the same pattern as a [B, 1, L, L] mask (a bias in cuDNN, the path
    before StepCausal); causal: a plain causal mask; none: no mask. Runs inside the isolated
    process."""
    if kind in ("step", "block"):  # "block": the name results files before StepCausal used
        return
    if kind not in ("dense", "obs_bias", "causal", "none"):
        raise SystemExit(f"mask={kind!r}; expected step, dense, obs_bias, causal or none")
    import functools

    from gr2jax.model import gr2 as gr2_model

    if kind == "obs_bias":
        sys.modules["gr2jax.nn.attention"]._step_causal_attention = obs_bias_step_causal
        return

    if kind == "dense":
        gr2_model.attention_pattern = lambda layout, step_mask, schedule: gr2_model.attention_mask(
            layout, step_mask
        )
        return
    gr2_model.attention_pattern = lambda layout, step_mask, schedule: None
    if kind == "causal":
        gr2_model.nn.stack = functools.partial(gr2_model.nn.stack, causal=True)


def obs_bias_step_causal(q, k, v, m, implementation):
    """StepCausal as one kernel call (diagnosis): every query against the observation keys of all
    steps ([L, T * n], half the dense square) under a block-causal mask, instead of one call per
    step over its reversed key prefix."""
    att = sys.modules["gr2jax.nn.attention"]  # the module (gr2jax.nn.attention is the function)
    b, length, h, dh = q.shape
    slots = np.asarray(m.key_slots)
    n = len(slots)
    pick = lambda x: x.reshape(b, m.steps, m.step_len, h, dh)[:, :, slots].reshape(  # noqa: E731
        b, m.steps * n, h, dh
    )
    t_query = np.repeat(np.arange(m.steps), m.step_len)
    t_key = np.repeat(np.arange(m.steps), n)
    mask = jax.numpy.asarray(t_key[None, :] <= t_query[:, None])[None, None]  # [1, 1, L, T n]
    if m.first_valid is not None:
        real = jax.numpy.asarray(t_key)[None, :] >= m.first_valid[:, None]  # [B, T n]
        mask = mask & real[:, None, None, :]
    if implementation == "cudnn":
        return att._dot_product_attention_cudnn(q, pick(k), pick(v), mask, False)
    return att.dot_product_attention_xla(q, pick(k), pick(v), mask)


def preset_config(
    preset: str,
    dtype: str,
    attention: str,
    remat: str = "none",
    schedule: str = "loop",
    unroll: int = 0,
):
    """The GR-2 preset with the backbone's compute dtype, attention kernel, remat, step-attention
    schedule and layer-scan unroll set. `preset` may name a code grid and code patch after an
    "@", e.g. "B@16p2": preset B on 16x16 codes per view in 2x2 blocks per image token."""
    preset, _, codes = preset.partition("@")
    base = get_preset("gr2", preset)
    if codes:
        grid, _, patch = codes.partition("p")
        base = dataclasses.replace(base, grid=int(grid), code_patch=int(patch or 1))
    backbone = dataclasses.replace(
        base.backbone,
        dtype=dtype,
        attention=attention,
        remat=remat,
        step_attention=schedule,
        scan_unroll=unroll,
    )
    return dataclasses.replace(base, backbone=backbone)


def preset_depth(name: str) -> int:
    """Backbone depth of a `preset_config` name ("B", "B@16p2", ...)."""
    return get_preset("gr2", name.partition("@")[0]).backbone.depth


def single(opts):
    use_diagnostic_mask(opts.get("mask", "step"))
    cfg = preset_config(
        opts["preset"],
        opts["dtype"],
        opts["attention"],
        opts.get("remat", "none"),
        opts.get("schedule", "loop"),
        int(opts.get("unroll", 0)),
    )
    if opts["mode"] == "latency":
        r = bench_latency(cfg)
    else:
        r = bench_train(cfg, opts["mode"], int(opts["batch"]), int(opts["iters"]))
    print(json.dumps(r), flush=True)


def write_results(out: Path, results: dict) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=1))
    tmp.replace(out)


CONFIG_DEFAULTS = ("step", "loop", "0")  # mask, schedule, unroll (0 = the model's auto)


def parse_config(text: str) -> tuple[str, ...]:
    """ "preset:remat:mode:batch[:mask[:schedule[:unroll]]]" -> a 7-tuple, defaults filled."""
    fields = text.split(":")
    if not 4 <= len(fields) <= 7:
        raise SystemExit(
            f"configs entry {text!r}: expected preset:remat:mode:batch[:mask[:schedule[:unroll]]]"
        )
    return tuple(fields) + CONFIG_DEFAULTS[len(fields) - 4 :]


def main(argv):
    opts = dict(a.split("=", 1) for a in argv)
    if opts.get("single"):
        return single(opts)
    presets = opts.get("presets", "S,B").split(",")
    batches = [int(b) for b in opts.get("batch", "16").split(",")]
    iters = int(opts.get("iters", 10))
    dtype = opts.get("dtype", "bfloat16" if jax.default_backend() == "gpu" else "float32")
    attention = opts.get("attention", "cudnn" if jax.default_backend() == "gpu" else "xla")
    remats = opts.get("remat", "none").split(",")
    masks = opts.get("mask", "step").split(",")
    modes = opts.get("modes", "pretrain,finetune").split(",")
    results = {
        "device": device_name(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "dtype": dtype,
        "attention": attention,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "runs": [],
        "latency": [],
    }
    out = Path(opts.get("out", "benchmarks/results/model.json"))
    common = [f"dtype={dtype}", f"attention={attention}", f"iters={iters}"]
    schedule, unroll = opts.get("schedule", "loop"), opts.get("unroll", "0")
    grid = [
        (name, remat, mode, b, mask, schedule, unroll)
        for name in presets
        for remat in remats
        for mode in modes
        for b in batches
        for mask in masks
    ]
    if "configs" in opts:  # preset:remat:mode:batch[:mask[:schedule[:unroll]]] separated by ","
        grid = [parse_config(c) for c in opts["configs"].split(",")]
    for name, remat, mode, b, mask, sched, unr in grid:
        argv_one = [f"preset={name}", f"remat={remat}", f"mode={mode}", f"batch={b}"]
        r = run_isolated([*argv_one, f"mask={mask}", f"schedule={sched}", f"unroll={unr}", *common])
        r.update(
            preset=name,
            remat=remat,
            mode=mode,
            batch=int(b),
            mask=mask,
            schedule=sched,
            # as run: 0 (auto) resolved for this backend, so rows compare across versions
            unroll=effective_unroll(int(unr), preset_depth(name)),
        )
        print(json.dumps(r), flush=True)
        results["runs"].append(r)
        write_results(out, results)  # after every run: a time-boxed call keeps what it measured
    latency_presets = dict.fromkeys(g[0] for g in grid) if opts.get("latency", "1") != "0" else {}
    # latency_schedules=loop,batched,dense: predict_actions under each StepCausal schedule (at
    # batch 1 the loop's ten small attention calls per layer are mostly launch overhead), and
    # "dense": the same pattern as one masked call per layer (the path before StepCausal).
    latency_schedules = opts.get("latency_schedules", "loop").split(",")
    for sched in latency_schedules:
        if sched not in (*STEP_SCHEDULES, "dense"):
            raise SystemExit(f"latency_schedules: {sched!r}; expected {STEP_SCHEDULES} or dense")
    for name, sched in ((n, s) for n in latency_presets for s in latency_schedules):
        how = ["mask=dense", "schedule=loop"] if sched == "dense" else [f"schedule={sched}"]
        lat = run_isolated([f"preset={name}", "mode=latency", "batch=1", *how, *common])
        # as run: the auto unroll resolved on this backend (the latency process passes none)
        unroll = effective_unroll(0, preset_depth(name))
        lat.update(preset=name, schedule=sched, unroll=unroll)
        print(json.dumps(lat), flush=True)
        results["latency"].append(lat)
        write_results(out, results)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
