"""The Gen3 + gripper model: compiles, kinematics match the published figures, gripper stroke."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import gr2jax  # noqa: F401
from gr2jax.sim import robot, scene

# Joint anchor heights at q = 0 (sim.md, from the Gen3's figures), metres.
ANCHOR_Z = (0.1564, 0.2848, 0.4952, 0.7056, 0.914, 1.0199, 1.1259)


@pytest.fixture(scope="module")
def arm():
    m = mujoco.MjModel.from_xml_string(robot.robot_only_xml())
    return m, mujoco.MjData(m)


@pytest.mark.parametrize("variant", scene.VARIANTS)
def test_scene_compiles_in_mujoco_and_mjx(variant):
    m = scene.build_model(variant)
    assert m.nu == 8 and m.nmat > 0
    assert (m.geom_contype == 0).all() and (m.geom_conaffinity == 0).all()
    assert m.npair == len(scene.contact_pairs()) == 28
    assert all(m.geom_type != mujoco.mjtGeom.mjGEOM_MESH)
    mx = mjx.put_model(m)
    assert mx.nq == m.nq


def _block_in_open_drawer_pushed_sideways(wall_contacts: bool) -> float:
    """Plain MuJoCo: the red block on the floor of the open drawer, sliding at 1.5 m/s toward
    the left side wall. Returns how far past the wall's inner face its far side ends after 1 s
    (metres; < 0: inside)."""
    m = scene.build_model("D", wall_contacts=wall_contacts)
    d = mujoco.MjData(m)
    d.qpos[m.jnt_qposadr[m.joint("drawer_joint").id]] = 0.22  # open
    mujoco.mj_forward(m, d)
    floor, wall = d.geom("drawer_bottom"), d.geom("drawer_side_l")
    half = m.geom_size[m.geom("red_block").id]
    floor_top = floor.xpos[2] + m.geom_size[floor.id][2]
    adr = m.jnt_qposadr[m.joint("red_block_joint").id]
    d.qpos[adr : adr + 3] = (floor.xpos[0], floor.xpos[1], floor_top + half[2] - 2e-4)
    d.qpos[adr + 3 : adr + 7] = (1, 0, 0, 0)
    # +y, toward drawer_side_l: friction alone would stop it ~11 cm on, past the wall (7.5 cm)
    d.qvel[m.jnt_dofadr[m.joint("red_block_joint").id] + 1] = 1.5
    for _ in range(210):  # 1 s
        mujoco.mj_step(m, d)
    inner_face = wall.xpos[1] - m.geom_size[wall.id][1]
    return float(d.geom("red_block").xpos[1] + half[1] - inner_face)


def test_wall_contacts_keep_a_block_inside_the_drawer():
    m = scene.build_model("D", wall_contacts=True)
    assert m.npair == len(scene.contact_pairs(wall_contacts=True)) == 28 + 3 * len(scene.WALL_GEOMS)
    assert _block_in_open_drawer_pushed_sideways(True) < 2e-3  # stopped at the wall
    assert _block_in_open_drawer_pushed_sideways(False) > 0.02  # the default: through it


def test_fk_anchor_heights_at_zero(arm):
    m, d = arm
    mujoco.mj_forward(m, d)
    for i, z in enumerate(ANCHOR_Z):
        assert abs(d.xanchor[m.joint(f"joint_{i + 1}").id][2] - z) < 3e-3
    # TCP: 2F-85 base 61.5 mm past the bracelet (z 1.1874), pads 120 mm further.
    assert abs(d.site("tcp").xpos[2] - (1.1874 + robot.TCP_OFFSET)) < 3e-3


def test_jax_fk_matches_mujoco(arm):
    m, d = arm
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, 7)
        d.qpos[:7] = q
        mujoco.mj_forward(m, d)
        pos, rot = robot.fk(jnp.asarray(q, jnp.float32))
        np.testing.assert_allclose(pos, d.site("tcp").xpos, atol=1e-5)
        np.testing.assert_allclose(rot, d.site("tcp").xmat.reshape(3, 3), atol=1e-5)


def test_ready_pose_is_top_down_over_the_desk():
    pos, rot = robot.fk(jnp.asarray(robot.READY_QPOS, jnp.float32))
    np.testing.assert_allclose(pos, robot.READY_TCP_POS, atol=2e-3)
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=2e-3)  # approach axis points down
    lo, hi = robot.JOINT_RANGES.T
    assert np.all((robot.READY_QPOS > lo) & (robot.READY_QPOS < hi))


def test_ik_reaches_a_reachable_target_within_5mm():
    q0 = jnp.asarray(robot.READY_QPOS, jnp.float32)
    target = jnp.asarray(robot.READY_TCP_POS + np.array([0.12, -0.15, -0.15]), jnp.float32)
    rot = jnp.asarray(robot.READY_TCP_ROT, jnp.float32)
    q = robot.ik_solve(q0, target, rot, iters=30)
    pos, r = robot.fk(q)
    assert float(jnp.linalg.norm(pos - target)) < 5e-3
    assert float(jnp.abs(r - rot).max()) < 0.02
    lo, hi = robot.JOINT_RANGES.T
    assert np.all((np.asarray(q) >= lo) & (np.asarray(q) <= hi))


def _pad_gap(m, d):
    left, right = d.geom("left_finger_pad"), d.geom("right_finger_pad")
    axis = d.site("tcp").xmat.reshape(3, 3)[:, 1]  # finger-opening axis
    return float(np.dot(left.xpos - right.xpos, axis) - 2 * robot.PAD_HALF[1])


def test_gripper_opens_to_85mm_and_closes(arm):
    m, d = arm
    mujoco.mj_resetData(m, d)
    d.ctrl[:7] = d.qpos[:7] = robot.READY_QPOS
    d.ctrl[7] = robot.FINGER_TRAVEL
    for _ in range(300):
        mujoco.mj_step(m, d)
    assert abs(_pad_gap(m, d) - 0.085) < 2e-3
    d.ctrl[7] = 0.0
    for _ in range(300):
        mujoco.mj_step(m, d)
    assert _pad_gap(m, d) < 2e-3
    # The fingers stay mirrored (joint equality).
    assert abs(d.joint("finger_left").qpos[0] - d.joint("finger_right").qpos[0]) < 1e-3
