"""Test-wide set-up: the MJX XLA CPU flags (via `import gr2jax`) and 2 simulated CPU devices.

Both must happen before jax creates its backend, i.e. before any test module runs jax code.
Two host devices let the data-parallel tests run on this GPU-less machine; single-device code
is unaffected (it runs on device 0).
"""

import importlib.util
from pathlib import Path

import jax
import pytest

import gr2jax  # noqa: F401  (sets XLA_FLAGS before jax initialises)

jax.config.update("jax_num_cpu_devices", 2)


REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def script():
    """load(relative path) -> a program of experiments/, benchmarks/ or scripts/ as a module
    (they are programs, not a package)."""

    def load(relpath: str):
        spec = importlib.util.spec_from_file_location(Path(relpath).stem, REPO / relpath)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
