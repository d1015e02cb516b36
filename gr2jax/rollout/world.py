"""A batched world: the env's single-world functions vmapped over a leading world axis."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax


class World(NamedTuple):
    """A batched world: every function maps states with a leading world axis.

    step(env_state, action [W, 7]) -> env_state; observe(env_state) -> obs;
    task_state(env_state) -> TaskState pytree; success(task_id [W], start, now) -> bool [W];
    render(env_state) -> {camera: (rgb, ...)} or None (recordings when obs has no images);
    substeps: physics steps per control step (for world-steps/s).
    """

    step: Callable
    observe: Callable
    task_state: Callable
    success: Callable
    render: Callable | None = None
    substeps: int = 1


def mjx_world(env) -> World:
    """The World of an env.Env (vmapped single-world functions; jitted by the rollout)."""
    from gr2jax.sim import tasks

    return World(
        step=jax.vmap(env.step),
        observe=jax.vmap(env.observe),
        task_state=jax.vmap(lambda s: tasks.task_state(env, s)),
        success=jax.vmap(tasks.success),
        render=jax.vmap(env.render_state),
        substeps=env.config.substeps,
    )
