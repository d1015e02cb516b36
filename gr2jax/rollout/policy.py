"""The policy interface every rollout takes, and the scripted expert behind it.

A policy is pure functions over a carry whose leaves are batched over W worlds, so one jitted
step serves a scripted expert, a random baseline and a GR-2 checkpoint alike (the expert is
vmapped over worlds inside its own functions; a network predicts for the whole batch).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

ACTION_DIM = 7


class Policy(NamedTuple):
    """A policy as pure functions over a carry whose leaves are batched over W worlds.

    init(key, num_worlds) -> carry
    reset(carry, world_mask [W]) -> carry            clear the history of worlds in the mask
    act(params, carry, env_state, obs, task_id [W], instruction_embedding [W, D])
        -> (chunk [W, k, 7] in CALVIN's action units, carry)
    observe: optional, the same arguments -> carry: take in this step's observation as `act`
        would, without predicting (the "stride" execution rule calls it between predictions).
    chunk: k, the actions per chunk.
    needs_images: whether `obs` must carry rendered images.
    imagine: optional (params, carry, instruction_embedding [R, D], index [R]) ->
        {view: uint8 [R, H, W, 3]}, the policy's predicted next frames (recordings only).
    finished: optional carry -> bool [W]: the policy considers its subtask done (the scripted
        expert has followed its whole plan). The data engine ends an attempt that stays
        finished without success for a grace period instead of waiting for the step limit.
    predict: optional (params, carry, instruction_embedding [W, D]) -> chunk, from the carry
        `observe` left: `act` is `observe` then `predict`. With it the "stride" rule takes in
        every step's observation once and predicts only on prediction steps (one image
        encoder in the compiled step, not one in each branch of a cond).
    """

    init: Callable[..., Any]
    reset: Callable[..., Any]
    act: Callable[..., Any]
    chunk: int = 1
    needs_images: bool = False
    imagine: Callable[..., Any] | None = None
    name: str = "policy"
    observe: Callable[..., Any] | None = None
    finished: Callable[..., Any] | None = None
    predict: Callable[..., Any] | None = None


def tree_where(mask, on_true, on_false):
    """Per-world select over two pytrees whose leaves have a leading world axis [W, ...]
    (mask [W], broadcast over trailing axes), or of one world's pytrees (a scalar mask)."""

    def pick(a, b):
        m = jnp.reshape(mask, jnp.shape(mask) + (1,) * (jnp.ndim(a) - jnp.ndim(mask)))
        return jnp.where(m, a, b)

    return jax.tree_util.tree_map(pick, on_true, on_false)


def tree_take(tree, index):
    """Leaves [W, ...] -> [len(index), ...]."""
    return jax.tree_util.tree_map(lambda x: x[jnp.asarray(index)], tree)


def experts_available() -> bool:
    """Whether gr2jax.sim.experts (the scripted experts) exists in this checkout."""
    return importlib.util.find_spec("gr2jax.sim.experts") is not None


class ExpertCarry(NamedTuple):
    state: object  # batched ExpertState
    fresh: jax.Array  # bool [W]: initialise from the env state at the next act


def expert_policy(env, experts=None, name: str = "expert") -> Policy:
    """The scripted experts as a Policy (k = 1). `expert_init` runs at the first act after a
    reset (from the env state and task of that moment), `expert_act` every step, both vmapped
    over worlds. `experts`: the module (default: import gr2jax.sim.experts; raises
    ModuleNotFoundError when it does not exist)."""
    if experts is None:
        experts = importlib.import_module("gr2jax.sim.experts")
    init_one, act_one, done_one = experts.expert_init, experts.expert_act, experts.expert_done

    def init(key, num_worlds):
        del key
        spec_shape = jax.eval_shape(env.reset, jax.random.PRNGKey(0), _scalar_reset_spec())
        shape = jax.eval_shape(lambda s: init_one(env, s, jnp.int32(0)), spec_shape)
        state = jax.tree_util.tree_map(lambda s: jnp.zeros((num_worlds, *s.shape), s.dtype), shape)
        return ExpertCarry(state=state, fresh=jnp.ones(num_worlds, bool))

    def reset(carry, mask):
        return carry._replace(fresh=carry.fresh | mask)

    def act(params, carry, env_state, obs, task_id, emb):
        del params, obs, emb
        started = jax.vmap(lambda s, t: init_one(env, s, t))(env_state, task_id)
        state = tree_where(carry.fresh, started, carry.state)
        action, state = jax.vmap(lambda s, e, t: act_one(env, s, e, t))(env_state, state, task_id)
        return action[:, None], ExpertCarry(state=state, fresh=jnp.zeros_like(carry.fresh))

    def finished(carry):
        return jax.vmap(done_one)(carry.state) & ~carry.fresh

    return Policy(init=init, reset=reset, act=act, chunk=1, name=name, finished=finished)


def _scalar_reset_spec():
    """A ResetSpec of one world (only its shapes matter: the expert's carry is shaped by it)."""
    from gr2jax.sim import env as sim_env

    z = jnp.int32(0)
    return sim_env.ResetSpec(z, z, z, z, z, jnp.zeros(3, jnp.int32), z)
