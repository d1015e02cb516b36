"""Evaluation settings (gr2jax/sim/settings.py): each changes what it names and nothing else."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gr2jax  # noqa: F401
from gr2jax.sim import env as sim_env
from gr2jax.sim import render, scene, settings

CAMERAS = (render.CameraSpec("static", 32, 32), render.CameraSpec("wrist", 16, 16))
WORLDS = 4


def _worlds(setting: str):
    env = sim_env.make_env(sim_env.EnvConfig(cameras=CAMERAS, setting=setting))
    specs = [sim_env.make_spec("D", seed=i) for i in range(WORLDS)]
    spec = jax.tree.map(lambda *x: jnp.stack(x), *specs)
    keys = jnp.stack([jax.random.PRNGKey(i) for i in range(WORLDS)])
    state = env.reset_batch(keys, spec)
    return env, state, env.observe_batch(state)


@pytest.fixture(scope="module")
def simple():
    return _worlds("simple")


@pytest.fixture(scope="module")
def unseen_environment():
    return _worlds("unseen_environment")


def test_unknown_setting_is_one_clear_error():
    with pytest.raises(ValueError, match="setting='kitchen'; expected one of simple, distractor"):
        sim_env.make_env(sim_env.EnvConfig(setting="kitchen"))


def test_eval_option_names_the_settings():
    from gr2jax.config import ConfigError
    from gr2jax.eval import job

    with pytest.raises(ConfigError, match="setting='kitchen'; expected one of simple"):
        job.parse(["policy=random", "setting=kitchen"])
    args = job.parse(["policy=random", "setting=distractor"])
    assert args["out"] == "runs/eval/random_D_distractor_n8"
    assert job.parse(["policy=random"])["out"] == "runs/eval/random_D_n8"


def test_simple_worlds_carry_their_variant_texture_and_no_checker(simple):
    env, state, _ = simple
    rp = state.render_params
    np.testing.assert_array_equal(rp.texture, np.broadcast_to(env.textures[3], rp.texture.shape))
    assert not np.asarray(rp.checker).any()
    np.testing.assert_allclose(rp.background_rgb[0], render.BACKGROUND_RGB)


def test_with_jitter_on_default_params_is_the_jitter_itself():
    base = render.default_render_params(5, 2)
    jit = render.randomize_render_params(jax.random.PRNGKey(1), 5, 2, 0.2, 0.3, 0.02, 0.03)
    for a, b in zip(render.with_jitter(base, jit), jit, strict=True):
        np.testing.assert_array_equal(a, b)


def test_unseen_background_desk_is_no_training_colour(simple):
    env, state, obs = _worlds("unseen_background")
    desk = env.index.desk_geom
    seg = np.asarray(obs.seg["static"])
    rgb = np.asarray(obs.rgb["static"], float)
    _, _, obs0 = simple
    rgb0 = np.asarray(obs0.rgb["static"], float)
    np.testing.assert_array_equal(seg, np.asarray(obs0.seg["static"]))  # geometry unchanged
    training = np.array([v.desk_rgba[:3] for v in scene.VARIANT_SPECS.values()])
    picked = set()
    for w in range(WORLDS):
        on_desk = seg[w] == desk
        assert on_desk.sum() > 100
        assert np.abs(rgb[w][on_desk] - rgb0[w][on_desk]).mean() > 20
        gain = np.asarray(state.render_params.rgb_gain[w, desk])
        colour = gain * np.asarray(env.model.mat_rgba)[env.model.geom_matid[desk], :3]
        assert np.abs(training - colour).max(axis=1).min() > 0.15  # > training's +-15% jitter
        picked.add(int(np.asarray(state.render_params.checker[w, desk, 1]) > 15))
        assert np.asarray(state.render_params.checker[w, desk, 0]) > 0
    assert picked == {0, 1}  # both tablecloths were drawn over these keys


def test_distractors_are_seen_but_change_no_physics(simple):
    env, state, obs = _worlds("distractor")
    ids = np.asarray(env.setting_geoms.distractors)
    assert len(ids) == 4
    m = env.model
    assert (
        not np.asarray(m.geom_contype)[ids].any() and not np.asarray(m.geom_conaffinity)[ids].any()
    )
    seen = np.isin(np.asarray(obs.seg["static"]), ids).any(axis=(1, 2))
    assert seen.sum() >= WORLDS - 1
    pos = np.asarray(state.data.mocap_pos)[:, np.asarray(env.setting_geoms.distractor_mocap)]
    spots = np.asarray(env.distractor_spots[3])
    for w in range(WORLDS):  # each on a free spot, four distinct spots
        d = np.linalg.norm(pos[w, :, None, :2] - spots[None], axis=-1)
        assert d.min(axis=1).max() < 1e-6 and len(set(d.argmin(axis=1))) == 4
    env0, state0, _ = simple
    action = jnp.tile(jnp.array([0.5, 0.3, -0.4, 0.0, 0.0, 0.2, -1.0]), (WORLDS, 1))
    s1, s0 = state, state0
    for _ in range(3):
        s1, s0 = env.step_batch(s1, action), env0.step_batch(s0, action)
    np.testing.assert_allclose(s1.data.qpos, s0.data.qpos, atol=1e-5)


def test_distractor_spots_are_clear_of_fixtures_and_lanes():
    for v in [*scene.VARIANT_SPECS.values(), settings.UNSEEN_DESK]:
        spots = settings.distractor_spots(v)
        assert spots.shape == (settings.SPOTS, 2)
        assert (np.abs(spots[:, 1]) > 0.3).all() and (np.abs(spots[:, 1]) < v.desk_half_y).all()
        assert (spots[:, 0] > scene.DESK_X[0]).all() and (spots[:, 0] < 0.5).all()
        for fixture in (v.button_xy, v.switch_xy):
            assert (np.linalg.norm(spots - np.asarray(fixture), axis=-1) > 0.09).all()


def test_unseen_environment_moves_fixtures_light_and_the_static_camera(simple, unseen_environment):
    env, state, _ = unseen_environment
    env0, state0, _ = simple
    desk = settings.UNSEEN_DESK
    bid = int(env.model.geom_bodyid[env.index.led_geom])  # the button's base body
    np.testing.assert_allclose(np.asarray(state.data.xpos)[0, bid, :2], desk.button_xy, atol=1e-6)
    assert np.abs(np.asarray(state0.data.xpos)[0, bid, :2] - desk.button_xy).max() > 0.05
    size = np.asarray(env.model_for(3).geom_size)[env.index.desk_geom]
    assert size[1] == pytest.approx(desk.desk_half_y)
    rp, rp0 = state.render_params, state0.render_params
    cam, wrist = env.index.static_camera, env.index.wrist_camera
    shift = np.linalg.norm(np.asarray(rp.cam_pos_offset - rp0.cam_pos_offset)[:, cam], axis=-1)
    assert ((shift >= 0.02 - 1e-6) & (shift <= 0.04 + 1e-6)).all()
    assert not np.asarray(rp.cam_pos_offset[:, wrist]).any()  # the wrist camera rides the arm
    tilt = np.arccos(np.clip(np.sum(np.asarray(rp.light_dir * rp0.light_dir), -1), -1, 1))
    assert (tilt > 0.2).all()


def test_a_setting_is_seeded(unseen_environment):
    env, state, _ = unseen_environment
    spec = jax.tree.map(
        lambda *x: jnp.stack(x), *[sim_env.make_spec("D", seed=i) for i in range(4)]
    )
    keys = jnp.stack([jax.random.PRNGKey(i) for i in (0, 1, 2, 3)])
    again = env.reset_batch(keys, spec).render_params  # the fixture's keys: the same worlds
    np.testing.assert_array_equal(again.cam_pos_offset, state.render_params.cam_pos_offset)
    offsets = np.asarray(again.cam_pos_offset[:, env.index.static_camera])
    assert np.abs(offsets[0] - offsets[1]).max() > 1e-3  # another key, another camera pose


def test_settings_registry_is_described():
    assert list(settings.SETTINGS)[:4] == [
        "simple",
        "distractor",
        "unseen_background",
        "unseen_environment",
    ]
    for s in settings.SETTINGS.values():
        assert s.summary and dataclasses.is_dataclass(s)


def test_unseen_objects_are_new_shapes_named_by_the_instructions():
    setting = settings.get("unseen_objects")
    texts = settings.eval_instructions(setting)
    assert (
        texts["lift_red_block_table"]
        == "hold the green cube up after picking it from the table top"
    )
    assert texts["open_drawer"] == "pull the handle to open the drawer"
    assert not any(f"{c} block" in t for t in texts.values() for c in scene.BLOCKS)
    v = setting.variant("D")
    trained = {scene.BLOCK_DIMS[s] for s in scene.VARIANT_SPECS["D"].block_size.values()}
    for i, c in enumerate(scene.BLOCKS):
        name, dims, rgba = settings.UNSEEN_OBJECTS[c]
        np.testing.assert_allclose(scene.block_half_sizes(v)[i], np.asarray(dims) / 2)
        assert tuple(dims) not in trained and v.block_rgba[c] == rgba
        assert min(dims[:2]) <= 2 * 0.0425  # the short side fits the 85 mm gripper


def test_every_setting_instruction_is_in_the_committed_table():
    from gr2jax.text.table import load_table

    table = set(load_table().texts)
    for s in settings.SETTINGS.values():
        missing = set(settings.eval_instructions(s).values()) - table
        assert not missing, f"{s.name}: {sorted(missing)[:2]}; run experiments/instruction_table.py"


def test_augmented_draws_training_looks_and_hides_some_distractors():
    env = sim_env.make_env(sim_env.EnvConfig(cameras=CAMERAS[:1], setting="augmented"))
    n = 64
    spec = jax.tree.map(
        lambda *x: jnp.stack(x), *[sim_env.make_spec("D", seed=i) for i in range(n)]
    )
    state = env.reset_batch(jax.random.split(jax.random.PRNGKey(3), n), spec)
    rp, desk = state.render_params, env.index.desk_geom
    drawn = np.abs(np.asarray(rp.texture[:, desk]) - np.asarray(env.textures[3, desk])).max(-1) > 0
    assert 0.25 < drawn.mean() < 0.75  # about half the worlds draw a look
    assert not np.asarray(rp.checker).any()  # the evaluation looks' pattern never appears
    albedo = np.asarray(env.model.mat_rgba)[env.model.geom_matid[desk], :3]
    colours = np.asarray(rp.rgb_gain[:, desk]) * albedo
    held_out = np.array([look.desk_rgb for look in settings.UNSEEN_LOOKS])
    assert (np.abs(colours[:, None] - held_out[None]).max(-1) > 0.15).all()
    z = np.asarray(state.data.mocap_pos)[:, :, 2]
    on_desk = z > 0
    assert 0.3 < on_desk.mean() < 0.7 and (z[~on_desk] == settings.HIDDEN_Z).all()
    assert settings.EVAL_SETTINGS == ("simple", "distractor", "unseen_background",
                                      "unseen_environment", "unseen_objects")  # fmt: skip


def test_data_config_takes_a_setting_and_keeps_old_hashes():
    from gr2jax.data.datagen_config import DataConfig, config_hash

    with pytest.raises(ValueError, match="DataConfig.setting='kitchen'; expected one of"):
        DataConfig(setting="kitchen")
    plain, augmented = DataConfig(), DataConfig(setting="augmented")
    assert "setting" not in json_of(plain)  # the default leaves a dataset's hash as it was
    assert config_hash(plain, "demos", "expert") != config_hash(augmented, "demos", "expert")


def json_of(cfg):
    from gr2jax.data.datagen_config import _hashed_config

    return _hashed_config(cfg, "demos")
