"""Per-device training steps for pre-training and fine-tuning.

A step is written as per-device code for `gr2jax.parallel.DataParallel`: it averages gradients
and metrics with `lax.pmean` over the data axis (or not at all on one device, `axis_name=None`).
The state is a plain dict {"params", "opt", "step"}; the step's PRNG key is derived from the
run's seed, the step number and the device index, so a resumed run draws the same noise.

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


def make_train_step(
    loss_fn: Callable,
    cfg,
    optimizer: optim.Optimizer,
    *,
    seed: int = 0,
    axis_name: str | None = None,
    max_grad_norm: float | None = 1.0,
):
    """loss_fn(params, cfg, batch, key) -> (loss, metrics). Returns step(state, batch)."""

    def step(state, batch):
        key = jax.random.fold_in(jax.random.key(seed), state["step"])
        if axis_name is not None:
            key = jax.random.fold_in(key, jax.lax.axis_index(axis_name))
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state["params"], cfg, batch, key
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
    """Validation: the loss and metrics with a fixed key, averaged over devices."""

    def evaluate(state, batch):
        _, metrics = loss_fn(state["params"], cfg, batch, jax.random.key(0))
        if axis_name is not None:
            metrics = jax.lax.pmean(metrics, axis_name)
        return state, metrics

    return evaluate
