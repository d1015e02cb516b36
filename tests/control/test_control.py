"""Smoothing, mink tracking, the JAX-vs-mink comparison and the deployment loop (CPU, ~1 min)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.angles import wrap_pi
from gr2jax.control import compare, deploy
from gr2jax.control import smoothing as sm
from gr2jax.control import tracker as tk
from gr2jax.sim import env as sim_env
from gr2jax.sim import robot

CFG = sm.SmoothingConfig()
READY_POS = np.asarray(robot.fk(jnp.asarray(robot.READY_QPOS))[0])
READY_EULER = deploy.mat_to_euler(robot.READY_TCP_ROT)


def _noisy_chunk(k=10, seed=0, noise=0.4):
    rng = np.random.default_rng(seed)
    chunk = np.zeros((k, 7), np.float32)
    chunk[:, 0], chunk[:, 2], chunk[:, 5], chunk[:, 6] = 0.5, -0.3, 0.3, 1.0
    chunk[:, :6] += noise * rng.standard_normal((k, 6))
    return np.clip(chunk, -1, 1)


def _rel(traj, start_euler):
    e = np.unwrap(np.asarray(traj.euler), axis=0)
    e = e - e[0] + wrap_pi(e[0] - start_euler)
    return np.concatenate([np.asarray(traj.pos), e], -1)


def test_smoothing_keeps_endpoints_and_lowers_jerk():
    chunk = _noisy_chunk()
    traj, wp = jax.jit(lambda c: sm.smooth_chunk(c, READY_POS, READY_EULER, cfg=CFG))(chunk)
    n = int(traj.n_valid)
    np.testing.assert_allclose(traj.pos[0], READY_POS, atol=1e-6)
    np.testing.assert_allclose(wrap_pi(traj.euler[0] - READY_EULER), 0, atol=1e-5)
    np.testing.assert_allclose(traj.pos[n - 1], wp.pos[-1], atol=1e-5)
    np.testing.assert_allclose(wrap_pi(traj.euler[n - 1] - wp.euler[-1]), 0, atol=1e-5)
    np.testing.assert_allclose(traj.pos[-1], wp.pos[-1], atol=1e-5)  # held after the end
    # Reference: the waypoints linearly interpolated at 200 Hz over the same (scaled) duration.
    x = _rel(traj, READY_EULER)[:n]
    t = np.linspace(0, 1, n)
    knots = np.linspace(0, 1, len(chunk) + 1)
    pts = np.concatenate(
        [np.concatenate([READY_POS, READY_EULER])[None], np.concatenate([wp.pos, wp.euler], -1)]
    )
    lin = np.stack([np.interp(t, knots, pts[:, d]) for d in range(6)], -1)
    dt = 1 / CFG.tick_hz
    assert float(sm.jerk_cost(x, dt)) < 0.05 * float(sm.jerk_cost(lin, dt))
    hold = sm.hold_trajectory(wp, READY_POS, READY_EULER, CFG)
    assert float(sm.jerk_cost(x, dt)) < 0.01 * float(sm.jerk_cost(_rel(hold, READY_EULER), dt))
    # The fit stays close to the waypoints it smooths.
    dev = np.min(
        np.linalg.norm(np.asarray(traj.pos)[:, None] - np.asarray(wp.pos)[None], axis=-1), 0
    )
    assert dev.max() < 0.02


def test_smoothing_respects_limits_and_batches():
    chunks = np.stack([_noisy_chunk(seed=s, noise=0.6) for s in range(8)])
    chunks[0, :, :6] = 1.0  # the fastest chunk the env accepts
    f = jax.jit(jax.vmap(lambda c: sm.smooth_chunk(c, READY_POS, READY_EULER, cfg=CFG)[0]))
    traj = f(chunks)
    assert traj.pos.shape == (8, CFG.out_len(10), 3)
    assert bool(jnp.all(traj.within_limits))
    dt = 1 / CFG.tick_hz
    lim = np.array([CFG.max_lin_vel, CFG.max_lin_acc, CFG.max_ang_vel, CFG.max_ang_acc])
    for b in range(8):
        x = _rel(jax.tree.map(lambda a, b=b: a[b], traj), READY_EULER)
        v = np.diff(x, axis=0) / dt
        a = np.diff(v, axis=0) / dt
        euler = x[:, 3:] + READY_EULER - x[0, 3:]
        omega = np.asarray(sm.euler_rates_to_omega(0.5 * (euler[1:] + euler[:-1]), v[:, 3:]))
        peaks = [
            np.linalg.norm(v[:, :3], axis=-1).max(),
            np.linalg.norm(a[:, :3], axis=-1).max(),
            np.linalg.norm(omega, axis=-1).max(),
            np.linalg.norm(np.diff(omega, axis=0) / dt, axis=-1).max(),
        ]
        assert np.all(np.array(peaks) <= lim * 1.01), (b, peaks)
    assert float(traj.scale[0]) > 1.0  # the full-speed chunk had to be slowed down


def test_a_replan_continues_the_commanded_velocity():
    """Chunks chained as the deploy loop does (re-plan after 5 of 10 actions, from the sample
    being commanded): the speed carries over and the acceleration limit holds across it."""
    chunk = np.zeros((10, 7), np.float32)
    chunk[:, 0], chunk[:, 6] = 0.5, 1.0  # +x at 0.3 m/s, inside every limit
    f = jax.jit(lambda c, tp, te, p, e, v: sm.smooth_chunk(c, tp, te, 1.0, p, e, v, cfg=CFG))
    dt = 1 / CFG.tick_hz
    target_pos, target_euler = READY_POS, READY_EULER
    start = (READY_POS, READY_EULER, np.zeros(6, np.float32))
    commanded = [READY_POS[0]]
    for ticks in (34, 33, 33, 34):  # 5 actions at 30 Hz = 33.3 ticks of 5 ms
        traj, wp = f(chunk, target_pos, target_euler, *start)
        commanded += list(np.asarray(traj.pos[1 : ticks + 1, 0]))
        start = (traj.pos[ticks], traj.euler[ticks], traj.vel[ticks])
        target_pos, target_euler = wp.pos[4], wp.euler[4]
    v = np.diff(commanded) / dt
    acc = np.abs(np.diff(v)) / dt
    assert acc.max() <= CFG.max_lin_acc * 1.05, acc.max()  # a velocity step was ~50 m/s^2
    assert v[34:].min() > 0.15  # no braking at a re-plan (the speed fell to ~0.1 m/s there)


def test_the_gripper_follows_the_actions_clock():
    """Action i's gripper command holds from i / 30 s, however much the motion is slowed."""
    chunk = np.zeros((10, 7), np.float32)
    chunk[:, 0], chunk[:, 6] = 1.0, 1.0
    chunk[3:, 6] = -1.0  # close from action 3
    traj, _ = sm.smooth_chunk(chunk, READY_POS, READY_EULER, cfg=CFG)
    assert float(traj.scale) > 2  # the motion is slowed down ...
    g = np.asarray(traj.gripper)
    t = np.arange(len(g)) / CFG.tick_hz
    np.testing.assert_array_equal(g, np.where(t >= 3 / 30 - 1e-6, -1.0, 1.0))  # ... not it


