"""Tokenizer encode/decode throughput (frames/s) for a preset at 64x64, on this device.

python benchmarks/bench_tokenizer.py preset=default batch=1024 out=results.json
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
import gr2jax.tokenizer.config  # noqa: F401  (registers presets)
from gr2jax.config import get_preset
from gr2jax.tokenizer.model import decode, encode, init_tokenizer


def main(argv):
    opts = dict(a.split("=", 1) for a in argv)
    gpu = jax.default_backend() == "gpu"
    preset = opts.get("preset", "default" if gpu else "tiny")
    batch = int(opts.get("batch", 1024 if gpu else 16))
    iters = int(opts.get("iters", 10 if gpu else 2))
    cfg = get_preset("tokenizer", preset)
    import dataclasses

    cfg = dataclasses.replace(cfg, views=("static",))
    params = init_tokenizer(jax.random.key(0), cfg)
    frames = jnp.asarray(np.random.default_rng(0).integers(0, 255, (batch, 64, 64, 3), np.uint8))
    results = {
        "device": str(jax.devices()[0].device_kind if gpu else "cpu"),
        "preset": preset,
        "batch": batch,
        "resolution": [64, 64],
        "dtype": cfg.dtype,
    }
    for name, fn, arg in (("encode", encode, frames), ("decode", decode, None)):
        if name == "decode":
            arg = encode(params, frames, cfg)
        f = jax.jit(lambda p, x, fn=fn: fn(p, x, cfg))
        jax.block_until_ready(f(params, arg))
        times = []
        for _ in range(iters):
            t0 = time.perf_counter()
            jax.block_until_ready(f(params, arg))
            times.append(time.perf_counter() - t0)
        results[f"{name}_frames_per_s"] = batch / float(np.median(times))
    print(json.dumps(results))
    out = Path(opts.get("out", "benchmarks/results/tokenizer.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
