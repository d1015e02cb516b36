"""The CALVIN-style desk around our Gen3, as one parametric scene description with variants A-D.

World frame: the desk top is the plane z = 0, the robot base stands at the origin on a pedestal
and faces +x. "Left"/"right" are the robot's: left = +y. CALVIN's x axis (to the right as seen
by its camera) is therefore our -y: push_*_right means the block's y shrank (see tasks.py).

Fixtures (all boxes, because MJX has no cylinder-box collision):
- desk top: x in [0.20, 0.75], y in [-0.55, 0.55].
- drawer: a tray under the desk top that slides toward the robot (joint axis -x, 0..0.24 m),
  handle bar on its front panel. scene_obs[1] = its travel (0.22 = "open").
- sliding cabinet ("slider"): a shelf at z = 0.11 at the back of the desk with a door in front
  that slides along +y (0..0.30 m; CALVIN's door travels 0..0.56, our shelf is narrower, and
  only "left" = 0.28 and "right" = 0 are ever laid out). Door at 0 covers the right shelf spot.
- button on the desk (slide joint, pressed = positive travel, spring back), wired to a green LED;
  switch (hinge lever, 0..0.6 rad, friction holds it), wired to a yellow lightbulb on the cabinet.
  The env (env.py) owns the wiring; the renderer colours LED and bulb from the env state.
- red, blue and pink blocks: free boxes; sizes per variant as CALVIN (small/middle/big).

Variants A-D share every body and geom (same topology, same ids) and differ only in numbers:
desk colour and stripe texture, the positions of drawer, cabinet, button and switch, and block
sizes. env.py stacks the model fields that differ and picks them per world, so one batch can mix
variants.

Physics choices (sim.md measured levers; what they trade):
- No geom collides by contype/conaffinity (all 0). Explicit <pair>s list the 28 pairs that
  matter: blocks vs desk top, shelf, drawer bottom and each other; finger pads vs blocks, drawer
  handle, door handle, button cap, switch lever and desk top. The arm links, palm, drawer and
  cabinet walls and the door panel collide with nothing: a block can pass through a drawer wall
  or the door, and the palm through a block. That buys 5-10x world-steps/s on CPU; the scripted
  experts and the task workspace keep the robot out of those cases. `wall_contacts=True`
  (EnvConfig.wall_contacts) adds the blocks vs drawer front/side walls and door pairs, for
  learned policies that might push a block through them; the experts' measured success and
  the 1000-sequence figures were made without it.
- max_contact_points 32 caps the contact rows the solver sees (the deepest are kept); 28 box-box
  pairs emit 112 candidates, and a busy moment (a stack in the gripper) needs ~20.
- Newton solver, 6 iterations, 8 line-search iterations, implicitfast, eulerdamp off: stable at
  this step with pyramidal cones; CG went to NaN in sim.md's tests.
- timestep = 1 / (control_hz * substeps): 1/210 s by default, 7 substeps per 30 Hz control step,
  so the control rate is exactly CALVIN's while physics stays near sim.md's 5 ms (cost per step
  barely depends on dt).
- One <material> per colour (mjx.ray needs a material table); renderer colours come from
  `geom_rgba` / material rgba in the compiled model.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from gr2jax.sim import robot

VARIANTS: tuple[str, ...] = ("A", "B", "C", "D")
BLOCKS: tuple[str, ...] = ("red", "blue", "pink")
BLOCK_RGBA = {
    "red": (0.85, 0.12, 0.1, 1),
    "blue": (0.12, 0.3, 0.85, 1),
    "pink": (0.95, 0.45, 0.7, 1),
}
# Full block dimensions (x long, y, z), metres; the short side fits the 85 mm gripper.
BLOCK_DIMS = {
    "small": (0.06, 0.04, 0.04),
    "middle": (0.07, 0.045, 0.045),
    "big": (0.08, 0.05, 0.05),
}

DESK_X = (0.20, 0.75)
DESK_HALF_Y = 0.55
DESK_THICK = 0.04
DRAWER_TRAVEL = 0.24
DRAWER_DEPTH = 0.26  # tray length along x
DRAWER_BOTTOM_Z = -0.12  # world z of the tray floor's top face
SLIDER_TRAVEL = 0.30
SHELF_Z = 0.11  # top face of the cabinet shelf
CABINET_X = 0.62
SHELF_SPOT_Y = 0.16  # slider_left at +0.16, slider_right at -0.16 (cabinet frame)
BUTTON_TRAVEL = 0.012
SWITCH_RANGE = 0.6
TABLE_SLOTS = np.array([[0.42, -0.10], [0.42, 0.12]])  # [2, 2] xy: red first, then blue, pink


@dataclasses.dataclass(frozen=True)
class Variant:
    """Numbers of one desk variant (positions in metres, world frame)."""

    name: str
    desk_rgba: tuple[float, float, float, float]
    desk_texture: tuple[float, float, float]  # stripe (amplitude, cycles/m along x, along y)
    wood_rgba: tuple[float, float, float, float]  # cabinet, drawer
    drawer_y: float
    cabinet_y: float
    button_xy: tuple[float, float]
    switch_xy: tuple[float, float]
    block_size: dict  # colour -> "small" | "middle" | "big"
    desk_half_y: float = DESK_HALF_Y  # the desk top's half width (A-D: 0.55)
    floor_rgba: tuple[float, float, float, float] = (0.32, 0.32, 0.34, 1)
    # Other objects in the blocks' places (settings.py's unseen objects): per colour slot, full
    # dimensions (x, y, z; boxes, the one shape MJX collides with the desk) and rgba.
    block_dims: dict | None = None  # colour -> (x, y, z); None: BLOCK_DIMS[block_size[c]]
    block_rgba: dict | None = None  # colour -> rgba; None: BLOCK_RGBA

    def block_full_dims(self, colour: str) -> tuple[float, float, float]:
        dims = self.block_dims or {}
        return dims.get(colour, BLOCK_DIMS[self.block_size[colour]])


VARIANT_SPECS: dict[str, Variant] = {
    "A": Variant(
        "A",
        (0.78, 0.62, 0.45, 1),
        (0.10, 14.0, 0.0),
        (0.55, 0.38, 0.24, 1),
        0.28,
        0.0,
        (0.30, -0.30),
        (0.50, -0.42),
        {"pink": "small", "blue": "big", "red": "middle"},
    ),
    "B": Variant(
        "B",
        (0.58, 0.62, 0.68, 1),
        (0.0, 0.0, 0.0),
        (0.85, 0.85, 0.82, 1),
        -0.28,
        0.0,
        (0.30, 0.30),
        (0.50, 0.42),
        {"red": "small", "blue": "big", "pink": "middle"},
    ),
    "C": Variant(
        "C",
        (0.55, 0.66, 0.52, 1),
        (0.06, 0.0, 18.0),
        (0.35, 0.36, 0.40, 1),
        0.20,
        -0.05,
        (0.28, -0.24),
        (0.50, 0.42),
        {"blue": "small", "red": "big", "pink": "middle"},
    ),
    "D": Variant(
        "D",
        (0.50, 0.37, 0.26, 1),
        (0.12, 9.0, 3.0),
        (0.80, 0.72, 0.60, 1),
        -0.20,
        0.05,
        (0.30, 0.25),
        (0.50, -0.42),
        {"red": "middle", "blue": "small", "pink": "big"},
    ),
}

STATIC_CAMERA = {"pos": (0.50, -0.92, 0.78), "lookat": (0.42, 0.0, 0.0), "fovy": 45.0}

# Geom categories for contact rules (tasks.py): what a block is touching.
CAT_TABLE, CAT_SHELF, CAT_DRAWER, CAT_ROBOT, CAT_RED, CAT_BLUE, CAT_PINK, CAT_OTHER = range(8)
N_CATEGORIES = 8
CATEGORY_NAMES = ("table", "shelf", "drawer", "robot", "red", "blue", "pink", "other")

_PAD_GEOMS = ("left_finger_pad", "right_finger_pad")
_FIXTURE_TOUCH = ("drawer_handle", "door_handle", "button_cap", "switch_lever", "desk_top")


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _box(name, pos, half, material, extra=""):
    return (
        f'<geom name="{name}" type="box" pos="{_fmt(pos)}" size="{_fmt(half)}" '
        f'material="{material}" group="1" contype="0" conaffinity="0" {extra}/>'
    )


def look_at_xyaxes(pos, target, up=(0.0, 0.0, 1.0)) -> tuple[float, ...]:
    """MuJoCo camera `xyaxes` that look from pos [3] at target [3] (cameras look along -z)."""
    z = np.asarray(pos, float) - np.asarray(target, float)
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return tuple(np.concatenate([x, y]))


def _materials(v: Variant) -> str:
    mats = {
        "desk": v.desk_rgba,
        "wood": v.wood_rgba,
        "metal": (0.6, 0.6, 0.62, 1),
        "handle": (0.2, 0.2, 0.22, 1),
        "floor": v.floor_rgba,
        "button": (0.9, 0.9, 0.9, 1),
        "switch": (0.25, 0.25, 0.28, 1),
        "led": (0.05, 0.25, 0.05, 1),
        "bulb": (0.35, 0.33, 0.2, 1),
        **{f"{c}_block": (v.block_rgba or BLOCK_RGBA)[c] for c in BLOCKS},
    }
    return robot.ROBOT_MATERIALS + "".join(
        f'<material name="{k}" rgba="{_fmt(r)}"/>' for k, r in mats.items()
    )


def _desk_xml(v: Variant) -> str:
    cx, hx = (DESK_X[0] + DESK_X[1]) / 2, (DESK_X[1] - DESK_X[0]) / 2
    return (
        '<geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.75" material="floor" '
        'group="1" contype="0" conaffinity="0"/>'
        + _box("desk_top", (cx, 0, -DESK_THICK / 2), (hx, v.desk_half_y, DESK_THICK / 2), "desk")
        + _box("desk_body", (cx + 0.02, 0, -0.40), (hx - 0.02, v.desk_half_y - 0.02, 0.35), "wood")
        + _box("pedestal", (0, 0, -0.375), (0.09, 0.09, 0.375), "metal")
    )


def _drawer_xml(v: Variant) -> str:
    # Body frame: x = 0 at the front face of the closed drawer, z = 0 under the desk top.
    floor_half = 0.005
    floor_z = DRAWER_BOTTOM_Z + DESK_THICK - floor_half
    return (
        f'<body name="drawer" pos="{DESK_X[0]} {v.drawer_y} {-DESK_THICK}">'
        '<inertial pos="0.13 0 -0.06" mass="1.0" diaginertia="0.01 0.01 0.01"/>'
        f'<joint name="drawer_joint" type="slide" axis="-1 0 0" range="0 {DRAWER_TRAVEL}" '
        'damping="20" frictionloss="2" armature="0.1"/>'
        + _box(
            "drawer_bottom",
            (DRAWER_DEPTH / 2, 0, floor_z),
            (DRAWER_DEPTH / 2, 0.11, floor_half),
            "wood",
            'mass="0"',
        )
        + _box("drawer_front", (0.0, 0, -0.055), (0.01, 0.13, 0.05), "wood", 'mass="0"')
        + _box(
            "drawer_side_l",
            (DRAWER_DEPTH / 2, 0.105, -0.06),
            (DRAWER_DEPTH / 2, 0.005, 0.03),
            "wood",
            'mass="0"',
        )
        + _box(
            "drawer_side_r",
            (DRAWER_DEPTH / 2, -0.105, -0.06),
            (DRAWER_DEPTH / 2, 0.005, 0.03),
            "wood",
            'mass="0"',
        )
        + _box("drawer_handle", (-0.035, 0, -0.055), (0.008, 0.05, 0.008), "handle", 'mass="0"')
        + "</body>"
    )


def _cabinet_xml(v: Variant) -> str:
    door_half = (0.008, SLIDER_TRAVEL / 2 + 0.01, 0.09)
    return (
        f'<body name="cabinet" pos="{CABINET_X} {v.cabinet_y} 0">'
        + _box("shelf", (0, 0, SHELF_Z - 0.01), (0.08, 0.32, 0.01), "wood")
        # Low side supports (no tall panels: the static camera looks into the shelf from the side).
        + _box("cabinet_side_l", (0, 0.33, SHELF_Z / 2), (0.08, 0.01, SHELF_Z / 2), "wood")
        + _box("cabinet_side_r", (0, -0.33, SHELF_Z / 2), (0.08, 0.01, SHELF_Z / 2), "wood")
        + '<geom name="bulb_post" type="capsule" fromto="0 -0.33 0.11 0 -0.33 0.33" size="0.008" '
        'material="metal" group="1" contype="0" conaffinity="0"/>'
        + _box(
            "cabinet_base", (0, 0, (SHELF_Z - 0.02) / 2), (0.07, 0.31, (SHELF_Z - 0.02) / 2), "wood"
        )
        + '<geom name="bulb" type="sphere" pos="0 -0.33 0.36" size="0.03" material="bulb" '
        'group="1" contype="0" conaffinity="0"/>' + '<body name="slider" pos="-0.095 0 0">'
        '<inertial pos="0 -0.16 0.2" mass="0.8" diaginertia="0.01 0.01 0.01"/>'
        f'<joint name="slider_joint" type="slide" axis="0 1 0" range="0 {SLIDER_TRAVEL}" '
        'damping="15" frictionloss="2" armature="0.1"/>'
        + _box(
            "door",
            (0, -door_half[1] + 0.005, SHELF_Z + door_half[2] + 0.005),
            door_half,
            "wood",
            'mass="0"',
        )
        + _box(
            "door_handle",
            (-0.035, -0.08, SHELF_Z + 0.13),
            (0.008, 0.012, 0.04),
            "handle",
            'mass="0"',
        )
        + _box(
            "door_handle_post",
            (-0.018, -0.08, SHELF_Z + 0.13),
            (0.01, 0.006, 0.006),
            "handle",
            'mass="0"',
        )
        + "</body></body>"
    )


def _button_xml(v: Variant) -> str:
    bx, by = v.button_xy
    return (
        f'<body name="button_base" pos="{bx} {by} 0">'
        + _box("button_housing", (0, 0, 0.01), (0.03, 0.03, 0.01), "switch")
        + '<geom name="led" type="sphere" pos="0 0.055 0.012" size="0.014" material="led" '
        'group="1" contype="0" conaffinity="0"/>' + '<body name="button" pos="0 0 0.02">'
        '<inertial pos="0 0 0.008" mass="0.02" diaginertia="1e-5 1e-5 1e-5"/>'
        f'<joint name="button_joint" type="slide" axis="0 0 -1" range="0 {BUTTON_TRAVEL}" '
        'stiffness="300" damping="3" armature="0.01"/>'
        + _box("button_cap", (0, 0, 0.008), (0.018, 0.018, 0.008), "button", 'mass="0"')
        + "</body></body>"
    )


def _switch_xml(v: Variant) -> str:
    sx, sy = v.switch_xy
    return (
        f'<body name="switch_base" pos="{sx} {sy} 0">'
        + _box("switch_housing", (0, 0, 0.015), (0.03, 0.02, 0.015), "switch")
        + '<body name="switch" pos="0 0 0.03">'
        '<inertial pos="0 0 0.05" mass="0.02" diaginertia="2e-5 2e-5 1e-6"/>'
        f'<joint name="switch_joint" type="hinge" axis="1 0 0" range="0 {SWITCH_RANGE}" '
        'damping="0.2" frictionloss="0.06" armature="0.002"/>'
        + _box("switch_lever", (0, 0, 0.05), (0.008, 0.008, 0.05), "button", 'mass="0"')
        + "</body></body>"
    )


def _blocks_xml(v: Variant) -> str:
    rows = []
    for i, c in enumerate(BLOCKS):
        half = np.asarray(v.block_full_dims(c)) / 2
        slot = TABLE_SLOTS[min(i, 1)]
        rows.append(
            f'<body name="{c}_block" pos="{slot[0]} {slot[1] + 0.2 * (i == 2)} {half[2]}">'
            f'<freejoint name="{c}_block_joint"/>'
            + _box(
                f"{c}_block", (0, 0, 0), half, f"{c}_block", 'density="600" friction="1 0.01 0.001"'
            )
            + "</body>"
        )
    return "".join(rows)


# Walls a block can be pushed through unless `wall_contacts` pairs them with the blocks.
WALL_GEOMS = ("drawer_front", "drawer_side_l", "drawer_side_r", "door")


def _pairs_xml(wall_contacts: bool = False) -> str:
    fixtures_for_blocks = ("desk_top", "shelf", "drawer_bottom")
    fixtures_for_blocks += WALL_GEOMS if wall_contacts else ()
    pairs = [(f"{c}_block", f) for c in BLOCKS for f in fixtures_for_blocks]
    pairs += [(f"{a}_block", f"{b}_block") for i, a in enumerate(BLOCKS) for b in BLOCKS[i + 1 :]]
    pairs += [(p, f"{c}_block") for p in _PAD_GEOMS for c in BLOCKS]
    pairs += [(p, f) for p in _PAD_GEOMS for f in _FIXTURE_TOUCH]
    return (
        "<contact>"
        + "".join(f'<pair geom1="{a}" geom2="{b}" condim="3"/>' for a, b in pairs)
        + "</contact>"
    )


def contact_pairs(wall_contacts: bool = False) -> tuple[tuple[str, str], ...]:
    """The explicit collision pairs, as (geom1, geom2) names."""
    import re

    return tuple(re.findall(r'geom1="([^"]+)" geom2="([^"]+)"', _pairs_xml(wall_contacts)))


def variant_spec(variant: str | Variant) -> Variant:
    """A variant's numbers: by name (A-D), or a Variant itself (an evaluation setting's desk)."""
    if isinstance(variant, Variant):
        return variant
    if variant not in VARIANT_SPECS:
        raise KeyError(f"unknown variant {variant!r}; expected one of {VARIANTS}")
    return VARIANT_SPECS[variant]


def scene_xml(
    variant: str | Variant = "D",
    timestep: float = 1 / 210,
    solver_iterations: int = 6,
    max_contact_points: int = 32,
    wall_contacts: bool = False,
    extra_bodies: str = "",
) -> str:
    """The full MJCF (robot + desk) of one variant as a string. wall_contacts: the blocks also
    collide with the drawer's front and side walls and the sliding door (`WALL_GEOMS`; 12 more
    box-box pairs, off by default: module docstring). extra_bodies: MJCF bodies appended to the
    worldbody after every desk body (settings.py's distractors), so the desk's ids are kept."""
    v = variant_spec(variant)
    cam = STATIC_CAMERA
    return (
        f'<mujoco model="gr2jax_desk_{v.name}">'
        '<compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{timestep:.9g}" integrator="implicitfast" solver="Newton" '
        f'iterations="{solver_iterations}" ls_iterations="8"><flag eulerdamp="disable"/></option>'
        f'<custom><numeric name="max_contact_points" data="{max_contact_points}"/></custom>'
        '<visual><global offwidth="640" offheight="480"/></visual>'
        f"<asset>{_materials(v)}</asset>"
        "<worldbody>"
        '<light name="sun" pos="0.4 -0.3 2.0" dir="-0.2 0.15 -1" directional="true"/>'
        f'<camera name="static" pos="{_fmt(cam["pos"])}" '
        f'xyaxes="{_fmt(look_at_xyaxes(cam["pos"], cam["lookat"]))}" fovy="{cam["fovy"]}"/>'
        + robot.arm_xml()
        + _desk_xml(v)
        + _drawer_xml(v)
        + _cabinet_xml(v)
        + _button_xml(v)
        + _switch_xml(v)
        + _blocks_xml(v)
        + extra_bodies
        + "</worldbody>"
        + robot.coupling_xml()
        + _pairs_xml(wall_contacts)
        + robot.actuator_xml()
        + "</mujoco>"
    )


def build_model(variant: str | Variant = "D", **kw) -> mujoco.MjModel:
    """Compile one variant with MuJoCo. Raises KeyError naming the valid variants."""
    return mujoco.MjModel.from_xml_string(scene_xml(variant_spec(variant), **kw))


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """Static indices into a compiled desk model (identical for all variants)."""

    arm_qpos: np.ndarray  # [7]
    arm_dof: np.ndarray  # [7]
    finger_qpos: np.ndarray  # [2]
    fixture_qpos: np.ndarray  # [4] slider, drawer, button, switch (scene_obs order)
    fixture_dof: np.ndarray  # [4]
    block_qpos: np.ndarray  # [3] start of each block's free joint (7 values: xyz, quat wxyz)
    block_dof: np.ndarray  # [3] start of each block's 6 dofs
    block_geom: np.ndarray  # [3]
    block_body: np.ndarray  # [3]
    geom_category: np.ndarray  # [ngeom] CAT_* of each geom (what a block would be touching)
    led_geom: int
    bulb_geom: int
    desk_geom: int
    tcp_site: int
    static_camera: int
    wrist_camera: int
    arm_actuators: np.ndarray  # [7]
    gripper_actuator: int
    robot_bodies: np.ndarray  # bodies of the arm and gripper


def scene_index(m: mujoco.MjModel) -> SceneIndex:
    """Look up every index the env, renderer and task checks need, by name."""

    def jid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

    def gid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    def bid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)

    arm = [jid(j) for j in robot.ARM_JOINTS]
    fixtures = [jid(f"{n}_joint") for n in ("slider", "drawer", "button", "switch")]
    blocks = [jid(f"{c}_block_joint") for c in BLOCKS]
    robot_root = bid("base_link")
    robot_bodies = np.array([b for b in range(m.nbody) if _has_ancestor(m, b, robot_root)])
    category = np.full(m.ngeom, CAT_OTHER, np.int32)
    category[np.isin(m.geom_bodyid, robot_bodies)] = CAT_ROBOT
    category[gid("desk_top")] = CAT_TABLE
    category[gid("shelf")] = CAT_SHELF
    category[gid("drawer_bottom")] = CAT_DRAWER
    for i, c in enumerate(BLOCKS):
        category[gid(f"{c}_block")] = CAT_RED + i
    return SceneIndex(
        arm_qpos=m.jnt_qposadr[arm].copy(),
        arm_dof=m.jnt_dofadr[arm].copy(),
        finger_qpos=m.jnt_qposadr[[jid(j) for j in robot.FINGER_JOINTS]].copy(),
        fixture_qpos=m.jnt_qposadr[fixtures].copy(),
        fixture_dof=m.jnt_dofadr[fixtures].copy(),
        block_qpos=m.jnt_qposadr[blocks].copy(),
        block_dof=m.jnt_dofadr[blocks].copy(),
        block_geom=np.array([gid(f"{c}_block") for c in BLOCKS]),
        block_body=np.array([bid(f"{c}_block") for c in BLOCKS]),
        geom_category=category,
        led_geom=gid("led"),
        bulb_geom=gid("bulb"),
        desk_geom=gid("desk_top"),
        tcp_site=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, robot.TCP_SITE),
        static_camera=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "static"),
        wrist_camera=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, robot.WRIST_CAMERA),
        arm_actuators=np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, j) for j in robot.ARM_JOINTS]
        ),
        gripper_actuator=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper"),
        robot_bodies=robot_bodies,
    )


def _has_ancestor(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = m.body_parentid[body]
    return False


def block_half_sizes(variant: str | Variant) -> np.ndarray:
    """[3, 3] half sizes of the red, blue, pink blocks in a variant."""
    v = variant_spec(variant)
    return np.array([np.asarray(v.block_full_dims(c)) / 2 for c in BLOCKS])


def geom_textures(m: mujoco.MjModel, variant: str | Variant) -> np.ndarray:
    """[ngeom, 3] stripe texture per geom (amplitude, cycles/m along local x, y); desk only."""
    tex = np.zeros((m.ngeom, 3), np.float32)
    tex[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "desk_top")] = variant_spec(
        variant
    ).desk_texture
    return tex
