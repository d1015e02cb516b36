"""End to end: drive the env with relative actions to pick up a block; the lift oracle fires."""

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401
from gr2jax.sim import env as sim_env
from gr2jax.sim import tasks
from gr2jax.sim.task_catalog import TASK_NAMES


def _drive(env, step, state, goal, grip, n):
    """Servo the TCP target toward goal [3] with saturated relative actions."""
    for _ in range(n):
        a = np.clip((np.asarray(goal) - np.asarray(state.target_pos)) / sim_env.POS_SCALE, -1, 1)
        state = step(
            state,
            jnp.concatenate(
                [jnp.asarray(a, jnp.float32), jnp.zeros(3), jnp.array([grip], jnp.float32)]
            ),
        )
    return state


def test_pick_up_red_block_fires_lift_red_block_table(env, jitted):
    spec = sim_env.make_spec("D", red="table", blue="table", pink="slider_left", seed=3)
    state = jitted["reset"](jax.random.PRNGKey(0), spec)
    start = tasks.task_state(env, state)
    red = np.asarray(env.scene_obs(state)[6:9])
    step = jitted["step"]
    state = _drive(env, step, state, red + [0, 0, 0.10], 1.0, 30)
    state = _drive(env, step, state, red + [0, 0, -0.005], 1.0, 20)
    state = _drive(env, step, state, red + [0, 0, -0.005], -1.0, 15)
    width = float(env.robot_obs(state)[6])
    assert 0.035 < width < 0.05  # closed on the block (middle size in D: 45 mm)
    state = _drive(env, step, state, red + [0, 0, 0.15], -1.0, 30)
    assert float(env.scene_obs(state)[8]) > red[2] + 0.10
    ok = np.asarray(tasks.success_all(start, tasks.task_state(env, state)))
    assert {TASK_NAMES[i] for i in np.nonzero(ok)[0]} == {"lift_red_block_table"}
