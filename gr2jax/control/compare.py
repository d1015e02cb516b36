"""The batched env's JAX IK and the mink tracker on the same 200 Hz Cartesian trajectories.

    res = compare(pos [T, 3], euler [T, 3])      # kinematic: commanded joints, FK of each
    for name, (pos, euler) in reference_trajectories().items(): ...

The JAX tracker is exactly the env's: `robot.ik_step` (damping 0.05, rotation weight 0.5,
null-space pull toward the ready pose, joint clamps) `iters` times per sample, warm-started from
the previous solution (`lax.scan`, jitted). The mink tracker is `tracker.MinkTracker`, one QP per
5 ms tick. Both are evaluated by the JAX FK of the joints they command (tool-frame error against
the trajectory sample, and between the two), with no physics in the loop.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.angles import wrap_pi
from gr2jax.control import deploy
from gr2jax.control import tracker as tk
from gr2jax.sim import env as sim_env
from gr2jax.sim import robot

TOLERANCE_M = 0.005  # tool-frame position agreement asked of both trackers (and of each other)


@functools.partial(jax.jit, static_argnames=("iters",))
def jax_ik_track(q0, pos, euler, iters: int = 2, damping: float = 0.05):
    """The env's IK per 200 Hz sample: q0 [7], pos [T, 3], euler [T, 3] -> q [T, 7]."""
    posture = jnp.asarray(robot.READY_QPOS, jnp.float32)

    def one(q, target):
        p, e = target
        rot = sim_env.euler_to_mat(e)
        for _ in range(iters):
            q = robot.ik_step(q, p, rot, damping=damping, posture=posture)
        return q, q

    _, qs = jax.lax.scan(one, jnp.asarray(q0, jnp.float32), (pos, euler))
    return qs


@jax.jit
def fk_batch(q):
    """q [T, 7] -> TCP pos [T, 3], rot [T, 3, 3]."""
    return jax.vmap(robot.fk)(q)


def mink_track(pos, euler, tracker: tk.MinkTracker | None = None, q0=robot.READY_QPOS):
    """Run the mink tracker along the samples; returns (q [T, 7], solve seconds [T])."""
    tracker = tk.MinkTracker() if tracker is None else tracker
    tracker.reset(np.asarray(q0))
    qs, ts = [], []
    for p, e in zip(np.asarray(pos, np.float64), np.asarray(euler, np.float64), strict=True):
        qs.append(tracker.step(p, deploy.euler_to_mat(e)))
        ts.append(tracker.last_solve_s)
    return np.asarray(qs), np.asarray(ts)


def _rot_err(rot, target_rot):
    c = (np.einsum("tij,tij->t", rot, target_rot) - 1.0) * 0.5
    return np.arccos(np.clip(c, -1.0, 1.0))


def compare(pos, euler, q0=robot.READY_QPOS, tracker: tk.MinkTracker | None = None) -> dict:
    """Tool-frame errors (m, rad) of both trackers along one trajectory, and between them."""
    pos = np.asarray(pos, np.float32)
    euler = np.asarray(euler, np.float32)
    q_jax = np.asarray(jax_ik_track(jnp.asarray(q0, jnp.float32), pos, euler))
    q_mink, solve_s = mink_track(pos, euler, tracker, q0)
    p_jax, r_jax = (np.asarray(a) for a in fk_batch(q_jax))
    p_mink, r_mink = (np.asarray(a) for a in fk_batch(q_mink.astype(np.float32)))
    target_rot = np.stack([deploy.euler_to_mat(e) for e in euler])
    e_jax = np.linalg.norm(p_jax - pos, axis=-1)
    e_mink = np.linalg.norm(p_mink - pos, axis=-1)
    return {
        "jax_pos_err_max": float(e_jax.max()),
        "jax_pos_err_mean": float(e_jax.mean()),
        "mink_pos_err_max": float(e_mink.max()),
        "mink_pos_err_mean": float(e_mink.mean()),
        "jax_vs_mink_pos_max": float(np.linalg.norm(p_jax - p_mink, axis=-1).max()),
        "jax_rot_err_max": float(_rot_err(r_jax, target_rot).max()),
        "mink_rot_err_max": float(_rot_err(r_mink, target_rot).max()),
        "mink_solve_ms_median": float(np.median(solve_s) * 1e3),
        "q_jax": q_jax,
        "q_mink": q_mink,
    }


def reference_trajectories(seconds: float = 2.0, hz: float = 200.0) -> dict:
    """Smooth, reachable TCP paths around the ready pose, clear of the fixtures by more than the
    collision limit keeps (so both trackers are asked the same thing): (pos, euler) [T, 3]."""
    t = np.arange(int(seconds * hz)) / hz
    p0 = np.asarray(robot.fk(jnp.asarray(robot.READY_QPOS))[0], np.float64)
    e0 = deploy.mat_to_euler(np.asarray(robot.READY_TCP_ROT))
    ramp = np.minimum(t / 0.5, 1.0)[:, None]  # start at rest on the ready pose
    circle = p0 + ramp * np.stack(
        [
            0.08 * np.sin(2 * np.pi * 0.5 * t) - 0.04,
            0.08 * (1 - np.cos(2 * np.pi * 0.5 * t)),
            0 * t,
        ],
        -1,
    )
    s = 0.5 - 0.5 * np.cos(np.pi * np.minimum(t / seconds, 1.0))
    down = p0 + s[:, None] * np.array([0.05, -0.15, -0.17])
    twist = np.tile(e0, (len(t), 1))
    twist[:, 2] += 0.6 * np.sin(2 * np.pi * 0.5 * t) * ramp[:, 0]
    twist[:, 0] += 0.2 * np.sin(2 * np.pi * 0.25 * t) * ramp[:, 0]
    return {
        "circle_r8cm": (circle, np.tile(e0, (len(t), 1))),
        "reach_down_to_8cm": (down, np.tile(e0, (len(t), 1))),
        "yaw_roll_sweep": (np.tile(p0, (len(t), 1)), wrap_pi(twist)),
    }
