"""gr2jax: GR-2 in pure-functional JAX, with a batched MJX Kinova Gen3 CALVIN-style world.

Importing gr2jax before jax sets the XLA CPU flags that MJX needs on jax 0.10 (see
`gr2jax._xla_flags`); import order does not matter for the rest of the package.
"""

from gr2jax._xla_flags import ensure_cpu_xla_flags

ensure_cpu_xla_flags()

__version__ = "0.1.0"