def test_angular_velocity_of_euler_rates_matches_the_rotation():
    rng = np.random.default_rng(0)
    for pitch in (0.0, 0.3, 1.0, -1.2):
        euler = np.array([rng.uniform(-3, 3), pitch, rng.uniform(-3, 3)])
        rates = rng.standard_normal(3)
        h = 1e-6
        r0, r1 = deploy.euler_to_mat(euler), deploy.euler_to_mat(euler + h * rates)
        w = (r1 @ r0.T - np.eye(3)) / h  # skew(omega), world frame
        expected = np.array([w[2, 1], w[0, 2], w[1, 0]])
        got = np.asarray(sm.euler_rates_to_omega(jnp.asarray(euler), jnp.asarray(rates)))
        np.testing.assert_allclose(got, expected, atol=1e-4)


@pytest.fixture(scope="module")
def tracker():
    return tk.MinkTracker()


@pytest.mark.parametrize(
    "offset, yaw", [((0.08, 0.1, -0.1), 0.3), ((-0.1, -0.15, -0.05), -0.4), ((0.0, 0.0, 0.1), 0.0)]
)
def test_tracker_reaches_reachable_targets(tracker, offset, yaw):
    tracker.reset(robot.READY_QPOS)
    target = READY_POS + np.asarray(offset)
    rot = deploy.euler_to_mat(READY_EULER + np.array([0.0, 0.0, yaw]))
    for _ in range(300):
        tracker.step(target, rot)
    pos, r = tracker.tcp_pose()
    assert np.linalg.norm(pos - target) < 0.005
    assert deploy.rotation_angle(r, rot) < 0.02
    assert tracker.failures == 0


def test_collision_avoidance_keeps_distance_from_a_wall():
    wall = tk.Box("wall", (0.56, 0.0, 0.25), (0.01, 0.3, 0.3))
    target = np.array([0.68, 0.0, 0.25])  # behind the wall
    for collision in (True, False):
        tr = tk.MinkTracker(tk.TrackerConfig(collision=collision), obstacles=(wall,))
        tr.reset(robot.READY_QPOS)
        pairs = tk.geom_pairs(tr.model, ("wall",))
        dists = []
        for _ in range(300):
            tr.step(target, robot.READY_TCP_ROT)
            dists.append(tk.min_arm_distance(tr.model, tr.configuration.data, pairs=pairs))
        if collision:
            assert min(dists) > tr.config.min_distance - 0.004, min(dists)
            assert tr.failures == 0
        else:  # the same target drives the arm through the wall without the limit
            assert min(dists) < 0


