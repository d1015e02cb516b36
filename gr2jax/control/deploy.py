"""A deployment-style loop on one world: policy -> smoothing -> 200 Hz mink tracking -> CPU MuJoCo.

    dep = Deployment(policy, DeployConfig(variant="D"))
    obs = dep.reset(sim_env.make_spec("D"))        # the batched env's reset layout
    log = dep.run(seconds=5.0)                     # or dep.tick() in your own loop

`policy(obs) -> chunk [k, 7]`: obs is a `gr2jax.sim.env.Obs` with the batched env's robot_obs
[15] and scene_obs [24] (NumPy; no images on this path: rgb / depth / seg are empty dicts), the
chunk k relative actions in the env's convention (xyz * 0.02 m, euler * 0.05 rad per action,
added to the previous *target* pose, world frame, gripper > 0 opens; one action = 1 / 30 s).

Timing: the policy is called every `execute` actions (at action_hz / execute; 6 Hz for the
defaults), its chunk becomes a 200 Hz trajectory (`smoothing.smooth`, starting at the pose and
velocity being commanded; or the unsmoothed staircase of the batched env when
`smoothing=False`), each 5 ms tick the mink tracker turns the trajectory sample into joint
targets for the position actuators, and physics runs `physics_substeps` mj_steps per tick on
`scene.build_model(variant)` with timestep 1 / (tick_hz * physics_substeps). The env-style
target (what the next chunk's actions are added to) advances by the executed actions exactly
as in the batched env, whether or not the smoothed trajectory has caught up with it.
"""

from __future__ import annotations

import dataclasses
import time
import types
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gr2jax.angles import wrap_pi
from gr2jax.control import smoothing as sm
from gr2jax.control import tracker as tk
from gr2jax.sim import env as sim_env
from gr2jax.sim import robot, scene


@dataclasses.dataclass(frozen=True)
class DeployConfig:
    variant: str = "D"
    tick_hz: float = 200.0
    physics_substeps: int = 1
    execute: int = 5  # actions of each chunk executed before the policy is asked again
    smoothing: bool = True
    smoothing_config: sm.SmoothingConfig = sm.SmoothingConfig()
    tracker_config: tk.TrackerConfig = tk.TrackerConfig()
    obstacles: tuple[tk.Box, ...] = ()
    log_distance: bool = True  # arm-to-fixture distance of the simulated arm every tick


# -- NumPy versions of the env's observation conventions ------------------------------------


def mat_to_euler(r: np.ndarray) -> np.ndarray:
    """[..., 3, 3] -> [..., 3] euler xyz (R = Rz Ry Rx), as `sim_env.mat_to_euler`."""
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_to_mat(e) -> np.ndarray:
    """[3] euler xyz -> [3, 3] (R = Rz Ry Rx), as `sim_env.euler_to_mat`."""
    cr, sr, cp, sp, cy, sy = (
        np.cos(e[0]),
        np.sin(e[0]),
        np.cos(e[1]),
        np.sin(e[1]),
        np.cos(e[2]),
        np.sin(e[2]),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotation_angle(r: np.ndarray, target: np.ndarray) -> float:
    """Angle (rad) of the rotation between two rotation matrices."""
    return float(np.arccos(np.clip((np.trace(r.T @ target) - 1.0) * 0.5, -1.0, 1.0)))


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, q / np.linalg.norm(q))
    return out.reshape(3, 3)


