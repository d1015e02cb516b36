"""Tokenizer encode/decode throughput (frames/s) for a preset at 64x64, on this device, and the
host's time to make one training batch (ms) of the default training preset: plain, augmented
as training does it (draws on the host, pictures changed in the jitted step) and augmented
with the numpy reference on the host (what training did before).

python benchmarks/bench_tokenizer.py preset=default batch=1024 out=results.json
"""

from __future__ import annotations

import dataclasses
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


def host_batch_ms(pool: int = 4096, iters: int = 50) -> dict:
    """Median ms per training batch of the `default` tokenizer preset's augmentation (2 views,
    64x64), at 32 frames per view as recorded in tokenizer_cpu_host_batch.json."""
    from gr2jax.tokenizer.augment import augment_frames
    from gr2jax.tokenizer.train import sample_batch

    cfg = dataclasses.replace(get_preset("tokenizer_train", "default"), batch_size=32)
    rng = np.random.default_rng(0)
    frames = {v: rng.integers(0, 255, (pool, 64, 64, 3), np.uint8) for v in ("static", "wrist")}
    plain = dataclasses.replace(cfg, augment_shift=0, augment_flip=False, augment_colour=0.0)

    def numpy_reference(step):
        batch = sample_batch(frames, step, plain)
        r = np.random.default_rng(step)
        kw = dict(shift=cfg.augment_shift, flip=cfg.augment_flip, colour=cfg.augment_colour)
        return {v: augment_frames(b, r, **kw) for v, b in batch.items()}

    out = {"batch_size": cfg.batch_size, "views": 2}
    for name, make in (
        ("plain", lambda s: sample_batch(frames, s, plain)),
        ("augmented_draws_only", lambda s: sample_batch(frames, s, cfg)),
        ("augmented_numpy_on_host", numpy_reference),
    ):
        times = []
        for s in range(iters):
            t0 = time.perf_counter()
            make(s)
            times.append(time.perf_counter() - t0)
        out[name] = 1e3 * float(np.median(times))
    return out


def main(argv):
    opts = dict(a.split("=", 1) for a in argv)
    gpu = jax.default_backend() == "gpu"
    preset = opts.get("preset", "default" if gpu else "tiny")
    batch = int(opts.get("batch", 1024 if gpu else 16))
    iters = int(opts.get("iters", 10 if gpu else 2))
    cfg = get_preset("tokenizer", preset)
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
    results["host_batch_ms"] = host_batch_ms()
    print(json.dumps(results))
    out = Path(opts.get("out", "benchmarks/results/tokenizer.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
