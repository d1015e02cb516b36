"""Data parallelism: a per-device step run with `jax.shard_map` (default) or `jax.pmap`.

Write the training step as per-device code: it sees its shard of the batch and averages
gradients (and metrics) with `lax.pmean(x, DATA_AXIS)`. `DataParallel` runs that same function
over a 1-D device mesh. The parameters are replicated, the batch is split along its leading axis.

    dp = DataParallel(step_fn, backend="shard_map")   # or "pmap"
    state = dp.put_state(state)                      # replicate once
    state, metrics = dp.step(state, dp.put_batch(batch))
    host_state = dp.get_state(state)                 # for checkpointing

In JAX >= 0.10 `jax.pmap` is itself implemented as jit + shard_map and is in maintenance mode;
the switch exists so the two paths can be compared on the same function.

Multi-host: call `initialize_distributed()` first on every host (it wraps
`jax.distributed.initialize()`, which reads the coordinator address and process ids from the
environment of SLURM, Open MPI or Cloud TPU, or takes them explicitly). On one host it does
nothing. `jax.devices()` then lists the devices of all hosts and the mesh spans them; each host
feeds only its own addressable shards.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gr2jax.config import ConfigError

DATA_AXIS = "data"
BACKENDS = ("shard_map", "pmap")


def initialize_distributed(**kwargs) -> None:
    """Start multi-host JAX when running under a multi-process launcher; a no-op on one host."""
    multi = kwargs or any(
        v in os.environ for v in ("JAX_COORDINATOR_ADDRESS", "SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE")
    )
    if multi:
        jax.distributed.initialize(**kwargs)


def make_mesh(num_devices: int | None = None, devices=None) -> Mesh:
    """A 1-D mesh named `DATA_AXIS` over the first `num_devices` devices (default: all)."""
    devices = list(jax.devices() if devices is None else devices)
    if num_devices is not None:
        if num_devices > len(devices):
            raise ConfigError(
                f"asked for {num_devices} devices but only {len(devices)} are visible"
            )
        devices = devices[:num_devices]
    return Mesh(np.array(devices), (DATA_AXIS,))


def check_divisible(global_batch: int, num_devices: int) -> int:
    """Per-device batch size; a clear error when the global batch does not split evenly."""
    if global_batch % num_devices:
        nearest = num_devices * max(1, global_batch // num_devices)
        raise ConfigError(
            f"global batch {global_batch} does not divide by the {num_devices} devices; "
            f"use a multiple of {num_devices}, e.g. {nearest}"
        )
    return global_batch // num_devices


def _batch_size(batch: Any) -> int:
    sizes = {np.shape(x)[0] for x in jax.tree_util.tree_leaves(batch)}
    if len(sizes) != 1:
        raise ValueError(f"batch leaves disagree on the leading (batch) size: {sorted(sizes)}")
    return sizes.pop()


class DataParallel:
    """Runs `step_fn(state, batch) -> (state, metrics)` data-parallel over `mesh`.

    `step_fn` is per-device code: it must `lax.pmean` gradients and metrics over `DATA_AXIS`,
    so that the returned state and metrics are identical on every device.
    """

    def __init__(
        self,
        step_fn: Callable,
        *,
        mesh: Mesh | None = None,
        backend: str = "shard_map",
        donate_state: bool = False,
    ):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.mesh = make_mesh() if mesh is None else mesh
        self.backend = backend
        self.num_devices = self.mesh.devices.size
        donate = (0,) if donate_state else ()
        if backend == "shard_map":
            replicated, sharded = PartitionSpec(), PartitionSpec(DATA_AXIS)
            # check_vma=False: with replication typing on, `jax.grad` of a replicated input
            # inside shard_map already sums the per-device gradients (the transpose of the
            # implicit pvary is a psum), so the step's own pmean would give n x the mean
            # gradient. Off, the per-device code means what it means under pmap.
            mapped = jax.shard_map(
                step_fn,
                mesh=self.mesh,
                in_specs=(replicated, sharded),
                out_specs=(replicated, replicated),
                check_vma=False,
            )
            self._step = jax.jit(mapped, donate_argnums=donate)
        else:
            self._step = jax.pmap(
                step_fn,
                axis_name=DATA_AXIS,
                devices=list(self.mesh.devices.flat),
                donate_argnums=donate,
            )

    # --- placement
    def put_state(self, state: Any) -> Any:
        """Replicate a host/single-device state onto every device of the mesh."""
        if self.backend == "shard_map":
            return jax.device_put(state, NamedSharding(self.mesh, PartitionSpec()))
        # pmap wants a leading device axis: stack n copies and shard them one per device.
        n, leading = self.num_devices, NamedSharding(self.mesh, PartitionSpec(DATA_AXIS))
        return jax.tree_util.tree_map(
            lambda x: jax.device_put(np.stack([np.asarray(x)] * n), leading), state
        )

    def put_batch(self, batch: Any) -> Any:
        """Split a global batch (leading axis) across devices."""
        per_device = check_divisible(_batch_size(batch), self.num_devices)
        if self.backend == "shard_map":
            return jax.device_put(batch, NamedSharding(self.mesh, PartitionSpec(DATA_AXIS)))
        leading = NamedSharding(self.mesh, PartitionSpec(DATA_AXIS))

        def split(x):
            x = np.asarray(x).reshape(self.num_devices, per_device, *np.shape(x)[1:])
            return jax.device_put(x, leading)

        return jax.tree_util.tree_map(split, batch)

    def get_state(self, state: Any) -> Any:
        """The state as ordinary arrays (one copy), e.g. for checkpointing or evaluation."""
        if self.backend == "shard_map":
            return state
        return jax.tree_util.tree_map(lambda x: x[0], state)

    def step(self, state: Any, batch: Any) -> tuple[Any, Any]:
        state, metrics = self._step(state, batch)
        if self.backend == "pmap":
            metrics = jax.tree_util.tree_map(lambda x: x[0], metrics)
        return state, metrics


@functools.lru_cache(maxsize=16)
def cached_data_parallel(
    step_fn: Callable, mesh: Mesh, backend: str = "shard_map", donate_state: bool = False
) -> DataParallel:
    """`DataParallel(step_fn, ...)`, built once per (step function, mesh, backend, donation) in
    a process: each new DataParallel wraps a new jitted function and compiles again, so a loop
    that runs the same step twice in one process (a resume, tests) reuses the compiled one."""
    return DataParallel(step_fn, mesh=mesh, backend=backend, donate_state=donate_state)
