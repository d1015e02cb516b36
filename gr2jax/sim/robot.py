"""Our Kinova Gen3 7-DoF arm with a 2F-85-style parallel gripper, as MJCF built in Python.

Figures (link offsets, inertias, joint ranges, actuator gains, wrist camera) are the published
Gen3 kinematics (Kinova's Gen3 user guide, as MuJoCo Menagerie's kinova_gen3 model has them);
the shapes are ours: every link is a capsule from its joint to the next joint, the gripper a box
palm with two sliding fingers and box pads. No mesh is loaded, so MJX never runs a mesh collision.

Choices, and what they trade:
- Arm links do not collide with anything (contype = conaffinity = 0, no <pair> names them): the
  task workspace keeps the arm above the desk and MJX pays for no arm contact slot. Only the two
  finger pads collide (pairs are listed by scene.py).
- Armature 0.1 (joints 1-4) / 0.05 (joints 5-7) kg m^2 stands in for the reflected rotor inertia
  of the Gen3's 100:1 actuators; the menagerie model has none and is stiff at dt = 5 ms.
- Gripper: two slide joints (one per finger, 0..42.5 mm each, so the pad gap runs 0..85 mm)
  coupled by a joint equality, driven by one position actuator on their mean (a fixed tendon).
  The 2F-85's four-bar linkage and mesh pads are replaced by straight travel and friction-1.5
  box pads; grasps are what matter here, not the fingertip arc.
- gravcomp="1" on every moving robot body: the Gen3's own controller compensates gravity, and
  without it the kp = 2000 position servos sag ~4 mm at the TCP.

Frames: the tool centre point (TCP) site sits between the pads; its z axis is the approach
direction (out of the palm) and its y axis the finger-opening axis. `fk` below reproduces the
MuJoCo kinematics of the arm in plain JAX for the IK in env.py (tests check they agree).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

ARM_JOINTS: tuple[str, ...] = tuple(f"joint_{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("finger_left", "finger_right")
TCP_SITE = "tcp"
WRIST_CAMERA = "wrist"

# (body name, pos in parent, quat (w x y z) in parent, inertial: pos, quat, mass, diaginertia)
# from the Gen3's published figures; each body's joint is a hinge about its local z.
_LINKS: tuple[tuple, ...] = (
    (
        "shoulder_link",
        (0, 0, 0.15643),
        (0, 1, 0, 0),
        (
            (-2.3e-05, -0.010364, -0.07336),
            (0.707051, 0.0451246, -0.0453544, 0.704263),
            1.3773,
            (0.00488868, 0.00457, 0.00135132),
        ),
    ),
    (
        "half_arm_1_link",
        (0, 0.005375, -0.12838),
        (1, 1, 0, 0),
        (
            (-4.4e-05, -0.09958, -0.013278),
            (0.482348, 0.516286, -0.516862, 0.483366),
            1.1636,
            (0.0113017, 0.011088, 0.00102532),
        ),
    ),
    (
        "half_arm_2_link",
        (0, -0.21038, -0.006375),
        (1, -1, 0, 0),
        (
            (-4.4e-05, -0.006641, -0.117892),
            (0.706144, 0.0213722, -0.0209128, 0.707437),
            1.1636,
            (0.0111633, 0.010932, 0.00100671),
        ),
    ),
    (
        "forearm_link",
        (0, 0.006375, -0.21038),
        (1, 1, 0, 0),
        (
            (-1.8e-05, -0.075478, -0.015006),
            (0.483678, 0.515961, -0.515859, 0.483455),
            0.9302,
            (0.00834839, 0.008147, 0.000598606),
        ),
    ),
    (
        "spherical_wrist_1_link",
        (0, -0.20843, -0.006375),
        (1, -1, 0, 0),
        (
            (1e-06, -0.009432, -0.063883),
            (0.703558, 0.0707492, -0.0707492, 0.703558),
            0.6781,
            (0.00165901, 0.001596, 0.000346988),
        ),
    ),
    (
        "spherical_wrist_2_link",
        (0, 0.00017505, -0.10593),
        (1, 1, 0, 0),
        (
            (1e-06, -0.045483, -0.00965),
            (0.44426, 0.550121, -0.550121, 0.44426),
            0.6781,
            (0.00170087, 0.001641, 0.00035013),
        ),
    ),
    (
        "bracelet_link",
        (0, -0.10593, -0.00017505),
        (1, -1, 0, 0),
        (
            (0.000281, 0.011402, -0.029798),
            (0.394358, 0.596779, -0.577293, 0.393789),
            0.5,
            (0.000657336, 0.000587019, 0.000320645),
        ),
    ),
)
_BASE_INERTIAL = (
    (-0.000648, -0.000166, 0.084487),
    (0.999294, 0.00139618, -0.0118387, 0.035636),
    1.697,
    (0.00462407, 0.00449437, 0.00207755),
)
# Capsule radius per link (base first), fitted by eye to the Gen3's ~90 mm actuator housings.
_LINK_RADII = (0.045, 0.045, 0.042, 0.042, 0.036, 0.034, 0.034, 0.038)

JOINT_RANGES = np.array(
    [
        [-2 * np.pi, 2 * np.pi],
        [-2.24, 2.24],
        [-2 * np.pi, 2 * np.pi],
        [-2.57, 2.57],
        [-2 * np.pi, 2 * np.pi],
        [-2.09, 2.09],
        [-2 * np.pi, 2 * np.pi],
    ]
)
"""[7, 2] rad. Joints 1, 3, 5, 7 are continuous on the real arm; the IK keeps them within one
turn either side of zero so joint targets never wind up without bound."""
JOINT_LIMITED = np.array([False, True, False, True, False, True, False])
KP = np.array([2000.0, 2000, 2000, 2000, 500, 500, 500])
KV = np.array([100.0, 100, 100, 100, 50, 50, 50])
FORCE = np.array([105.0, 105, 105, 105, 52, 52, 52])
ARMATURE = np.array([0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05])

# Gripper geometry (gripper frame: z out of the palm, y the finger axis), metres.
GRIPPER_POS = (0.0, 0.0, -0.0615)  # in the bracelet, as the 2F-85 mounts on the Gen3
GRIPPER_QUAT = (0.0, -1.0, 1.0, 0.0)  # z out of the bracelet, fingers along the bracelet x
TCP_OFFSET = 0.12  # palm base to the pad centres; TCP at z = -0.1815 in the bracelet
FINGER_TRAVEL = 0.0425  # per finger: 2 x 42.5 mm = the 2F-85's 85 mm stroke
PAD_HALF = (0.011, 0.004, 0.0185)  # pad half sizes (x along the palm, y thickness, z length)
PAD_FRICTION = 1.5
GRIPPER_KP = 1000.0  # N/m on the mean finger travel; ~10 N squeeze per finger on a 40 mm block
GRIPPER_FORCE = 30.0

READY_QPOS = np.array([-0.2055, 0.2985, 3.4129, -1.7765, -0.0895, -1.0787, -3.0448])
"""Top-down "ready" pose: TCP at about (0.40, 0, 0.25) with its z axis pointing straight down
and the fingers opening along world x. Computed once with `ik_solve` (seeded near the Gen3's
"home" keyframe, elbow up); tests check where it puts the TCP."""
HOME_QPOS = np.array([0.0, 0.26179939, 3.14159265, -2.26892803, 0.0, 0.95993109, 1.57079633])
"""The Gen3's own "home" keyframe (TCP pointing along +x)."""
READY_TCP_POS = np.array([0.40, 0.0, 0.25])
READY_TCP_ROT = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""[3, 3] columns = TCP x, y, z axes in the world: z down, fingers (y) along world x."""


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _inertial_xml(inertial) -> str:
    pos, quat, mass, diag = inertial
    return (
        f'<inertial pos="{_fmt(pos)}" quat="{_fmt(quat)}" mass="{mass}" '
        f'diaginertia="{_fmt(diag)}"/>'
    )


def _link_capsule(name: str, to, radius: float) -> str:
    return (
        f'<geom name="{name}_geom" type="capsule" fromto="0 0 0 {_fmt(to)}" size="{radius}" '
        f'material="arm" group="1" contype="0" conaffinity="0"/>'
    )


def gripper_xml() -> str:
    """The gripper body tree (palm, two fingers, pads, TCP site), to nest in the bracelet."""
    px, py, pz = PAD_HALF
    pad = (
        f'type="box" size="{px} {py} {pz}" material="pad" group="1" contype="0" '
        f'conaffinity="0" friction="{PAD_FRICTION} 0.01 0.001" solref="0.004 1" '
        f'solimp="0.95 0.99 0.001" priority="1" mass="0"'
    )
    link = (
        'type="box" size="0.012 0.006 0.03" material="gripper" group="1" contype="0" '
        'conaffinity="0" mass="0"'
    )
    finger = (
        '<joint name="{j}" type="slide" axis="0 {s} 0" range="0 {t}" armature="0.01" '
        'damping="2"/>'
        '<inertial pos="0 0 {zc}" mass="0.05" diaginertia="2e-5 2e-5 1e-5"/>'
        '<geom name="{n}_link" {link} pos="0 {sy} {zl}"/>'
        '<geom name="{n}_pad" {pad} pos="0 {sp} {zp}"/>'
    )
    zl, zp = TCP_OFFSET - 0.03, TCP_OFFSET
    fingers = "".join(
        f'<body name="{n}" pos="0 0 0" gravcomp="1">'
        + finger.format(
            j=j,
            s=s,
            t=FINGER_TRAVEL,
            zc=TCP_OFFSET - 0.02,
            n=n,
            link=link,
            sy=s * (2 * py + 0.006),
            zl=zl,
            pad=pad,
            sp=s * py,
            zp=zp,
        )
        + "</body>"
        for n, j, s in (("left_finger", "finger_left", 1), ("right_finger", "finger_right", -1))
    )
    return (
        f'<body name="gripper" pos="{_fmt(GRIPPER_POS)}" quat="{_fmt(GRIPPER_QUAT)}" '
        'gravcomp="1">'
        '<inertial pos="0 0 0.04" mass="0.8" diaginertia="0.0012 0.001 0.0008"/>'
        '<geom name="palm" type="box" size="0.03 0.05 0.03" pos="0 0 0.03" material="gripper" '
        'group="1" contype="0" conaffinity="0" mass="0"/>'
        f'<site name="{TCP_SITE}" pos="0 0 {TCP_OFFSET}" size="0.005" group="4"/>'
        + fingers
        + "</body>"
    )


def arm_xml(base_pos=(0.0, 0.0, 0.0)) -> str:
    """The arm's <body> tree (base to bracelet + gripper + wrist camera) as an XML string."""
    parts = [
        f'<body name="base_link" pos="{_fmt(base_pos)}">',
        _inertial_xml(_BASE_INERTIAL),
        _link_capsule("base_link", (0, 0, 0.13), _LINK_RADII[0]),
    ]
    for i, (name, pos, quat, inertial) in enumerate(_LINKS):
        child_pos = _LINKS[i + 1][1] if i + 1 < len(_LINKS) else (0, 0, -0.055)
        lo, hi = JOINT_RANGES[i]
        limited = f' range="{lo:.6g} {hi:.6g}"' if JOINT_LIMITED[i] else ' limited="false"'
        parts += [
            f'<body name="{name}" pos="{_fmt(pos)}" quat="{_fmt(quat)}" gravcomp="1">',
            _inertial_xml(inertial),
            f'<joint name="{ARM_JOINTS[i]}" axis="0 0 1" armature="{ARMATURE[i]}"{limited}/>',
            _link_capsule(name, child_pos, _LINK_RADII[i + 1]),
        ]
    parts += [
        f'<camera name="{WRIST_CAMERA}" pos="0 -0.05639 -0.058475" quat="0 0 0 1" '
        'fovy="41.83792730009236"/>',
        '<geom name="wrist_camera_housing" type="box" size="0.02 0.012 0.011" '
        'pos="0 -0.05 -0.034" material="gripper" group="1" contype="0" conaffinity="0" '
        'mass="0"/>',
        gripper_xml(),
    ]
    parts += ["</body>"] * (len(_LINKS) + 1)
    return "".join(parts)


