"""From a predicted chunk of relative actions to a smooth 200 Hz Cartesian trajectory, in JAX.

    wp = chunk_waypoints(chunk, target_pos, target_euler, gripper, cfg)   # the env's convention
    traj = smooth(wp, start_pos, start_euler, start_vel, cfg)             # [n_out] samples
    traj = smooth_chunk(chunk, target_pos, target_euler, cfg=cfg)         # both in one call

Everything is pure JAX on static shapes (k and the config are static), so it jits and vmaps
over a batch of worlds.

1. Waypoints. The k actions are integrated exactly as `gr2jax.sim.env.Env.step` does: each
   component is sanitised (clip to [-1, 1], NaN/inf -> 0), xyz * 0.02 m is added to the
   previous target position and clamped to the workspace box, euler xyz * 0.05 rad is added to
   the previous target euler angles. Waypoint i is the env's target after action i, at time
   i / action_hz after the start.
2. Fit. Per pose coordinate, a dense grid of n + 1 samples x_0..x_n over the chunk's duration
   (n = ceil(k * tick_hz / action_hz), so the grid step h <= 1 / tick_hz) minimises

       fit_weight * sum_i |x(t_i) - p_i|^2                     (x(t_i): linear interp. of the grid)
     + jerk_weight * tau^5 * integral |x'''|^2 dt               (tau = 1 / action_hz)
     + accel_weight * tau^3 * integral |x''|^2 dt

   with x_0 = start pose, x_1 = x_0 + h * s * start velocity (continuity with the trajectory
   being replaced: the time scaling below divides velocities by s), and, if `pin_end`,
   x_n = p_k and (if `rest_at_end`) x_{n-1} = x_n. The weights are dimensionless (tau makes
   the integrals comparable with squared waypoint errors). The problem is a banded quadratic in
   x; because its matrix depends only on the static config it
   is solved once, in float64 NumPy, into a linear operator (x = G @ [p_1..p_k, x_0, v_0]), and
   the JAX side is a matmul: the closed form of the least squares, exact and cheap. The
   grid is linear in the pinned velocity, so each scale s tried below refits at the cost of
   one [n + 1, 6] multiply-add.
3. Limits by time scaling. The fitted curve's peak linear / angular speed and acceleration
   (finite differences on the output grid) give a slow-down factor s >= 1 with
   v / s <= v_max and a / s^2 <= a_max; the curve is resampled at tick_hz at times t / s
   (Catmull-Rom interpolation of the fitted grid), and the check is repeated on the resampled
   output (`scale_iters` passes) so the limits hold on what is actually sent. s is capped at
   `max_scale` (then `within_limits` is False). Samples after the end hold the last pose.

Orientation: the six coordinates are (x, y, z, roll, pitch, yaw) in the env's euler convention
(R = Rz Ry Rx). Euler angles are smoothed as *unwrapped deltas relative to the start pose*
(the running sum of the chunk's euler increments plus the small start offset), not through a
log map: the batched env adds the action's euler increments to its euler target, so smoothing
the same coordinates reproduces exactly the targets the env would have used, and deltas within
a chunk stay small (k * 0.05 rad per axis). Angular limits apply to the angular velocity
(`euler_rates_to_omega`), not to the norm of the euler rates, which differs from it by up to
~40% at a 1 rad pitch.

The gripper follows the actions' own clock (action i from i / action_hz), not the time-scaled
motion, as the batched env applies it; see `smooth`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.angles import wrap_pi
from gr2jax.sim import env as sim_env

_EC = sim_env.EnvConfig


@dataclasses.dataclass(frozen=True)
class SmoothingConfig:
    """Static smoothing settings (hashable: changing one re-traces)."""

    action_hz: float = 30.0  # the rate the policy's relative actions are defined at
    tick_hz: float = 200.0  # output sample rate (the tracker's rate)
    fit_weight: float = 1.0
    jerk_weight: float = 0.5
    accel_weight: float = 0.0
    pin_end: bool = True
    rest_at_end: bool = True
    # Cartesian limits of the commanded TCP (Gen3: 0.5 m/s is Kinova's published top speed).
    max_lin_vel: float = 0.5  # m/s
    max_lin_acc: float = 4.0  # m/s^2
    max_ang_vel: float = 1.5  # rad/s (norm of the angular velocity, not of the euler rates)
    max_ang_acc: float = 20.0  # rad/s^2
    max_scale: float = 4.0
    scale_iters: int = 3
    # The env's action convention (defaults = EnvConfig's).
    pos_scale: float = sim_env.POS_SCALE
    rot_scale: float = sim_env.ROT_SCALE
    workspace_lo: tuple[float, float, float] = _EC.workspace_lo
    workspace_hi: tuple[float, float, float] = _EC.workspace_hi

    def fit_steps(self, k: int) -> int:
        """Grid intervals n of the fit for a chunk of k actions."""
        return int(math.ceil(k * self.tick_hz / self.action_hz - 1e-9))

    def out_len(self, k: int) -> int:
        """Samples in the output (room for the slowest allowed time scaling, plus the start)."""
        return int(math.ceil(k / self.action_hz * self.max_scale * self.tick_hz - 1e-9)) + 1


class Waypoints(NamedTuple):
    pos: jax.Array  # [k, 3] target positions after each action (clamped as the env does)
    euler: jax.Array  # [k, 3] target euler, unwrapped (start euler + running sum)
    gripper: jax.Array  # [k] gripper command after each action (+1 open, -1 close)
    invalid: jax.Array  # int32 NaN/inf components in the chunk


class Trajectory(NamedTuple):
    """A smoothed chunk resampled at tick_hz; sample 0 is the start pose."""

    pos: jax.Array  # [n_out, 3]
    euler: jax.Array  # [n_out, 3] wrapped to [-pi, pi)
    vel: jax.Array  # [n_out, 6] (linear m/s, euler rates rad/s), finite differences
    gripper: jax.Array  # [n_out] command of the action whose 1 / action_hz slot holds the sample
    scale: jax.Array  # time-scaling factor s >= 1
    duration: jax.Array  # seconds until the end pose (= k / action_hz * s)
    n_valid: jax.Array  # int32: samples up to and including the end pose
    within_limits: jax.Array  # bool: s did not hit max_scale
    peak: jax.Array  # [4] measured lin vel, lin acc, ang vel, ang acc on the output


def chunk_waypoints(chunk, target_pos, target_euler, gripper=1.0, cfg=SmoothingConfig()):
    """Integrate k relative actions [k, 7] from the current target pose, as the env does."""
    lo, hi = jnp.asarray(cfg.workspace_lo), jnp.asarray(cfg.workspace_hi)

    def one(carry, a):
        pos, euler, grip = carry
        clean, grip, n_bad = sim_env.sanitize_action(a, grip)
        pos = jnp.clip(pos + cfg.pos_scale * clean[:3], lo, hi)
        euler = euler + cfg.rot_scale * clean[3:6]
        return (pos, euler, grip), (pos, euler, grip, n_bad)

    init = (
        jnp.asarray(target_pos, jnp.float32),
        jnp.asarray(target_euler, jnp.float32),
        jnp.asarray(gripper, jnp.float32),
    )
    _, (pos, euler, grip, bad) = jax.lax.scan(one, init, jnp.asarray(chunk, jnp.float32))
    return Waypoints(pos, euler, grip, jnp.sum(bad))


@functools.lru_cache(maxsize=32)
def fit_operator(cfg: SmoothingConfig, k: int) -> np.ndarray:
    """[n + 1, k + 2] float64 map from (p_1..p_k, x_0, v_0) to the fitted grid x_0..x_n."""
    n = cfg.fit_steps(k)
    if n < 4:
        raise ValueError(f"chunk of k={k} gives a fit grid of {n} steps; need >= 4")
    tau = 1.0 / cfg.action_hz
    h = k * tau / n
    # S: waypoint values by linear interpolation of the grid.
    s = np.zeros((k, n + 1))
    for i in range(1, k + 1):
        u = i * n / k
        j = min(int(np.floor(u)), n - 1)
        f = u - j
        s[i - 1, j] += 1 - f
        s[i - 1, j + 1] += f
    d3 = np.zeros((n - 2, n + 1))
    for j in range(n - 2):
        d3[j, j : j + 4] = (-1, 3, -3, 1)
    d2 = np.zeros((n - 1, n + 1))
    for j in range(n - 1):
        d2[j, j : j + 3] = (1, -2, 1)
    quad = (
        cfg.fit_weight * s.T @ s
        + cfg.jerk_weight * (tau / h) ** 5 * d3.T @ d3
        + cfg.accel_weight * (tau / h) ** 3 * d2.T @ d2
    )
    lin = cfg.fit_weight * s.T  # x^T lin p  (p = waypoints [k])
    # x = T z + U c, c = (p_1..p_k, x_0, v_0): pinned samples written in terms of the inputs.
    m = k + 2
    fixed: dict[int, np.ndarray] = {}
    row = np.zeros(m)
    row[k] = 1.0
    fixed[0] = row
    row = np.zeros(m)
    row[k], row[k + 1] = 1.0, h
    fixed[1] = row
    if cfg.pin_end:
        row = np.zeros(m)
        row[k - 1] = 1.0
        fixed[n] = row
        if cfg.rest_at_end:
            fixed[n - 1] = row.copy()
    free = [j for j in range(n + 1) if j not in fixed]
    t_mat = np.zeros((n + 1, len(free)))
    t_mat[free, np.arange(len(free))] = 1.0
    u_mat = np.zeros((n + 1, m))
    for j, r in fixed.items():
        u_mat[j] = r
    # cost(z) = (Tz + Uc)^T Q (Tz + Uc) - 2 (Tz + Uc)^T lin p  ->  z = A^-1 T^T (lin P - Q U) c
    pick_p = np.zeros((k, m))
    pick_p[:, :k] = np.eye(k)
    a = t_mat.T @ quad @ t_mat
    rhs = t_mat.T @ (lin @ pick_p - quad @ u_mat)
    z = np.linalg.solve(a, rhs)
    return t_mat @ z + u_mat


def _catmull_rom(grid, u):
    """Sample grid [n + 1, d] at fractional indices u [m] (clamped to [0, n])."""
    n = grid.shape[0] - 1
    u = jnp.clip(u, 0.0, float(n))
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 1)
    f = (u - i)[:, None]
    p0 = grid[jnp.clip(i - 1, 0, n)]
    p1 = grid[i]
    p2 = grid[i + 1]
    p3 = grid[jnp.clip(i + 2, 0, n)]
    # Mirror the ends (keeps a zero end velocity at rest).
    p0 = jnp.where((i == 0)[:, None], 2 * p1 - p2, p0)
    p3 = jnp.where((i + 2 > n)[:, None], 2 * p2 - p1, p3)
    f2, f3 = f * f, f * f * f
    return 0.5 * (
        2 * p1
        + (p2 - p0) * f
        + (2 * p0 - 5 * p1 + 4 * p2 - p3) * f2
        + (3 * p1 - p0 - 3 * p2 + p3) * f3
    )


def euler_rates_to_omega(euler, rates):
    """Angular velocity [..., 3] (world frame) of euler angles [..., 3] (R = Rz Ry Rx) moving at
    `rates` [..., 3]: omega = rz * z + Rz(yaw) (ry * y + Ry(pitch) rx * x). Its norm equals the
    norm of the rates only at pitch = 0 (|omega|^2 = |rates|^2 - 2 sin(pitch) rx rz)."""
    _, pitch, yaw = euler[..., 0], euler[..., 1], euler[..., 2]
    rx, ry, rz = rates[..., 0], rates[..., 1], rates[..., 2]
    cp, sp, cy, sy = jnp.cos(pitch), jnp.sin(pitch), jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([cy * cp * rx - sy * ry, sy * cp * rx + cy * ry, rz - sp * rx], -1)


def _peaks(x, dt, euler0=None):
    """[4] peak linear vel, linear acc, angular vel, angular acc of samples x [m, 6]; the
    angular figures are of the angular velocity, with x's euler angles offset by euler0 [3]
    (x holds them relative to the start)."""
    v = jnp.diff(x, axis=0) / dt
    a = jnp.diff(v, axis=0) / dt
    euler = x[:, 3:] if euler0 is None else x[:, 3:] + euler0
    omega = euler_rates_to_omega(0.5 * (euler[1:] + euler[:-1]), v[:, 3:])
    alpha = jnp.diff(omega, axis=0) / dt
    return jnp.stack(
        [
            jnp.max(jnp.linalg.norm(v[:, :3], axis=-1)),
            jnp.max(jnp.linalg.norm(a[:, :3], axis=-1)),
            jnp.max(jnp.linalg.norm(omega, axis=-1)),
            jnp.max(jnp.linalg.norm(alpha, axis=-1)),
        ]
    )


def _needed_scale(peak, cfg):
    lim = jnp.array([cfg.max_lin_vel, cfg.max_lin_acc, cfg.max_ang_vel, cfg.max_ang_acc])
    ratio = peak / lim
    return jnp.maximum(1.0, jnp.maximum(jnp.max(ratio[::2]), jnp.sqrt(jnp.max(ratio[1::2]))))


def smooth(
    waypoints: Waypoints,
    start_pos,
    start_euler,
    start_vel=None,
    cfg: SmoothingConfig = SmoothingConfig(),
) -> Trajectory:
    """Fit, limit and resample one chunk's waypoints (see the module docstring).

    start_pos [3], start_euler [3]: the pose the trajectory starts from (the sample being
    commanded now); start_vel [6] its velocity (zeros if None).
    """
    k = waypoints.pos.shape[0]
    n = cfg.fit_steps(k)
    n_out = cfg.out_len(k)
    tau = 1.0 / cfg.action_hz
    h_fit = k * tau / n
    dt = 1.0 / cfg.tick_hz
    start_pos = jnp.asarray(start_pos, jnp.float32)
    start_euler = jnp.asarray(start_euler, jnp.float32)
    start_vel = jnp.zeros(6) if start_vel is None else jnp.asarray(start_vel, jnp.float32)
    # Orientation relative to the start: small unwrapped deltas.
    offset = wrap_pi(waypoints.euler[0] - start_euler)
    rel_euler = offset + (waypoints.euler - waypoints.euler[0])
    rel = jnp.concatenate([waypoints.pos - start_pos, rel_euler], -1)  # [k, 6]
    op = jnp.asarray(fit_operator(cfg, k), jnp.float32)  # [n + 1, k + 2]
    grid_of_waypoints = op[:, :k] @ rel  # [n + 1, 6] (x_0 = 0: the start is the origin)
    grid_per_start_vel = op[:, k + 1]  # [n + 1]: the grid is linear in the pinned velocity

    def grid(scale):
        # Resampling at t / s divides the fitted curve's velocities by s, so the fit pins
        # s * v_0: the output then leaves the start at exactly v_0, with no velocity step.
        return grid_of_waypoints + grid_per_start_vel[:, None] * (scale * start_vel)[None]

    t_out = jnp.arange(n_out, dtype=jnp.float32) * dt

    def resample(scale):
        return _catmull_rom(grid(scale), t_out / (scale * h_fit))

    scale = _needed_scale(_peaks(grid(1.0), h_fit, start_euler), cfg)
    for _ in range(cfg.scale_iters):
        scale = jnp.minimum(scale, cfg.max_scale)
        scale = scale * _needed_scale(_peaks(resample(scale), dt, start_euler), cfg)
    within = scale <= cfg.max_scale * (1 + 1e-6)
    scale = jnp.minimum(scale, cfg.max_scale)
    x = resample(scale)
    vel = jnp.concatenate([jnp.diff(x, axis=0) / dt, jnp.zeros((1, 6))], 0)
    duration = k * tau * scale
    # The gripper follows the actions' own clock (action i from i / action_hz), not the
    # time-scaled motion: the batched env applies each action's gripper command at once, and
    # the env-style target a re-plan continues from has advanced by the executed actions, so
    # the gripper a re-plan observes must be that of the last executed action.
    action_idx = jnp.clip(jnp.floor(t_out / tau + 1e-4).astype(jnp.int32), 0, k - 1)
    return Trajectory(
        pos=x[:, :3] + start_pos,
        euler=wrap_pi(x[:, 3:] + start_euler),
        vel=vel,
        gripper=waypoints.gripper[action_idx],
        scale=scale,
        duration=duration,
        n_valid=jnp.minimum(jnp.ceil(duration / dt - 1e-4).astype(jnp.int32) + 1, n_out),
        within_limits=within,
        peak=_peaks(x, dt, start_euler),
    )


def smooth_chunk(
    chunk,
    target_pos,
    target_euler,
    gripper=1.0,
    start_pos=None,
    start_euler=None,
    start_vel=None,
    cfg: SmoothingConfig = SmoothingConfig(),
) -> tuple[Trajectory, Waypoints]:
    """chunk [k, 7] relative actions from the env-style target pose -> (trajectory, waypoints).

    The start pose defaults to the target pose (no trajectory in flight).
    """
    wp = chunk_waypoints(chunk, target_pos, target_euler, gripper, cfg)
    start_pos = target_pos if start_pos is None else start_pos
    start_euler = target_euler if start_euler is None else start_euler
    return smooth(wp, start_pos, start_euler, start_vel, cfg), wp


def hold_trajectory(
    waypoints: Waypoints, start_pos, start_euler, cfg: SmoothingConfig = SmoothingConfig()
) -> Trajectory:
    """The unsmoothed reference: each waypoint held for 1 / action_hz (a staircase, as the batched
    env's targets are), at tick_hz, on the same output grid as `smooth`."""
    k = waypoints.pos.shape[0]
    n_out = cfg.out_len(k)
    dt = 1.0 / cfg.tick_hz
    t = jnp.arange(n_out, dtype=jnp.float32) * dt
    # Sample 0 is the pose being commanded now; from sample 1 on, waypoint i is held for tau.
    idx = jnp.clip(jnp.floor((t - dt) * cfg.action_hz + 1e-4).astype(jnp.int32), 0, k - 1)
    x = jnp.concatenate([waypoints.pos, waypoints.euler], -1)[idx]
    start = jnp.concatenate([jnp.asarray(start_pos), jnp.asarray(start_euler)])
    offset = wrap_pi(x[:, 3:] - start[3:])  # unwrap euler near the start
    x = jnp.concatenate([x[:, :3], start[3:] + offset], -1).at[0].set(start)
    vel = jnp.concatenate([jnp.diff(x, axis=0) / dt, jnp.zeros((1, 6))], 0)
    duration = jnp.float32(k / cfg.action_hz)
    return Trajectory(
        pos=x[:, :3],
        euler=wrap_pi(x[:, 3:]),
        vel=vel,
        gripper=waypoints.gripper[idx],
        scale=jnp.float32(1.0),
        duration=duration,
        n_valid=jnp.int32(min(int(math.ceil(k * cfg.tick_hz / cfg.action_hz)) + 1, n_out)),
        within_limits=jnp.bool_(False),
        peak=_peaks(x, dt),
    )


def jerk_cost(x, dt):
    """Mean squared jerk of samples x [m, d] at spacing dt (finite differences)."""
    j = jnp.diff(x, n=3, axis=0) / dt**3
    return jnp.mean(jnp.sum(j * j, axis=-1))