class Deployment:
    """One simulated world driven like the real robot (see the module docstring)."""

    def __init__(self, policy: Callable, config: DeployConfig = DeployConfig()):
        self.policy = policy
        self.config = cfg = config
        sc = cfg.smoothing_config
        if abs(sc.tick_hz - cfg.tick_hz) > 1e-9:
            raise ValueError("smoothing_config.tick_hz must equal DeployConfig.tick_hz")
        if abs(cfg.tracker_config.dt * cfg.tick_hz - 1.0) > 1e-9:
            raise ValueError("tracker_config.dt must be 1 / tick_hz")
        self.model = scene.build_model(
            cfg.variant, timestep=1.0 / (cfg.tick_hz * cfg.physics_substeps)
        )
        self.data = mujoco.MjData(self.model)
        self.index = scene.scene_index(self.model)
        self.tracker = tk.MinkTracker(cfg.tracker_config, cfg.variant, cfg.obstacles)
        self._pairs = None
        if cfg.log_distance:
            if cfg.obstacles:
                raise ValueError("log_distance with obstacles: the physics model has no obstacles")
            self._pairs = tk.geom_pairs(self.model)
        self._smooth = jax.jit(
            lambda wp, p, e, v: (
                sm.smooth(wp, p, e, v, sc) if cfg.smoothing else sm.hold_trajectory(wp, p, e, sc)
            )
        )
        self._waypoints = jax.jit(lambda c, p, e, g: sm.chunk_waypoints(c, p, e, g, sc))
        self.log: dict[str, list] = {}

    # -- reset / observe ---------------------------------------------------------------------
    def reset(self, spec: sim_env.ResetSpec | None = None) -> sim_env.Obs:
        """Lay the desk out as the batched env's reset does; robot at the ready pose."""
        spec = sim_env.make_spec(self.config.variant) if spec is None else spec
        if scene.VARIANTS[int(spec.variant)] != self.config.variant:
            raise ValueError(f"spec is variant {int(spec.variant)}; model is {self.config.variant}")
        idx = self.index
        stand_in = types.SimpleNamespace(
            index=idx,
            layout=jnp.asarray(
                [
                    [scene.VARIANT_SPECS[v].drawer_y, scene.VARIANT_SPECS[v].cabinet_y, 0.0]
                    for v in scene.VARIANTS
                ],
                jnp.float32,
            ),
            block_half=jnp.asarray(np.stack([scene.block_half_sizes(v) for v in scene.VARIANTS])),
        )
        # The env's own layout function (pure jnp; `self` only supplies index, layout, sizes).
        qpos = sim_env.Env.layout_qpos(stand_in, spec, jnp.asarray(self.model.qpos0, jnp.float32))
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = np.asarray(qpos, np.float64)
        self.data.ctrl[idx.arm_actuators] = robot.READY_QPOS
        self.data.ctrl[idx.gripper_actuator] = robot.FINGER_TRAVEL
        mujoco.mj_forward(self.model, self.data)
        self.tracker.reset(robot.READY_QPOS)
        self.tracker.sync_scene(self.model, self.data)
        pos, rot = self.tracker.tcp_pose()
        self.target_pos = pos.astype(np.float32)  # env-style target (actions add to this)
        self.target_euler = mat_to_euler(rot).astype(np.float32)
        self.gripper_action = 1.0
        self.led = float(spec.led)
        self.lightbulb = float(spec.lightbulb)
        self.button_pressed = False
        self.traj = None
        self.traj_i = 0
        self.ticks = 0
        self.next_policy_tick = 0.0
        self.cmd_pos, self.cmd_euler, self.cmd_vel = pos, mat_to_euler(rot), np.zeros(6)
        self.log = {
            k: []
            for k in (
                "t",
                "cmd_pos",
                "cmd_euler",
                "tcp_pos",
                "tcp_rot_err",
                "ik_pos",
                "q",
                "q_cmd",
                "solve_s",
                "policy_s",
                "min_dist",
            )
        }
        return self.observe()

    def robot_obs(self) -> np.ndarray:
        d, idx = self.data, self.index
        return np.concatenate(
            [
                d.site_xpos[idx.tcp_site],
                mat_to_euler(d.site_xmat[idx.tcp_site].reshape(3, 3)),
                [np.sum(d.qpos[idx.finger_qpos])],
                d.qpos[idx.arm_qpos],
                [self.gripper_action],
            ]
        ).astype(np.float32)

    def scene_obs(self) -> np.ndarray:
        d, idx = self.data, self.index
        blocks = []
        for adr in idx.block_qpos:
            blocks += [d.qpos[adr : adr + 3], mat_to_euler(_quat_to_mat(d.qpos[adr + 3 : adr + 7]))]
        return np.concatenate(
            [d.qpos[idx.fixture_qpos], [self.lightbulb, self.led], *blocks]
        ).astype(np.float32)

    def observe(self) -> sim_env.Obs:
        return sim_env.Obs(
            rgb={}, depth={}, seg={}, robot_obs=self.robot_obs(), scene_obs=self.scene_obs()
        )

    # -- the loop ----------------------------------------------------------------------------
    def _plan(self) -> None:
        sc = self.config.smoothing_config
        t0 = time.perf_counter()
        chunk = np.asarray(self.policy(self.observe()), np.float32)
        if chunk.ndim != 2 or chunk.shape[1] != 7:
            raise ValueError(f"policy must return a chunk [k, 7]; got {chunk.shape}")
        wp = self._waypoints(chunk, self.target_pos, self.target_euler, self.gripper_action)
        traj = self._smooth(wp, self.cmd_pos, self.cmd_euler, self.cmd_vel)
        self.traj = jax.tree.map(np.asarray, traj)
        self.traj_i = 0
        n_exec = min(self.config.execute, chunk.shape[0])
        self.target_pos = np.asarray(wp.pos[n_exec - 1])
        self.target_euler = np.asarray(wrap_pi(wp.euler[n_exec - 1]))
        self.log["policy_s"].append(time.perf_counter() - t0)
        self.next_policy_tick += n_exec * self.config.tick_hz / sc.action_hz

    def tick(self) -> None:
        """One 5 ms tick: maybe re-plan, advance the trajectory, track, step physics."""
        cfg, idx, d = self.config, self.index, self.data
        if self.ticks >= self.next_policy_tick - 1e-6:
            self._plan()
        # Sample 0 of a new trajectory is the pose already commanded; advance first.
        self.traj_i = min(self.traj_i + 1, self.traj.pos.shape[0] - 1)
        i = self.traj_i
        self.cmd_pos = self.traj.pos[i].astype(np.float64)
        self.cmd_euler = self.traj.euler[i].astype(np.float64)
        self.cmd_vel = self.traj.vel[i].astype(np.float64)
        self.gripper_action = float(self.traj.gripper[i])
        target_rot = euler_to_mat(self.cmd_euler)
        self.tracker.sync_scene(self.model, d)
        q_cmd = self.tracker.step(self.cmd_pos, target_rot)
        d.ctrl[idx.arm_actuators] = q_cmd
        d.ctrl[idx.gripper_actuator] = robot.FINGER_TRAVEL if self.gripper_action > 0 else 0.0
        button_adr, switch_adr = int(idx.fixture_qpos[2]), int(idx.fixture_qpos[3])
        for _ in range(cfg.physics_substeps):
            mujoco.mj_step(self.model, d)
            pressed = d.qpos[button_adr] > 0.5 * scene.BUTTON_TRAVEL
            if pressed and not self.button_pressed:
                self.led = 1.0 - self.led
            self.button_pressed = bool(pressed)
        self.lightbulb = float(d.qpos[switch_adr] > 0.5 * scene.SWITCH_RANGE)
        self.ticks += 1
        lg = self.log
        tcp_rot = d.site_xmat[idx.tcp_site].reshape(3, 3)
        lg["t"].append(d.time)
        lg["cmd_pos"].append(self.cmd_pos)
        lg["cmd_euler"].append(self.cmd_euler)
        lg["tcp_pos"].append(d.site_xpos[idx.tcp_site].copy())
        lg["tcp_rot_err"].append(rotation_angle(tcp_rot, target_rot))
        lg["ik_pos"].append(self.tracker.tcp_pose()[0])
        lg["q"].append(d.qpos[idx.arm_qpos].copy())
        lg["q_cmd"].append(q_cmd)
        lg["solve_s"].append(self.tracker.last_solve_s)
        if self._pairs is not None:
            lg["min_dist"].append(tk.min_arm_distance(self.model, d, pairs=self._pairs))

    def run(self, seconds: float) -> dict[str, np.ndarray]:
        """Tick for `seconds` of simulated time; returns the log as arrays."""
        if self.traj is None and self.ticks == 0 and not self.log:
            self.reset()
        for _ in range(int(round(seconds * self.config.tick_hz))):
            self.tick()
        return {k: np.asarray(v) for k, v in self.log.items()}