def actuator_xml() -> str:
    """Position actuators: 7 arm joints (Gen3 gains) + one gripper actuator (mean finger travel)."""
    rows = []
    for i, joint in enumerate(ARM_JOINTS):
        lo, hi = JOINT_RANGES[i]
        rows.append(
            f'<position name="{joint}" joint="{joint}" kp="{KP[i]}" kv="{KV[i]}" '
            f'forcerange="{-FORCE[i]} {FORCE[i]}" ctrlrange="{lo:.6g} {hi:.6g}"/>'
        )
    rows.append(
        f'<position name="gripper" tendon="finger_split" kp="{GRIPPER_KP}" kv="20" '
        f'forcerange="{-GRIPPER_FORCE} {GRIPPER_FORCE}" ctrlrange="0 {FINGER_TRAVEL}"/>'
    )
    return "<actuator>" + "".join(rows) + "</actuator>"


def coupling_xml() -> str:
    """The fixed tendon the gripper actuator drives and the equality that mirrors the fingers."""
    return (
        '<tendon><fixed name="finger_split"><joint joint="finger_left" coef="0.5"/>'
        '<joint joint="finger_right" coef="0.5"/></fixed></tendon>'
        '<equality><joint joint1="finger_left" joint2="finger_right" polycoef="0 1 0 0 0" '
        'solref="0.005 1" solimp="0.95 0.99 0.001"/></equality>'
    )


