"""A persistent XLA compilation cache for the command-line entry points.

The second `make pretrain`, `make finetune`, `make tokenizer` or `make eval-sim` on a machine
loads its compiled programs (training steps, batched simulator rollouts, even the eager
initialisers) from disk instead of compiling them again. On the 2-core CPU a second
`make eval-sim` (expert, n=8) takes 64 s instead of 112 s, and the tiny model's initialisation
about 5 s instead of 10 s (18 s before nn.truncated_normal bucketed its draw lengths;
benchmarks/results/compile_cache_cpu.json). JAX keys each entry by
the program, the jax/jaxlib version, the device and the XLA flags, so a stale entry is never
used.

Only the `experiments/` scripts turn it on (under `__main__`); the library, the tests and the
benchmarks (whose compile times are part of what they measure) never do.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "GR2JAX_COMPILATION_CACHE"  # a directory; "0", "off" or "" turns the cache off
DEFAULT_DIR = Path("~/.cache/gr2jax/xla")
OFF = ("", "0", "off", "false", "no")
# Programs that compiled faster than this are not worth a file (most eager ops compile in
# milliseconds; the initialisers' random draws take ~0.3 s each on the CPU).
MIN_COMPILE_SECONDS = 0.1


def cache_dir(env: dict | None = None) -> Path | None:
    """The cache directory the environment asks for (default DEFAULT_DIR), or None for off."""
    value = (os.environ if env is None else env).get(ENV)
    if value is None:
        return DEFAULT_DIR.expanduser()
    if value.strip().lower() in OFF:
        return None
    return Path(value).expanduser()


def enable_compilation_cache(env: dict | None = None) -> Path | None:
    """Point JAX's persistent compilation cache at `cache_dir(env)`; returns it (None: off).

    A directory that can't be created leaves the cache off with a warning: it only saves time.
    """
    import jax

    path = cache_dir(env)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        print(f"warning: compilation cache off, can't create {path}: {err}")
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