def test_joint_limits_hold_on_unreachable_targets(tracker):
    lo, hi = robot.JOINT_RANGES.T
    for target in ([1.2, 0.0, 0.3], [0.05, 0.05, -0.3], [0.3, -0.6, 0.9]):
        tracker.reset(robot.READY_QPOS)
        for _ in range(300):
            q = tracker.step(np.asarray(target), robot.READY_TCP_ROT)
            assert np.all(q[robot.JOINT_LIMITED] >= lo[robot.JOINT_LIMITED] - 1e-6)
            assert np.all(q[robot.JOINT_LIMITED] <= hi[robot.JOINT_LIMITED] + 1e-6)
        assert tracker.failures == 0


ROT_TOLERANCE_RAD = 0.02


def test_jax_ik_and_mink_agree_on_the_same_trajectories():
    for name, (pos, euler) in compare.reference_trajectories(seconds=1.5).items():
        r = compare.compare(pos, euler)
        assert r["jax_pos_err_max"] < compare.TOLERANCE_M, (name, r["jax_pos_err_max"])
        assert r["mink_pos_err_max"] < compare.TOLERANCE_M, (name, r["mink_pos_err_max"])
        assert r["jax_vs_mink_pos_max"] < compare.TOLERANCE_M, (name, r["jax_vs_mink_pos_max"])
        # orientation too: yaw_roll_sweep holds its position, so only this checks it
        assert r["jax_rot_err_max"] < ROT_TOLERANCE_RAD, (name, r["jax_rot_err_max"])
        assert r["mink_rot_err_max"] < ROT_TOLERANCE_RAD, (name, r["mink_rot_err_max"])


def test_manipulability_gradient_matches_finite_differences():
    m = tk.tracker_model()
    d = mujoco.MjData(m)
    site = m.site(robot.TCP_SITE).id
    dofs = [m.jnt_dofadr[m.joint(j).id] for j in robot.ARM_JOINTS]
    adr = [m.jnt_qposadr[m.joint(j).id] for j in robot.ARM_JOINTS]

    def w_and_grad(q):
        d.qpos[adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        return tk.manipulability_and_grad(np.concatenate([jp, jr])[:, dofs])

    # The hinge is silent at the ready pose (w 0.060), so it does not bias normal tracking.
    w_ready, _ = w_and_grad(robot.READY_QPOS)
    assert 0.05 < w_ready and w_ready > 2 * tk.TrackerConfig().manipulability_min
    q = robot.READY_QPOS + 0.1
    _, g = w_and_grad(q)
    eye = np.eye(7) * 1e-6
    fd = [(w_and_grad(q + e)[0] - w_and_grad(q - e)[0]) / 2e-6 for e in eye]
    np.testing.assert_allclose(g, fd, atol=1e-6)


def test_deploy_loop_observations_and_tracking():
    k = 10

    def policy(obs):
        assert obs.robot_obs.shape == (15,) and obs.scene_obs.shape == (24,)
        chunk = np.zeros((k, 7), np.float32)
        chunk[:, 1], chunk[:, 6] = 0.5, 1.0  # +y at 0.3 m/s
        return chunk

    dep = deploy.Deployment(policy, deploy.DeployConfig())
    obs = dep.reset(sim_env.make_spec("D"))
    np.testing.assert_allclose(obs.robot_obs[:3], robot.READY_TCP_POS, atol=2e-3)
    assert abs(obs.robot_obs[6] - 2 * robot.FINGER_TRAVEL) < 1e-3
    np.testing.assert_allclose(obs.robot_obs[7:14], robot.READY_QPOS, atol=1e-5)
    log = dep.run(1.0)
    # 1 s of +0.5 actions: the env-style target moved 30 * 0.01 = 0.30 m; the command lags a bit.
    assert abs(dep.target_pos[1] - 0.30) < 1e-4
    assert 0.15 < log["cmd_pos"][-1, 1] <= 0.30 + 1e-6
    assert np.max(np.linalg.norm(log["ik_pos"] - log["cmd_pos"], axis=-1)) < 0.005
    assert np.max(np.linalg.norm(log["tcp_pos"] - log["cmd_pos"], axis=-1)[40:]) < 0.02
    assert np.min(log["min_dist"]) > 0
    assert np.median(log["solve_s"]) < 5e-3