ROBOT_MATERIALS = (
    '<material name="arm" rgba="0.72 0.74 0.78 1"/>'
    '<material name="gripper" rgba="0.15 0.15 0.16 1"/>'
    '<material name="pad" rgba="0.35 0.35 0.37 1"/>'
)


def robot_only_xml(timestep: float = 0.005) -> str:
    """A model with just the arm on the floor (for kinematics tests and viewing)."""
    return (
        '<mujoco model="gen3_2f85_primitive"><compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{timestep}" integrator="implicitfast"/>'
        f"<asset>{ROBOT_MATERIALS}</asset>"
        f"<worldbody>{arm_xml()}</worldbody>{coupling_xml()}{actuator_xml()}</mujoco>"
    )


# --------------------------------------------------------------------------------------------
# Forward kinematics in JAX (the same chain as the MJCF above).


def quat_to_mat(q):
    """[..., 4] (w, x, y, z), any norm -> [..., 3, 3] rotation matrices."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _rot_z(angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    zero, one = jnp.zeros_like(angle), jnp.ones_like(angle)
    return jnp.stack(
        [jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])]
    )


_LINK_POS = np.array([link[1] for link in _LINKS], dtype=np.float32)  # [7, 3]
_LINK_ROT = np.asarray(quat_to_mat(jnp.array([link[2] for link in _LINKS], jnp.float32)))
_GRIPPER_ROT = np.asarray(quat_to_mat(jnp.array(GRIPPER_QUAT, jnp.float32)))


def fk_frames(q, base_pos=(0.0, 0.0, 0.0)):
    """Joint frames of the arm.

    q [7] -> joint origins [7, 3], joint axes [7, 3] (world), TCP pos [3], TCP rot [3, 3].
    """
    pos = jnp.asarray(base_pos, jnp.float32)
    rot = jnp.eye(3, dtype=jnp.float32)
    origins, axes = [], []
    for i in range(7):
        pos = pos + rot @ _LINK_POS[i]
        rot = rot @ _LINK_ROT[i]
        origins.append(pos)
        axes.append(rot[:, 2])
        rot = rot @ _rot_z(q[i])
    g_pos = pos + rot @ jnp.array(GRIPPER_POS, jnp.float32)
    g_rot = rot @ _GRIPPER_ROT
    tcp_pos = g_pos + g_rot[:, 2] * TCP_OFFSET
    return jnp.stack(origins), jnp.stack(axes), tcp_pos, g_rot


def fk(q, base_pos=(0.0, 0.0, 0.0)):
    """TCP pose of the arm. q [7] -> (pos [3], rot [3, 3]) in the world."""
    _, _, pos, rot = fk_frames(q, base_pos)
    return pos, rot


def tcp_jacobian(q, base_pos=(0.0, 0.0, 0.0)):
    """Geometric Jacobian of the TCP. q [7] -> J [6, 7] (rows: linear xyz, angular xyz)."""
    origins, axes, tcp_pos, _ = fk_frames(q, base_pos)
    lin = jnp.cross(axes, tcp_pos[None, :] - origins)  # [7, 3]
    return jnp.concatenate([lin.T, axes.T], axis=0)


def rotation_error(rot, target_rot):
    """Axis-angle vector [3] that rotates `rot` onto `target_rot` (world frame)."""
    r = target_rot @ rot.T
    # Rotation vector from the skew part; stable for angles well below pi, which DLS steps are.
    skew = jnp.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) * 0.5
    sin = jnp.linalg.norm(skew)
    cos = jnp.clip((jnp.trace(r) - 1.0) * 0.5, -1.0, 1.0)
    angle = jnp.arctan2(sin, cos)
    return jnp.where(sin > 1e-9, skew * (angle / jnp.maximum(sin, 1e-9)), skew)


def ik_step(
    q,
    target_pos,
    target_rot,
    damping=0.05,
    rot_weight=0.5,
    posture=None,
    posture_gain=0.05,
    max_dq=0.3,
    base_pos=(0.0, 0.0, 0.0),
):
    """One damped-least-squares step toward a TCP pose. q [7] -> q [7] (clamped to the ranges).

    dq = J^T (J J^T + damping^2 I)^-1 e with e = [position error, rot_weight * rotation error];
    a null-space pull toward `posture` [7] keeps the redundant elbow from drifting.
    """
    pos, rot = fk(q, base_pos)
    err = jnp.concatenate([target_pos - pos, rot_weight * rotation_error(rot, target_rot)])
    jac = (
        tcp_jacobian(q, base_pos)
        * jnp.array([1, 1, 1, rot_weight, rot_weight, rot_weight])[:, None]
    )
    jjt = jac @ jac.T + (damping**2) * jnp.eye(6)
    dq = jac.T @ jnp.linalg.solve(jjt, err)
    if posture is not None:
        pinv = jac.T @ jnp.linalg.solve(jjt, jnp.eye(6))
        null = jnp.eye(7) - pinv @ jac
        dq = dq + null @ (posture_gain * (jnp.asarray(posture) - q))
    dq = jnp.clip(dq, -max_dq, max_dq)
    return clamp_joints(q + dq)


def clamp_joints(q):
    """Clamp q [7] into JOINT_RANGES (continuous joints kept within +-pi of zero)."""
    return jnp.clip(q, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])


def ik_solve(q0, target_pos, target_rot, iters=50, **kw):
    """Run `iters` DLS steps from q0 [7]; returns q [7]. (Offline use; env.py runs a few steps.)"""
    q = jnp.asarray(q0, jnp.float32)
    for _ in range(iters):
        q = ik_step(q, target_pos, target_rot, **kw)
    return q
