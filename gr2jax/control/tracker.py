"""200 Hz Cartesian tracking of the TCP with mink on a CPU `mujoco` model of our Gen3 + desk.

    tracker = MinkTracker(TrackerConfig(), variant="D")
    tracker.reset(q_arm)                       # from the measured joints
    tracker.sync_scene(sim_model, sim_data)    # fixture / finger positions (optional, per tick)
    q_cmd = tracker.step(target_pos, target_rot)   # one 5 ms tick: QP solve + integrate

The tracking model is the desk scene of `gr2jax.sim.scene` (same XML, same geoms) with the
blocks, actuators, tendon, equality and contact pairs removed (it is only used for kinematics,
Jacobians and distances; never stepped). Fingers and the fixture joints (drawer, door, button,
switch) stay in the model, their positions copied from the simulation by `sync_scene`, and are
frozen in the QP by a `mink.DofFreezingTask` used as an equality constraint, so the solution is
the 7-DoF arm's. Extra box obstacles (`Box`) can be added (tests put a wall in the way).

Each tick solves one QP (`mink.solve_ik`, qpsolvers' daqp):
- FrameTask on the TCP site (position cost 1, orientation cost 0.5 per rad: the batched env's
  rotation weight), dead-beat gain 1, small Levenberg-Marquardt damping for unreachable targets;
- PostureTask toward the ready pose (small cost, arm dofs only): resolves the 7th DoF (elbow);
- ManipulabilityTask (below): keeps Yoshikawa's manipulability above a threshold;
- ConfigurationLimit (joints 2, 4, 6; 1, 3, 5, 7 are continuous), VelocityLimit (Gen3 joint
  speeds, Kinova's published 1.39 rad/s for joints 1-4 and 1.22 rad/s for 5-7);
- CollisionAvoidanceLimit between the arm's geoms (link capsules from the first moving link,
  wrist camera housing, palm, finger links; not the pads, which must touch handles, button,
  blocks and desk) and the fixtures (desk top and body, pedestal, shelf, cabinet, bulb post,
  door, drawer front, button and switch housings) plus any extra obstacles.

Manipulability: a task, not a posture bias. The posture term already pulls toward the ready
pose; a stronger pull there would fight every frame target away from it, while singular
configurations are not "far from ready" in any simple sense (the wrist singularity q6 = 0 is
one joint away). The task uses the actual gradient of w(q) = sqrt(det(J J^T)) (analytic, from
the geometric Jacobian's Hessian) and is a hinge: error e = max(0, 1 - w / w_min), so it is
silent (zero row) while the arm is well-conditioned and pushes along grad w in the null space
of the frame task when w drops below w_min. That keeps tracking unbiased in the normal
workspace and acts only where damping alone would let the arm creep into a singularity.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import mink
import mujoco
import numpy as np

from gr2jax.sim import robot, scene

ARM_GEOMS: tuple[str, ...] = (
    "shoulder_link_geom",
    "half_arm_1_link_geom",
    "half_arm_2_link_geom",
    "forearm_link_geom",
    "spherical_wrist_1_link_geom",
    "spherical_wrist_2_link_geom",
    "bracelet_link_geom",
    "wrist_camera_housing",
    "palm",
    "left_finger_link",
    "right_finger_link",
)
FIXTURE_GEOMS: tuple[str, ...] = (
    "desk_top",
    "desk_body",
    "pedestal",
    "shelf",
    "cabinet_side_l",
    "cabinet_side_r",
    "cabinet_base",
    "bulb_post",
    "bulb",
    "door",
    "drawer_front",
    "button_housing",
    "switch_housing",
)
FROZEN_JOINTS: tuple[str, ...] = (
    *robot.FINGER_JOINTS,
    "drawer_joint",
    "slider_joint",
    "button_joint",
    "switch_joint",
)
GEN3_MAX_JOINT_VEL = (1.39, 1.39, 1.39, 1.39, 1.22, 1.22, 1.22)  # rad/s


class Box(NamedTuple):
    """An extra static obstacle for the tracker (world frame, half sizes, metres)."""

    name: str
    pos: tuple[float, float, float]
    half: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    dt: float = 0.005
    position_cost: float = 1.0
    orientation_cost: float = 0.5
    frame_lm_damping: float = 0.1
    posture_cost: float = 1e-2
    posture: tuple[float, ...] = tuple(float(v) for v in robot.READY_QPOS)
    manipulability_cost: float = 0.1
    manipulability_min: float = 0.02  # w_min; the ready pose has w = 0.060 (6-D, m and rad)
    damping: float = 1e-4  # global LM damping of the QP
    max_joint_vel: tuple[float, ...] = GEN3_MAX_JOINT_VEL
    collision: bool = True
    min_distance: float = 0.01  # m, arm geoms vs fixtures
    detection_distance: float = 0.05
    collision_gain: float = 0.85
    limit_gain: float = 0.95
    solver: str = "daqp"


def tracker_model(variant: str = "D", obstacles: tuple[Box, ...] = ()) -> mujoco.MjModel:
    """The kinematic tracking model (see the module docstring)."""
    spec = mujoco.MjSpec.from_string(scene.scene_xml(variant))
    for coll in (spec.pairs, spec.actuators, spec.equalities, spec.tendons):
        for item in list(coll):
            spec.delete(item)
    for c in scene.BLOCKS:
        spec.delete(spec.body(f"{c}_block"))
    for box in obstacles:
        spec.worldbody.add_geom(
            name=box.name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=list(box.pos),
            size=list(box.half),
            rgba=[0.8, 0.2, 0.2, 0.5],
        )
    # mink's CollisionAvoidanceLimit keeps only pairs that pass the contype/conaffinity test;
    # this model is never stepped, so switching the bits on costs nothing.
    for name in ARM_GEOMS + FIXTURE_GEOMS + tuple(b.name for b in obstacles):
        g = spec.geom(name)
        g.contype, g.conaffinity = 1, 1
    # mj_geomDistance between two boxes does not report a separation distance (it only sees
    # them once they overlap; measured: the palm box went 7.6 mm into a wall box while capsule
    # links held 10 mm), and every fixture is a box. So the arm's boxes (palm, camera housing,
    # finger links) are replaced by capsules along their longest axis in this model: radius =
    # the larger other half size, same extent along the axis. Tight on the faces; the box edges
    # along the axis stick out by up to (sqrt(2) - 1) x radius (12 mm for the palm), which the
    # 10 mm minimum distance mostly covers (an enclosing capsule made the shelf front unreachable).
    for name in ARM_GEOMS:
        g = spec.geom(name)
        if g.type == mujoco.mjtGeom.mjGEOM_BOX:
            half = np.array(g.size, float)
            ax = int(np.argmax(half))
            others = np.delete(half, ax)
            radius = float(np.max(others))
            c = np.sqrt(0.5)
            turn = [(c, 0.0, c, 0.0), (c, -c, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)][ax]  # z -> axis
            quat = np.zeros(4)
            mujoco.mju_mulQuat(quat, np.array(g.quat, float), np.array(turn))
            g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            g.quat = quat
            g.size = [radius, max(half[ax] - radius, 1e-4), 0.0]
    return spec.compile()


def manipulability_and_grad(jac: np.ndarray) -> tuple[float, np.ndarray]:
    """w = sqrt(det(J J^T)) and dw/dq for a serial chain of revolute joints.

    jac [6, n]: world-frame geometric Jacobian at the tool point (rows: linear, angular), columns
    in chain order. Uses dJ_i/dq_j = (w_a x v_b, w_j x w_i [j < i]) with a = min(i, j),
    b = max(i, j) and dw/dq_j = w * tr((J J^T)^-1 J H_j^T).
    """
    lin, ang = jac[:3], jac[3:]
    n = jac.shape[1]
    a_mat = jac @ jac.T
    det = max(float(np.linalg.det(a_mat)), 0.0)
    w = float(np.sqrt(det))
    if w < 1e-12:
        return w, np.zeros(n)
    b_mat = np.linalg.solve(a_mat, jac)  # A^-1 J  [6, n]
    idx = np.arange(n)
    lo, hi = np.minimum.outer(idx, idx), np.maximum.outer(idx, idx)  # [j, i]
    h_lin = np.cross(ang[:, lo], lin[:, hi], axis=0)  # [3, j, i]
    h_ang = np.cross(ang[:, idx[:, None]], ang[:, idx[None, :]], axis=0)
    h_ang = h_ang * (idx[:, None] < idx[None, :])
    grad = w * (np.einsum("kji,ki->j", h_lin, b_mat[:3]) + np.einsum("kji,ki->j", h_ang, b_mat[3:]))
    return w, grad


class ManipulabilityTask(mink.Task):
    """Hinge task e = max(0, 1 - w / w_min) on the arm's TCP manipulability (see module doc)."""

    k = 1

    def __init__(self, model, site: str, dofs, w_min: float, cost: float, gain: float = 1.0):
        super().__init__(cost=np.array([cost]), gain=gain, lm_damping=0.0)
        self.model = model
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        self.dofs = np.asarray(dofs)
        self.w_min = w_min
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._key = None
        self._cache = (0.0, np.zeros(len(self.dofs)))
        self.last_w = 0.0

    def _measure(self, configuration):
        key = configuration.data.qpos.tobytes()
        if key != self._key:
            mujoco.mj_jacSite(self.model, configuration.data, self._jacp, self._jacr, self.site_id)
            jac = np.concatenate([self._jacp, self._jacr])[:, self.dofs]
            self._cache = manipulability_and_grad(jac)
            self._key = key
            self.last_w = self._cache[0]
        return self._cache

    def compute_error(self, configuration) -> np.ndarray:
        w, _ = self._measure(configuration)
        return np.array([max(0.0, 1.0 - w / self.w_min)])

    def compute_jacobian(self, configuration) -> np.ndarray:
        w, grad = self._measure(configuration)
        row = np.zeros((1, self.model.nv))
        if w < self.w_min:
            row[0, self.dofs] = -grad / self.w_min
        return row


