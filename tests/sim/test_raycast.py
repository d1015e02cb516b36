"""The fused ray caster: every primitive against MuJoCo's C mj_ray, the desk against mjx.ray."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.sim import raycast, render

# One rotated, offset geom of each supported type; rays come from a shell around them.
PRIMITIVES = """
<mujoco>
  <worldbody>
    <geom name="plane" type="plane" size="0.6 0.4 0.1" pos="0 0 -0.5" euler="0.2 0 0"/>
    <geom name="sphere" type="sphere" size="0.12" pos="0.3 0.2 0.1"/>
    <geom name="capsule" type="capsule" size="0.08 0.15" pos="-0.3 0.1 0" euler="0.5 0.3 0"/>
    <geom name="ellipsoid" type="ellipsoid" size="0.1 0.2 0.05" pos="0 -0.3 0.2" euler="0 0.4 1"/>
    <geom name="cylinder" type="cylinder" size="0.1 0.12" pos="0.1 0.35 -0.2" euler="1 0 0.3"/>
    <geom name="box" type="box" size="0.1 0.05 0.2" pos="-0.1 -0.1 -0.1" euler="0.3 0.6 0.9"/>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def primitives():
    model = mujoco.MjModel.from_xml_string(PRIMITIVES)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _rays(n, seed, centre=(0.0, 0.0, 0.0), spread=0.4):
    """Origins on a 1 m shell around centre, aimed within +-spread of it (most hit, some miss)."""
    rng = np.random.default_rng(seed)
    origin = rng.normal(size=(n, 3))
    origin = centre + origin / np.linalg.norm(origin, axis=1, keepdims=True)
    target = centre + rng.uniform(-spread, spread, size=(n, 3))
    dirs = target - origin
    return origin, dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def _mj_ray(model, data, origin, direction, group=None):
    geomid = np.zeros(1, np.int32)
    dist = mujoco.mj_ray(model, data, origin, direction, group, 1, -1, geomid)
    return dist, int(geomid[0])


def _cast_one(model, data, groups=(True,) * 6):
    by_type = raycast.select_geoms(model.geom_type, model.geom_group, groups)
    visible = jnp.ones(model.ngeom, bool)
    fn = jax.jit(
        lambda o, d: raycast.cast(
            by_type,
            jnp.asarray(model.geom_size),
            jnp.asarray(data.geom_xpos),
            jnp.asarray(data.geom_xmat).reshape(-1, 3, 3),
            visible,
            o,
            d,
        )
    )
    return fn


@pytest.mark.parametrize("name", ["plane", "sphere", "capsule", "ellipsoid", "cylinder", "box"])
def test_each_primitive_matches_mj_ray(name):
    model = mujoco.MjModel.from_xml_string(PRIMITIVES)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    group = np.zeros(6, np.uint8)
    group[0] = 1
    # Only this geom: the others go to group 3, which neither caster sees.
    model.geom_group[:] = 3
    model.geom_group[gid] = 0
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    fn = _cast_one(model, data, groups=(True, False, False, False, False, False))
    hits = 0
    for seed in range(4):
        origins, dirs = _rays(64, seed, data.geom_xpos[gid], spread=0.2)
        for o, d in zip(origins, dirs, strict=True):
            want, want_id = _mj_ray(model, data, o, d, group)
            got, got_id = fn(jnp.asarray(o, jnp.float32), jnp.asarray(d[None], jnp.float32))
            got, got_id = float(got[0]), int(got_id[0])
            if want < 0:
                assert got_id == -1 and np.isinf(got), (name, o, d, got)
            else:
                hits += 1
                assert got_id == gid, (name, o, d, want, got)
                np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert hits >= 20, f"{name}: only {hits} of 256 rays hit; the test would prove little"


def test_rays_from_inside_a_closed_geom_report_the_exit(primitives):
    model, data = primitives
    fn = _cast_one(model, data)
    for name in ("box", "sphere", "capsule", "cylinder", "ellipsoid"):
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        centre = data.geom_xpos[gid].copy()
        d = np.array([0.3, -0.5, 0.81])
        d /= np.linalg.norm(d)
        want, want_id = _mj_ray(model, data, centre, d)
        got, got_id = fn(jnp.asarray(centre, jnp.float32), jnp.asarray(d[None], jnp.float32))
        assert int(got_id[0]) == want_id == gid
        np.testing.assert_allclose(float(got[0]), want, rtol=1e-4)


def test_nearest_of_many_geoms_matches_mj_ray(primitives):
    model, data = primitives
    fn = _cast_one(model, data)
    origins, dirs = _rays(128, 7)
    agree = 0
    for o, d in zip(origins, dirs, strict=True):
        want, want_id = _mj_ray(model, data, o, d)
        got, got_id = fn(jnp.asarray(o, jnp.float32), jnp.asarray(d[None], jnp.float32))
        assert int(got_id[0]) == want_id
        if want >= 0:
            np.testing.assert_allclose(float(got[0]), want, rtol=1e-4, atol=1e-5)
            agree += 1
    assert agree > 40


def test_meshes_in_rendered_groups_are_refused():
    types = np.array([raycast.BOX, raycast.MESH])
    with pytest.raises(ValueError, match="mesh"):
        raycast.select_geoms(types, np.array([1, 1]), render.RENDER_GROUPS)
    # the same mesh outside the rendered groups is fine
    ids = raycast.select_geoms(types, np.array([1, 0]), render.RENDER_GROUPS)
    assert ids[raycast.BOX].tolist() == [0]


def test_desk_camera_matches_mjx_ray(env, world):
    """The whole desk seen by both cameras: the same geom and distance as mjx.ray per pixel."""
    m = env.model_for(world.variant)
    d = world.data
    for cam, spec in zip(env.camera_ids, env.config.cameras, strict=True):
        origin, dirs, _ = render.camera_rays(m, d, cam, spec, world.render_params)
        flat = dirs.reshape(-1, 3)
        by_type = raycast.select_geoms(m.geom_type, m.geom_group, render.RENDER_GROUPS)
        ours = jax.jit(
            lambda o, v, m=m, d=d, by_type=by_type: raycast.cast(
                by_type, m.geom_size, d.geom_xpos, d.geom_xmat, render.geom_visible(m), o, v
            )
        )
        dist, gid = ours(origin, flat)
        ref_dist, ref_gid = jax.jit(
            jax.vmap(
                lambda v, m=m, d=d, o=origin: mjx.ray(m, d, o, v, geomgroup=render.RENDER_GROUPS)
            )
        )(flat)
        dist, gid, ref_dist, ref_gid = map(np.asarray, (dist, gid, ref_dist, ref_gid))
        same = gid == ref_gid
        assert same.mean() > 0.995, (spec.name, same.mean())  # edge pixels may tie
        hit = same & (gid >= 0)
        assert hit.sum() > 0.5 * gid.size
        np.testing.assert_allclose(dist[hit], ref_dist[hit], rtol=1e-4, atol=1e-5)
