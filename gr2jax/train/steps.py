"""Per-device training steps for pre-training and fine-tuning.

A step is written as per-device code for `gr2jax.parallel.DataParallel`: it averages gradients
and metrics with `lax.pmean` over the data axis (or not at all on one device, `axis_name=None`).
The state is a plain dict {"params", "opt", "step"}. The loss gets one PRNG key per sample,
`fold_in(fold_in(key(seed), step), global sample index)` (`sample_keys`): a resumed run draws the
same noise, and so does a run on another number of devices, because a sample's key depends on
where it sits in the global batch, not on which device holds it. (Folding in the device index
instead gave each device its own stream, so 1 and n devices drew different cVAE noise for the
same global batch and their losses could not match.) On several devices the loss is also
called with `axis_name=`, so that its masked means divide by the mean count of real targets
over the devices: `pmean` of the per-device losses (and gradients) is then the mean over the
real targets of the whole global batch, also when padded windows spread them unevenly. A
`loss_fn` used data-parallel must take that keyword (the GR-2 losses do).

A non-finite loss leaves parameters and optimizer state untouched and reports `finite = 0`;
the loop then stops with the last good checkpoint kept.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from gr2jax import optim


def init_train_state(params, optimizer: optim.Optimizer) -> dict:
    return {"params": params, "opt": optimizer.init(params), "step": jnp.zeros((), jnp.int32)}


def _leading_size(batch) -> int:
    return jax.tree_util.tree_leaves(batch)[0].shape[0]


def sample_keys(key, batch, axis_name: str | None = None):
    """[B] keys for this device's [B, ...] shard, one per sample, from its global index.

    DataParallel splits the global batch into equal contiguous shards in device order, so the
    shard of device d holds global samples d * B ... d * B + B - 1.
    """
    b = _leading_size(batch)
    offset = 0 if axis_name is None else jax.lax.axis_index(axis_name) * b
    index = offset + jnp.arange(b)  # [B] global sample indices
    return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, index)


def make_train_step(
    loss_fn: Callable,
    cfg,
    optimizer: optim.Optimizer,
    *,
    seed: int = 0,
    axis_name: str | None = None,
    max_grad_norm: float | None = 1.0,
):
    """loss_fn(params, cfg, batch, keys [B][, axis_name=]) -> (loss, metrics); returns
    step(state, batch).

    `keys` holds one key per sample of the device's shard (`sample_keys`); `axis_name` is
    passed only when set (module docstring).
    """
    axis = {} if axis_name is None else {"axis_name": axis_name}

    def step(state, batch):
        keys = sample_keys(
            jax.random.fold_in(jax.random.key(seed), state["step"]), batch, axis_name
        )
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state["params"], cfg, batch, keys, **axis
        )
        if axis_name is not None:
            grads = jax.lax.pmean(grads, axis_name)
            metrics = jax.lax.pmean(metrics, axis_name)
            loss = jax.lax.pmean(loss, axis_name)
        if max_grad_norm is not None:
            grads, grad_norm = optim.clip_by_global_norm(grads, max_grad_norm)
        else:
            grad_norm = optim.global_norm(grads)
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
        updates, opt_state = optimizer.update(grads, state["opt"], state["params"])
        new_params = optim.apply_updates(state["params"], updates)
        # Keep the old state if anything went non-finite; the loop sees finite == 0 and stops.
        keep = lambda new, old: jax.tree_util.tree_map(  # noqa: E731
            lambda n, o: jnp.where(finite, n, o), new, old
        )
        new_state = {
            "params": keep(new_params, state["params"]),
            "opt": keep(opt_state, state["opt"]),
            "step": state["step"] + 1,
        }
        metrics = dict(metrics, grad_norm=grad_norm, finite=finite.astype(jnp.float32))
        return new_state, metrics

    return step


def make_eval_step(loss_fn: Callable, cfg, *, axis_name: str | None = None):
    """Validation: the loss and metrics with fixed per-sample keys, averaged over devices."""

    axis = {} if axis_name is None else {"axis_name": axis_name}

    def evaluate(state, batch):
        keys = sample_keys(jax.random.key(0), batch, axis_name)
        _, metrics = loss_fn(state["params"], cfg, batch, keys, **axis)
        if axis_name is not None:
            metrics = jax.lax.pmean(metrics, axis_name)
        return state, metrics

    return evaluate