class MinkTracker:
    """One QP per tick toward a TCP pose; keeps its own joint command (integrated, not measured)."""

    def __init__(
        self,
        config: TrackerConfig = TrackerConfig(),
        variant: str = "D",
        obstacles: tuple[Box, ...] = (),
    ):
        self.config = cfg = config
        self.model = m = tracker_model(variant, obstacles)
        self.configuration = mink.Configuration(m)
        jid = [m.joint(j).id for j in robot.ARM_JOINTS]
        self.arm_qpos = m.jnt_qposadr[jid].copy()
        self.arm_dof = m.jnt_dofadr[jid].copy()
        self.frozen_joints = FROZEN_JOINTS
        frozen_ids = [m.joint(j).id for j in FROZEN_JOINTS]
        self.frozen_qpos = m.jnt_qposadr[frozen_ids].copy()
        self.frozen_range = m.jnt_range[frozen_ids].copy()
        self.tcp_site = m.site(robot.TCP_SITE).id

        self.frame_task = mink.FrameTask(
            robot.TCP_SITE,
            "site",
            position_cost=cfg.position_cost,
            orientation_cost=cfg.orientation_cost,
            lm_damping=cfg.frame_lm_damping,
        )
        posture_cost = np.zeros(m.nv)
        posture_cost[self.arm_dof] = cfg.posture_cost
        self.posture_task = mink.PostureTask(m, cost=posture_cost)
        self.manip_task = ManipulabilityTask(
            m, robot.TCP_SITE, self.arm_dof, cfg.manipulability_min, cfg.manipulability_cost
        )
        self.tasks = [self.frame_task, self.posture_task]
        if cfg.manipulability_cost > 0:
            self.tasks.append(self.manip_task)
        self.freeze = mink.DofFreezingTask(
            m, dof_indices=[int(m.jnt_dofadr[j]) for j in frozen_ids]
        )
        self.limits: list = [
            mink.ConfigurationLimit(m, gain=cfg.limit_gain),
            mink.VelocityLimit(m, dict(zip(robot.ARM_JOINTS, cfg.max_joint_vel, strict=True))),
        ]
        self.fixture_geoms = FIXTURE_GEOMS + tuple(b.name for b in obstacles)
        self.collision_limit = None
        if cfg.collision:
            self.collision_limit = mink.CollisionAvoidanceLimit(
                m,
                [(list(ARM_GEOMS), list(self.fixture_geoms))],
                gain=cfg.collision_gain,
                minimum_distance_from_collisions=cfg.min_distance,
                collision_detection_distance=cfg.detection_distance,
            )
            self.limits.append(self.collision_limit)
        self._sync_map = None
        self._pairs = None
        self.failures = 0
        self.last_solve_s = 0.0
        self.reset(np.asarray(cfg.posture))

    # ------------------------------------------------------------------------------------
    def reset(self, q_arm, frozen_q=None) -> None:
        """Set the joint command to q_arm [7] (and the frozen joints, in FROZEN_JOINTS order)."""
        q = self.configuration.q.copy() if frozen_q is None else self.model.qpos0.copy()
        q[self.arm_qpos] = q_arm
        if frozen_q is not None:
            q[self.frozen_qpos] = np.clip(frozen_q, *self.frozen_range.T)
        self.configuration.update(q)
        target = q.copy()
        target[self.arm_qpos] = np.asarray(self.config.posture)
        self.posture_task.set_target(target)
        self.failures = 0

    def _full(self, q_arm):
        q = self.configuration.q.copy()
        q[self.arm_qpos] = q_arm
        return q

    def sync_scene(self, sim_model: mujoco.MjModel, sim_data: mujoco.MjData) -> None:
        """Copy finger and fixture joint positions from a simulation of the desk (by name)."""
        if self._sync_map is None:
            self._sync_map = np.array(
                [sim_model.jnt_qposadr[sim_model.joint(j).id] for j in FROZEN_JOINTS]
            )
        q = self.configuration.data.qpos
        lo, hi = self.frozen_range.T
        q[self.frozen_qpos] = np.clip(sim_data.qpos[self._sync_map], lo + 1e-9, hi - 1e-9)
        self.configuration.update()

    @property
    def q_arm(self) -> np.ndarray:
        return self.configuration.q[self.arm_qpos].copy()

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.configuration.data
        return d.site_xpos[self.tcp_site].copy(), d.site_xmat[self.tcp_site].reshape(3, 3).copy()

    def step(self, target_pos, target_rot) -> np.ndarray:
        """One tick toward the TCP pose (pos [3], rot [3, 3]); returns the arm command q [7]."""
        cfg = self.config
        t0 = time.perf_counter()
        self.frame_task.set_target(
            mink.SE3.from_rotation_and_translation(
                mink.SO3.from_matrix(np.asarray(target_rot, np.float64)),
                np.asarray(target_pos, np.float64),
            )
        )
        try:
            v = mink.solve_ik(
                self.configuration,
                self.tasks,
                cfg.dt,
                cfg.solver,
                damping=cfg.damping,
                limits=self.limits,
                constraints=[self.freeze],
            )
        except mink.NoSolutionFound:
            self.failures += 1  # hold the command this tick
        else:
            self.configuration.integrate_inplace(v, cfg.dt)
        self.last_solve_s = time.perf_counter() - t0
        return self.q_arm

    def min_distance(self) -> float:
        """Smallest distance (m) between the arm geoms and the fixtures at the current command."""
        if self._pairs is None:
            self._pairs = geom_pairs(self.model, self.fixture_geoms)
        return min_arm_distance(self.model, self.configuration.data, pairs=self._pairs)


def geom_pairs(model: mujoco.MjModel, fixtures=FIXTURE_GEOMS) -> np.ndarray:
    """[P, 2] geom id pairs (arm geom, fixture) that can come close (not parent/child)."""
    pairs = []
    for a in ARM_GEOMS:
        ga = model.geom(a).id
        for f in fixtures:
            gf = model.geom(f).id
            ba, bf = model.geom_bodyid[ga], model.geom_bodyid[gf]
            if model.body_parentid[model.body_weldid[ba]] == model.body_weldid[bf]:
                continue  # the first link sits on the pedestal by construction
            pairs.append((ga, gf))
    return np.array(pairs)


def min_arm_distance(
    model, data, fixtures=FIXTURE_GEOMS, distmax: float = 0.2, pairs=None
) -> float:
    """Smallest mj_geomDistance between arm geoms and fixtures (distmax if none is closer)."""
    fromto = np.zeros(6)
    best = distmax
    for ga, gf in geom_pairs(model, fixtures) if pairs is None else pairs:
        best = min(best, mujoco.mj_geomDistance(model, data, int(ga), int(gf), distmax, fromto))
    return float(best)
