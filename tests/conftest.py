"""Test-wide set-up: the MJX XLA CPU flags (via `import gr2jax`) and 2 simulated CPU devices.

Both must happen before jax creates its backend, i.e. before any test module runs jax code.
Two host devices let the data-parallel tests run on this GPU-less machine; single-device code
is unaffected (it runs on device 0).
"""

import jax

import gr2jax  # noqa: F401  (sets XLA_FLAGS before jax initialises)

jax.config.update("jax_num_cpu_devices", 2)
