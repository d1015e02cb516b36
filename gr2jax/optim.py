"""Optimizers without Optax: AdamW, SGD with momentum, clipping, schedules, masks and EMA.

An optimizer is a pair of pure functions bundled in `Optimizer(init, update)`:

    state = opt.init(params)
    updates, state = opt.update(grads, state, params)
    params = apply_updates(params, updates)

States are plain dicts of arrays, so they checkpoint like parameters. Frozen parameters (a
`trainable` mask with False leaves) carry `None` in the state and in the updates: they get no
optimizer memory and `apply_updates` returns them untouched, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Params = Any
Schedule = Callable[[jax.Array], jax.Array]


class Optimizer(NamedTuple):
    init: Callable[[Params], dict]
    update: Callable[[Params, dict, Params], tuple[Params, dict]]


def _is_none(x) -> bool:
    return x is None


def _map(fn, tree, *rest):
    """tree_map that treats None (a frozen leaf) as a leaf of the first tree."""
    return jax.tree_util.tree_map(fn, tree, *rest, is_leaf=_is_none)


def _as_schedule(value: float | Schedule) -> Schedule:
    return value if callable(value) else (lambda step: jnp.asarray(value, jnp.float32))


# --- masks
def default_decay_mask(params: Params) -> Params:
    """Decay only weight matrices and kernels (leaves named "w"): no biases, norms, embeddings."""

    def decide(path, leaf):
        last = path[-1]
        name = getattr(last, "key", getattr(last, "name", None))
        return name == "w" and jnp.ndim(leaf) >= 2

    return jax.tree_util.tree_map_with_path(decide, params)


def mask_by_prefix(params: Params, frozen_prefixes: tuple[str, ...]) -> Params:
    """A trainable mask: False for every leaf whose "a/b/c" path starts with a frozen prefix."""

    def decide(path, _):
        name = "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)
        return not any(name == p or name.startswith(p.rstrip("/") + "/") for p in frozen_prefixes)

    return jax.tree_util.tree_map_with_path(decide, params)


# --- schedules
def warmup_cosine(
    peak: float, warmup_steps: int, total_steps: int, final_fraction: float = 0.01
) -> Schedule:
    """Linear warm-up from 0 to `peak`, then cosine decay to `final_fraction * peak`."""
    if warmup_steps < 0 or total_steps <= 0 or warmup_steps > total_steps:
        raise ValueError(
            "need 0 <= warmup_steps <= total_steps and total_steps > 0, "
            f"got {warmup_steps}, {total_steps}"
        )
    to = warmup_cosine_to(peak, warmup_steps, final_fraction)
    return lambda step: to(step, total_steps)


def warmup_cosine_to(
    peak: float, warmup_steps: int, final_fraction: float = 0.01
) -> Callable[[jax.Array, jax.Array], jax.Array]:
    """`warmup_cosine` whose total steps (the horizon) is an argument, `schedule(step, horizon)`:
    a run that learns its length only once it runs (a time budget divided by the measured step
    time) keeps the horizon in its optimizer state (`adamw(horizon=...)`) and sets it there,
    without compiling the step again."""
    if warmup_steps < 0:
        raise ValueError(f"need warmup_steps >= 0, got {warmup_steps}")

    def schedule(step, horizon):
        step = jnp.asarray(step, jnp.float32)
        total = jnp.maximum(jnp.asarray(horizon, jnp.float32), warmup_steps + 1)
        warm = peak * step / max(warmup_steps, 1)
        progress = jnp.clip((step - warmup_steps) / (total - warmup_steps), 0.0, 1.0)
        cosine = final_fraction * peak + (1 - final_fraction) * peak * 0.5 * (
            1 + jnp.cos(math.pi * progress)
        )
        return jnp.where(step < warmup_steps, warm, cosine)

    return schedule


# --- gradient clipping
def global_norm(tree: Params) -> jax.Array:
    leaves = [x for x in jax.tree_util.tree_leaves(tree) if x is not None]
    return jnp.sqrt(sum(jnp.sum(jnp.square(x.astype(jnp.float32))) for x in leaves))


def clip_by_global_norm(grads: Params, max_norm: float) -> tuple[Params, jax.Array]:
    """Scale grads by min(1, max_norm / ||grads||); returns (clipped, norm before clipping)."""
    norm = global_norm(grads)
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-30))
    return _map(lambda g: None if g is None else (g * scale).astype(g.dtype), grads), norm


# --- optimizers
def _trainable_or_all(params, trainable):
    return jax.tree_util.tree_map(lambda _: True, params) if trainable is None else trainable


def _zeros_where_trainable(params, trainable):
    return jax.tree_util.tree_map(
        lambda p, t: jnp.zeros_like(p, jnp.float32) if t else None, params, trainable
    )


def adamw(
    learning_rate: float | Schedule,
    *,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
    weight_decay: float = 0.0,
    decay_mask: Params | Callable[[Params], Params] | None = default_decay_mask,
    trainable: Params | None = None,
    max_grad_norm: float | None = None,
    horizon: int | None = None,
) -> Optimizer:
    """AdamW (Loshchilov & Hutter) with bias correction and decoupled, masked weight decay.

    update = -lr * (m_hat / (sqrt(v_hat) + eps) + wd * p * decay_mask), m_hat = m / (1 - b1^t).
    `max_grad_norm` clips the global norm of the trainable gradients first. With `horizon`,
    `learning_rate` is a `schedule(step, horizon)` (`warmup_cosine_to`) and the state holds the
    horizon (int32 "horizon", initially `horizon`), which a training loop may change.
    """
    lr_fn = _as_schedule(learning_rate)

    def init(params):
        mask = _trainable_or_all(params, trainable)
        state = {
            "count": jnp.zeros((), jnp.int32),
            "mu": _zeros_where_trainable(params, mask),
            "nu": _zeros_where_trainable(params, mask),
        }
        if horizon is not None:
            state["horizon"] = jnp.asarray(horizon, jnp.int32)
        return state

    def update(grads, state, params):
        mask = _trainable_or_all(params, trainable)
        grads = jax.tree_util.tree_map(lambda g, t: g if t else None, grads, mask)
        if max_grad_norm is not None:
            grads, _ = clip_by_global_norm(grads, max_grad_norm)
        decay = decay_mask(params) if callable(decay_mask) else decay_mask
        decay = jax.tree_util.tree_map(lambda _: False, params) if decay is None else decay
        count = state["count"] + 1
        lr = (
            lr_fn(state["count"], state["horizon"])
            if horizon is not None
            else lr_fn(state["count"])
        )
        c1 = 1 - b1 ** count.astype(jnp.float32)
        c2 = 1 - b2 ** count.astype(jnp.float32)
        mu = _map(
            lambda m, g: None if m is None else b1 * m + (1 - b1) * g.astype(jnp.float32),
            state["mu"],
            grads,
        )
        nu = _map(
            lambda v, g: (
                None if v is None else b2 * v + (1 - b2) * jnp.square(g.astype(jnp.float32))
            ),
            state["nu"],
            grads,
        )

        def step(m, v, p, d):
            if m is None:
                return None
            direction = (m / c1) / (jnp.sqrt(v / c2) + eps)
            if d and weight_decay:
                direction = direction + weight_decay * p.astype(jnp.float32)
            return (-lr * direction).astype(p.dtype)

        updates = _map(step, mu, nu, params, decay)
        new_state = {"count": count, "mu": mu, "nu": nu}
        if horizon is not None:
            new_state["horizon"] = state["horizon"]
        return updates, new_state

    return Optimizer(init, update)


def sgd(
    learning_rate: float | Schedule,
    *,
    momentum: float = 0.0,
    nesterov: bool = False,
    trainable: Params | None = None,
) -> Optimizer:
    """SGD with (optionally Nesterov) momentum: m = mu * m + g; update = -lr * (g + mu * m | m)."""
    lr_fn = _as_schedule(learning_rate)

    def init(params):
        mask = _trainable_or_all(params, trainable)
        return {"count": jnp.zeros((), jnp.int32), "momentum": _zeros_where_trainable(params, mask)}

    def update(grads, state, params):
        lr = lr_fn(state["count"])
        buf = _map(
            lambda m, g: None if m is None else momentum * m + g.astype(jnp.float32),
            state["momentum"],
            grads,
        )
        direction = _map(
            lambda m, g: None if m is None else (g + momentum * m if nesterov else m), buf, grads
        )
        updates = _map(
            lambda d, p: None if d is None else (-lr * d).astype(p.dtype), direction, params
        )
        return updates, {"count": state["count"] + 1, "momentum": buf}

    return Optimizer(init, update)


def apply_updates(params: Params, updates: Params) -> Params:
    """params + updates; leaves whose update is None (frozen) are returned as the same array."""
    return _map(lambda u, p: p if u is None else p + u, updates, params)


# --- EMA of parameters
def ema_init(params: Params) -> Params:
    return jax.tree_util.tree_map(lambda p: p.astype(jnp.float32), params)


def ema_update(ema: Params, params: Params, decay: float) -> Params:
    """ema <- decay * ema + (1 - decay) * params."""
    return jax.tree_util.tree_map(
        lambda e, p: decay * e + (1 - decay) * p.astype(jnp.float32), ema, params
    )
