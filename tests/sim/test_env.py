"""The batched env: shapes, action semantics, LED / lightbulb wiring, layouts, variants."""

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401
from gr2jax.sim import env as sim_env
from gr2jax.sim import scene

HOLD_OPEN = jnp.zeros(7).at[6].set(1.0)


def _set_qpos(state, adr, value):
    d = state.data
    return state._replace(
        data=d.replace(qpos=d.qpos.at[adr].set(value), qvel=jnp.zeros_like(d.qvel))
    )


def test_batched_reset_step_observe_shapes_and_finite(env):
    specs = [
        sim_env.make_spec("A", red="table", blue="slider_right", pink="table", seed=1),
        sim_env.make_spec(
            "D",
            led=1,
            lightbulb=1,
            slider="left",
            drawer="open",
            red="slider_left",
            blue="table",
            pink="slider_right",
            seed=2,
        ),
    ]
    spec = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *specs)
    state = env.reset_batch(jax.random.split(jax.random.PRNGKey(1), 2), spec)
    state = env.step_batch(state, jnp.tile(HOLD_OPEN, (2, 1)))
    obs = env.observe_batch(state)
    assert obs.robot_obs.shape == (2, 15) and obs.scene_obs.shape == (2, 24)
    assert obs.rgb["static"].shape == (2, 40, 48, 3) and obs.rgb["static"].dtype == jnp.uint8
    assert obs.rgb["wrist"].shape == (2, 32, 32, 3)
    assert obs.depth["wrist"].shape == (2, 32, 32) and obs.depth["wrist"].dtype == jnp.float32
    assert obs.seg["static"].dtype == jnp.int32
    for leaf in (obs.robot_obs, obs.scene_obs, obs.depth["static"]):
        assert np.isfinite(np.asarray(leaf)).all()
    so = np.asarray(obs.scene_obs)
    # Layout: world 1 has the door left (0.28), drawer open (0.22), lightbulb and LED on.
    np.testing.assert_allclose(so[1, [0, 1]], [0.28, 0.22], atol=0.01)
    assert so[1, 4] == 1 and so[1, 5] == 1 and so[0, 4] == 0 and so[0, 5] == 0
    # Button released at reset even with the LED on.
    assert abs(so[1, 2]) < 0.5 * scene.BUTTON_TRAVEL
    # Blocks on the table rest on the desk; the shelf ones on the shelf; sizes per variant.
    red_z_a, red_z_d = so[0, 8], so[1, 8]
    assert abs(red_z_a - scene.block_half_sizes("A")[0, 2]) < 3e-3
    assert abs(red_z_d - (scene.SHELF_Z + scene.block_half_sizes("D")[0, 2])) < 3e-3
    yaw = so[:, [11, 17, 23]]
    assert np.all(np.abs(yaw - np.pi / 2) <= np.pi / 8 + 0.02)
    # robot_obs: gripper open (85 mm), last gripper action +1, joints = ready pose.
    ro = np.asarray(obs.robot_obs)
    assert abs(ro[0, 6] - 0.085) < 3e-3 and ro[0, 14] == 1


def test_plus_x_action_moves_tcp_plus_x(env, jitted, world):
    start = np.asarray(env.robot_obs(world))
    state = world
    for _ in range(6):
        state = jitted["step"](state, jnp.array([1.0, 0, 0, 0, 0, 0, 1.0]))
    end = np.asarray(env.robot_obs(state))
    dx, dy, dz = end[:3] - start[:3]
    assert 0.08 < dx < 0.13, (dx, dy, dz)  # 6 x 0.02 m target motion, minus servo lag
    assert abs(dy) < 0.01 and abs(dz) < 0.01
    np.testing.assert_allclose(state.target_pos - world.target_pos, [0.12, 0, 0], atol=1e-5)


def test_invalid_actions_are_clipped_or_zeroed_and_counted(env, jitted, world):
    bad = jnp.array([jnp.nan, 5.0, 0, 0, 0, jnp.inf, jnp.nan])
    state = jitted["step"](world, bad)
    np.testing.assert_allclose(state.target_pos - world.target_pos, [0, 0.02, 0], atol=1e-6)
    assert int(state.invalid_actions - world.invalid_actions) == 3
    assert float(state.gripper_action) == float(world.gripper_action)  # NaN gripper: keep last
    assert np.isfinite(np.asarray(state.data.qpos)).all()


def test_led_toggles_once_per_press_edge():
    led, pressed = jnp.float32(0), jnp.bool_(False)
    travel = scene.BUTTON_TRAVEL
    trace = []
    for q in (0.0, 0.8 * travel, travel, 0.9 * travel, 0.1 * travel, 0.0, travel, 0.0):
        led, pressed = sim_env.led_update(led, pressed, jnp.float32(q))
        trace.append(float(led))
    assert trace == [0, 1, 1, 1, 1, 1, 0, 0]


def test_pressing_the_button_in_the_sim_toggles_the_led(env, jitted, world):
    adr = int(env.index.fixture_qpos[2])
    state = _set_qpos(world, adr, scene.BUTTON_TRAVEL)  # pushed fully in
    state = jitted["step"](state, HOLD_OPEN)
    assert float(state.led) == 1.0
    for _ in range(3):  # the spring returns it; no second toggle
        state = jitted["step"](state, HOLD_OPEN)
    assert float(state.led) == 1.0
    assert float(state.data.qpos[adr]) < 0.5 * scene.BUTTON_TRAVEL
    state = jitted["step"](_set_qpos(state, adr, scene.BUTTON_TRAVEL), HOLD_OPEN)
    assert float(state.led) == 0.0


def test_lightbulb_follows_the_switch(env, jitted, world):
    adr = int(env.index.fixture_qpos[3])
    on = jitted["step"](_set_qpos(world, adr, 0.5), HOLD_OPEN)
    assert float(on.lightbulb) == 1.0
    assert float(on.data.qpos[adr]) > 0.45  # friction holds the lever where it was put
    off = jitted["step"](_set_qpos(on, adr, 0.05), HOLD_OPEN)
    assert float(off.lightbulb) == 0.0
    assert float(env.scene_obs(off)[4]) == 0.0 and float(env.scene_obs(on)[4]) == 1.0
