"""Shared fixtures for the sim tests: one compiled Env (small cameras) for the whole session.

Importing gr2jax first sets the XLA CPU flags MJX needs before jax initialises.
"""

import jax
import jax.numpy as jnp
import pytest

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.sim import env as sim_env
from gr2jax.sim import render


@pytest.fixture(scope="session")
def env():
    cfg = sim_env.EnvConfig(
        cameras=(render.CameraSpec("static", 48, 40), render.CameraSpec("wrist", 32, 32))
    )
    return sim_env.make_env(cfg)


@pytest.fixture(scope="session")
def jitted(env):
    """Single-world jitted reset / step / observe (compiled once per session)."""
    return {"reset": jax.jit(env.reset), "step": jax.jit(env.step), "observe": jax.jit(env.observe)}


@pytest.fixture(scope="session")
def world(env, jitted):
    """A variant-D world: red and blue on the table, pink on the shelf's left spot."""
    spec = sim_env.make_spec(
        "D",
        led=0,
        lightbulb=0,
        slider="right",
        drawer="closed",
        red="table",
        blue="table",
        pink="slider_left",
        seed=3,
    )
    state = jitted["reset"](jax.random.PRNGKey(0), spec)
    # Let blocks settle onto their supports (contacts become active).
    for _ in range(3):
        state = jitted["step"](state, jnp.zeros(7).at[6].set(1.0))
    return state
