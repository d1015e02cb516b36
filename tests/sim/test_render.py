"""The ray-cast renderer: shapes, segmentation where a block is, depth equal to mj_ray."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import gr2jax  # noqa: F401
from gr2jax.sim import render, scene


def _project(cam_pos, cam_mat, fovy, w, h, point):
    """World point -> (row, col) pixel of a MuJoCo camera (looks along -z)."""
    p = cam_mat.T @ (point - cam_pos)
    f = 0.5 * h / np.tan(np.deg2rad(fovy) / 2)
    col = w / 2 + f * p[0] / -p[2]
    row = h / 2 - f * p[1] / -p[2]
    return int(row), int(col)


def test_segmentation_shows_the_block_where_it_is(env, jitted, world):
    obs = jitted["observe"](world)
    seg = np.asarray(obs.seg["static"])
    spec = env.config.cameras[0]
    d = world.data
    cam = env.camera_ids[0]
    m = env.model
    for b in range(3):
        centre = np.asarray(d.xpos[env.index.block_body[b]])
        r, c = _project(
            np.asarray(d.cam_xpos[cam]),
            np.asarray(d.cam_xmat[cam]),
            float(m.cam_fovy[cam]),
            spec.width,
            spec.height,
            centre,
        )
        patch = seg[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2]
        assert (patch == env.index.block_geom[b]).any(), (b, patch)
    assert (seg == -1).sum() < seg.size  # something was hit
    rgb = np.asarray(obs.rgb["static"])
    assert rgb.std() > 10  # not a flat image


def test_depth_matches_mujoco_mj_ray(env, world):
    spec = render.CameraSpec("static", 16, 12)
    cam = env.camera_ids[0]
    m = env.model_for(world.variant)
    params = world.render_params
    rgb, depth, seg = jax.jit(lambda d: render.render_camera(m, d, cam, spec, params))(world.data)
    assert rgb.shape == (12, 16, 3) and depth.shape == (12, 16) and seg.shape == (12, 16)
    origin, dirs, local = render.camera_rays(m, world.data, cam, spec, params)
    # Same pixels with MuJoCo's own mj_ray on the same state.
    mm = scene.build_model("D", timestep=env.config.timestep)
    dd = mujoco.MjData(mm)
    dd.qpos[:] = np.asarray(world.data.qpos)
    mujoco.mj_forward(mm, dd)
    geomgroup = np.array(render.RENDER_GROUPS, np.uint8)
    geomid = np.zeros(1, np.int32)
    dirs, local = np.asarray(dirs, np.float64), np.asarray(local)
    checked = 0
    for r in range(0, 12, 3):
        for c in range(0, 16, 3):
            dist = mujoco.mj_ray(
                mm, dd, np.asarray(origin, np.float64), dirs[r, c], geomgroup, 1, -1, geomid
            )
            if dist < 0:
                assert seg[r, c] == -1
                continue
            assert int(seg[r, c]) == int(geomid[0])
            np.testing.assert_allclose(
                float(depth[r, c]), dist * -local[r, c, 2], rtol=1e-3, atol=1e-3
            )
            checked += 1
    assert checked > 10


def test_domain_randomisation_changes_pixels_not_geometry(env, world):
    spec = render.CameraSpec("static", 24, 24)
    cam = env.camera_ids[0]
    m = env.model_for(world.variant)
    base = render.default_render_params(env.model.ngeom, env.model.ncam)
    jittered = render.randomize_render_params(
        jax.random.PRNGKey(5),
        env.model.ngeom,
        env.model.ncam,
        colour_jitter=0.3,
        light_jitter=0.3,
        cam_pos_jitter=0.0,
        cam_rot_jitter=0.0,
    )
    f = jax.jit(lambda p: render.render_camera(m, world.data, cam, spec, p))
    rgb0, depth0, seg0 = f(base)
    rgb1, depth1, seg1 = f(jittered)
    assert np.abs(np.asarray(rgb0, float) - np.asarray(rgb1, float)).mean() > 2
    np.testing.assert_array_equal(seg0, seg1)
    moved = jittered._replace(
        cam_pos_offset=jnp.zeros_like(base.cam_pos_offset).at[cam].set(jnp.array([0.0, 0.0, 0.05]))
    )
    assert np.abs(np.asarray(f(moved)[1]) - np.asarray(depth0)).max() > 0.01
