"""Demonstrations generated per second (expert rollouts, both cameras rendered, written to disk).

    python benchmarks/bench_data.py singles=100 chains=0 batch=1024 out=bench_data.json

Runs `make_data` (what=demos, the large preset's execution settings) into a temporary folder
and reports episodes, control steps and frames per second of wall-clock. The wall-clock counts
everything a user waits for: compiling the batched runner, the rollouts, and writing the
success-filtered episodes; the JSON gives the compile-free rate too, from a second identical
run in the same process (a persistent compile cache then holds the runner).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import jax

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import key_value_pairs, parse_value
from gr2jax.data.generate import get_data_config, make_data
from gr2jax.data.store import open_dataset

KEYS = {"singles": int, "chains": int, "batch": int, "variants": str, "out": str, "repeat": int}


def one_run(cfg, root: Path, name: str) -> dict:
    t0 = time.perf_counter()
    result = make_data(cfg, root / name, preset="bench", what=("demos",), progress=False)["demos"]
    seconds = time.perf_counter() - t0
    ds = open_dataset(result.path)
    steps = int(ds.meta["num_steps"])
    cameras = len(ds.meta["cameras"])
    return {
        "seconds": seconds,
        "episodes": result.num_episodes,
        "control_steps": steps,
        "demos_per_s": result.num_episodes / seconds,
        "control_steps_per_s": steps / seconds,
        "frames_per_s_all_cameras": steps * cameras / seconds,
        "generation": result.info,
    }


def main(argv: list[str]) -> None:
    gpu = jax.default_backend() == "gpu"
    args = {"singles": 100 if gpu else 2, "chains": 0, "batch": 1024 if gpu else 8}
    args |= {"variants": "ABCD", "out": "bench_data.json", "repeat": 2}
    for k, v in key_value_pairs(argv, KEYS, doc=__doc__):
        args[k] = parse_value(v, KEYS[k], where=k)
    cfg = get_data_config(
        "large",
        [
            f"batch={args['batch']}",
            f"variants={','.join(args['variants'].replace(',', ''))}",
            f"demos.singles_per_variant={args['singles']}",
            f"demos.chains_per_variant={args['chains']}",
        ],
    )
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        # A persistent compile cache lets run 1+ load the runner run 0 compiled (a new Runner's
        # closures would otherwise compile again).
        jax.config.update("jax_compilation_cache_dir", str(Path(tmp) / "jax_cache"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        for i in range(args["repeat"]):
            runs.append(one_run(cfg, Path(tmp), f"run{i}"))
            print(json.dumps({k: v for k, v in runs[-1].items() if k != "generation"}))
    device = jax.devices()[0]
    report = {
        "device": f"{device.platform}:{device.device_kind}",
        "jax": jax.__version__,
        "config": {k: args[k] for k in ("singles", "chains", "batch", "variants")},
        "image_size": cfg.image_size,
        "runs": runs,
        "note": "run 0 includes compiling the batched runner; later runs load it from a "
        "persistent compile cache. Steps and frames count the kept (successful) episodes only, "
        "so they are below what the simulator stepped.",
    }
    Path(args["out"]).write_text(json.dumps(report, indent=1))
    print(f"wrote {args['out']}")


if __name__ == "__main__":
    main(sys.argv[1:])
