"""Evaluation settings: named, seeded changes of the desk world that training never saw (issue 41,
GR-2's generalisation settings as sim analogues).

    env = make_env(EnvConfig(setting="unseen_background"))   # then reset/step as always

A setting is static (`EnvConfig.setting`, so changing it recompiles) and acts in three places:
- the desk it builds (`layouts`: a variant's fixture placement, desk size and colours replaced);
- the objects it adds (`distractors`: visual-only bodies on free desk spots);
- what every world draws at reset from its key (`looks`, lighting and camera ranges), so the
  same seed gives the same world.

`simple` changes nothing: its worlds, pixels included, are those the policy was trained in.

Distractors are mocap bodies whose geoms are rendered (group 1) but collide with nothing: no
task touches them and the physics (and its cost) is unchanged, but the arm can pass through one.
They stand on spots away from the fixtures, the blocks' table slots and the push lanes, chosen
per variant when the env is built (`distractor_spots`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.sim import scene


@dataclasses.dataclass(frozen=True)
class Look:
    """One appearance of the desk: colours (rgb in [0, 1]) and the desk's procedural texture."""

    name: str
    desk_rgb: tuple[float, float, float]
    desk_stripe: tuple[float, float, float]  # amplitude, cycles/m along x, along y
    desk_checker: tuple[float, float]  # amplitude, squares/m (no training variant has one)
    floor_rgb: tuple[float, float, float]
    background_rgb: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Setting:
    """A named world change. Ranges are (low, high) magnitudes drawn per world at reset."""

    name: str
    summary: str
    layouts: tuple[tuple[str, scene.Variant], ...] = ()  # (variant name, its replacement)
    looks: tuple[Look, ...] = ()  # one drawn per world; () = the variant's own
    distractors: int = 0  # visual-only objects on the desk
    light_tilt: tuple[float, float] = (0.0, 0.0)  # rad the light is turned from the default
    camera_shift: tuple[float, float] = (0.0, 0.0)  # m the static camera is moved
    camera_turn: tuple[float, float] = (0.0, 0.0)  # rad the static camera is turned
    # What the instructions call the objects in the red, blue and pink blocks' places (() =
    # "red block", ...): the evaluation instructions name them so (`eval_instructions`).
    object_names: tuple[str, ...] = ()
    # Training augmentation: the share of worlds that draw a random desk look (`random_look`;
    # never an evaluation look) and the chance each distractor is on the desk (else hidden).
    random_look_share: float = 0.0
    distractor_share: float = 1.0
    role: str = "eval"  # eval: a world to score a policy in; train: a data option

    def variant(self, name: str) -> scene.Variant:
        """The desk this setting builds for variant `name`."""
        return dict(self.layouts).get(name, scene.VARIANT_SPECS[name])


# Two tablecloths and rooms no training variant has (A-D's desks are tan, grey-blue, sage and
# brown with stripes at most 0.12 deep; colour jitter in training is +-15%).
UNSEEN_LOOKS = (
    Look(
        "teal_checker",
        desk_rgb=(0.12, 0.48, 0.50),
        desk_stripe=(0.0, 0.0, 0.0),
        desk_checker=(0.18, 12.0),
        floor_rgb=(0.55, 0.22, 0.20),
        background_rgb=(0.93, 0.86, 0.62),
    ),
    Look(
        "purple_plaid",
        desk_rgb=(0.45, 0.30, 0.58),
        desk_stripe=(0.22, 6.0, 6.0),
        desk_checker=(0.10, 20.0),
        floor_rgb=(0.18, 0.30, 0.18),
        background_rgb=(0.35, 0.40, 0.55),
    ),
)

# A desk no variant has: the drawer, cabinet, button and switch on other spots, a narrower desk,
# dark wood and a new top (A-D: drawer_y 0.28, -0.28, 0.20, -0.20; cabinet_y within +-0.05;
# desk half width 0.55). A drawer nearer the middle is out of the arm's reach once open (its
# handle comes back beside the robot's base: the expert failed every drawer task at y = 0.02).
UNSEEN_DESK = scene.Variant(
    "D_unseen",
    desk_rgba=(0.70, 0.70, 0.66, 1),
    desk_texture=(0.05, 0.0, 25.0),
    wood_rgba=(0.25, 0.16, 0.12, 1),
    drawer_y=-0.24,
    cabinet_y=-0.10,
    button_xy=(0.26, 0.34),
    switch_xy=(0.40, 0.44),
    block_size=scene.VARIANT_SPECS["D"].block_size,
    desk_half_y=0.50,
    floor_rgba=(0.45, 0.42, 0.38, 1),
)

# Objects of shapes, sizes and colours no variant has, in the blocks' places (boxes: MJX collides
# no cylinder with a box): a cube, a long bar and a flat slab (A-D's blocks are 6-8 cm long,
# 4-5 cm wide and high, red, blue and pink).
UNSEEN_OBJECTS = {
    "red": ("green cube", (0.05, 0.05, 0.05), (0.15, 0.65, 0.20, 1)),
    "blue": ("orange bar", (0.10, 0.035, 0.035), (0.95, 0.50, 0.08, 1)),
    "pink": ("cyan slab", (0.075, 0.06, 0.03), (0.10, 0.75, 0.85, 1)),
}


def _with_objects(v: scene.Variant) -> scene.Variant:
    return dataclasses.replace(
        v,
        name=f"{v.name}_objects",
        block_dims={c: dims for c, (_, dims, _) in UNSEEN_OBJECTS.items()},
        block_rgba={c: rgba for c, (_, _, rgba) in UNSEEN_OBJECTS.items()},
    )


SETTINGS: dict[str, Setting] = {}


def register(setting: Setting) -> Setting:
    SETTINGS[setting.name] = setting
    return setting


register(Setting("simple", "CALVIN's protocol on the world as trained"))
register(
    Setting(
        "distractor",
        "four extra objects (box, cylinder, sphere, capsule; random colours) on free desk spots",
        distractors=4,
    )
)
register(
    Setting(
        "unseen_background",
        "a tablecloth, floor and wall colour never in training (one of two per world)",
        looks=UNSEEN_LOOKS,
    )
)
register(
    Setting(
        "unseen_environment",
        "another desk (fixture placement, size, colours), the light turned 0.35-0.6 rad and the "
        "cameras moved 2-4 cm and turned 0.03-0.06 rad",
        layouts=(("D", UNSEEN_DESK),),
        light_tilt=(0.35, 0.6),
        camera_shift=(0.02, 0.04),
        camera_turn=(0.03, 0.06),
    )
)

register(
    Setting(
        "unseen_objects",
        "a green cube, an orange bar and a cyan slab in the blocks' places, named so by the "
        "evaluation instructions",
        layouts=tuple((v, _with_objects(scene.VARIANT_SPECS[v])) for v in scene.VARIANTS),
        object_names=tuple(UNSEEN_OBJECTS[c][0] for c in scene.BLOCKS),
    )
)
register(
    Setting(
        "augmented",
        "training data: about half the worlds draw a random desk, floor and wall look (stripes, "
        "never a checker or an evaluation colour) and each of four distractors stands on the "
        "desk with probability 0.5",
        distractors=4,
        random_look_share=0.5,
        distractor_share=0.5,
        role="train",
    )
)
EVAL_SETTINGS = tuple(n for n, s in SETTINGS.items() if s.role == "eval")


def get(name: str) -> Setting:
    """The registered setting `name`; a ValueError naming the known ones otherwise."""
    if name not in SETTINGS:
        raise ValueError(f"setting={name!r}; expected one of {', '.join(SETTINGS)}")
    return SETTINGS[name]


def eval_instructions(setting: Setting) -> dict[str, str]:
    """Task -> the held-out evaluation instruction in this setting: CALVIN's phrasing with each
    block named as the setting calls the object in its place."""
    from gr2jax.sim.instructions import EVAL_INSTRUCTION

    if not setting.object_names:
        return dict(EVAL_INSTRUCTION)
    out = {}
    for task, text in EVAL_INSTRUCTION.items():
        for colour, name in zip(scene.BLOCKS, setting.object_names, strict=True):
            text = text.replace(f"{colour} block", name)
        out[task] = text
    return out


def all_eval_instructions() -> list[str]:
    """Every setting's evaluation instructions that CALVIN's do not already hold (for the
    instruction-embedding table)."""
    from gr2jax.sim.instructions import EVAL_INSTRUCTION

    known = set(EVAL_INSTRUCTION.values())
    texts = [t for s in SETTINGS.values() for t in eval_instructions(s).values()]
    return [t for t in dict.fromkeys(texts) if t not in known]


# -- distractors ----------------------------------------------------------------------------
# (MJCF geom type, size) of each distractor, cycled when there are more than four.
_DISTRACTOR_SHAPES = (
    ("box", (0.025, 0.018, 0.03)),
    ("cylinder", (0.022, 0.035)),
    ("sphere", (0.028,)),
    ("capsule", (0.015, 0.02)),
)
_DISTRACTOR_RGB = np.array(
    [[0.95, 0.75, 0.10], [0.10, 0.65, 0.30], [0.95, 0.95, 0.95], [0.15, 0.15, 0.15],
     [0.55, 0.35, 0.85], [0.95, 0.50, 0.10]],
    np.float32,
)  # fmt: skip


def distractor_half_height(k: int) -> float:
    kind, size = _DISTRACTOR_SHAPES[k % len(_DISTRACTOR_SHAPES)]
    if kind == "sphere":
        return size[0]
    return sum(size) if kind == "capsule" else size[-1]  # box: z half size, cylinder: half length


def distractor_xml(count: int) -> str:
    """`count` mocap bodies, each with one rendered geom that collides with nothing."""
    rows = []
    for k in range(count):
        kind, size = _DISTRACTOR_SHAPES[k % len(_DISTRACTOR_SHAPES)]
        rows.append(
            f'<body name="distractor_{k}" mocap="true" pos="0 0 -1">'
            f'<geom name="distractor_{k}" type="{kind}" size="{scene._fmt(size)}" '
            'rgba="1 1 1 1" group="1" contype="0" conaffinity="0"/></body>'
        )
    return "".join(rows)


SPOTS = 8  # distractor spots per variant (fixed, so the variants stack)


def distractor_spots(v: scene.Variant) -> np.ndarray:
    """[SPOTS, 2] desk xy where a distractor may stand: on the desk, in front of the cabinet,
    and clear of the button, the switch, the blocks' table slots and their push lanes; spread
    evenly over the free grid."""
    xs = np.arange(0.25, 0.50, 0.06)
    ys = np.arange(-v.desk_half_y + 0.06, v.desk_half_y - 0.05, 0.06)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    keep = np.abs(grid[:, 1]) > 0.30  # the blocks' slots and push lanes span |y| < 0.3
    for fixture in (v.button_xy, v.switch_xy):
        keep &= np.linalg.norm(grid - np.asarray(fixture), axis=-1) > 0.09
    free = grid[keep]
    if len(free) < SPOTS:
        raise ValueError(f"variant {v.name}: {len(free)} free desk spots, {SPOTS} needed")
    return free[np.linspace(0, len(free) - 1, SPOTS).round().astype(int)].astype(np.float32)


# -- per-world draws at reset ---------------------------------------------------------------
def _turned(key, v, lo, hi):
    """v [3] turned by an angle in [lo, hi] about a random axis perpendicular to it."""
    k_axis, k_angle = jax.random.split(key)
    axis = jnp.cross(v, jax.random.normal(k_axis, (3,)))
    axis = axis / (jnp.linalg.norm(axis) + 1e-9)
    angle = jax.random.uniform(k_angle, (), minval=lo, maxval=hi)
    return v * jnp.cos(angle) + jnp.cross(axis, v) * jnp.sin(angle)  # axis is perpendicular to v


def _offsets(key, n, lo, hi):
    """[n, 3] vectors in random directions with lengths in [lo, hi]."""
    k_dir, k_len = jax.random.split(key)
    d = jax.random.normal(k_dir, (n, 3))
    d = d / (jnp.linalg.norm(d, axis=-1, keepdims=True) + 1e-9)
    return d * jax.random.uniform(k_len, (n, 1), minval=lo, maxval=hi)


@dataclasses.dataclass(frozen=True)
class Geoms:
    """The geom ids a setting's reset writes to (from the compiled model)."""

    desk: int
    floor: int
    distractors: tuple[int, ...]
    distractor_mocap: tuple[int, ...]
    static_camera: int  # the camera a setting moves (the wrist camera rides on the robot)


LOOK_FIELDS = ("desk_rgb", "desk_stripe", "desk_checker", "floor_rgb", "background_rgb")
HIDDEN_Z = -5.0  # a distractor left out stands here, under the floor plane (never seen)


def _with_look(rp, geoms: Geoms, base_albedo, look: dict):
    """rp with a look's colours (as gains on the model's, keeping rp's jitter) and textures."""
    gain = rp.rgb_gain
    for geom, field in ((geoms.desk, "desk_rgb"), (geoms.floor, "floor_rgb")):
        target = look[field] / jnp.maximum(base_albedo[geom], 1e-3)
        gain = gain.at[geom].set(gain[geom] * target)
    return rp._replace(
        rgb_gain=gain,
        texture=rp.texture.at[geoms.desk].set(look["desk_stripe"]),
        checker=rp.checker.at[geoms.desk].set(look["desk_checker"]),
        background_rgb=look["background_rgb"],
    )


def random_look(key, candidates: int = 8) -> dict:
    """A random desk look for training: colours uniform, a random stripe, no checker (the
    evaluation looks' pattern), and a desk colour more than 0.15 (in some channel) from every
    evaluation look's: the first of `candidates` draws that is (the last if none is)."""
    k_desk, k_amp, k_freq, k_floor, k_back = jax.random.split(key, 5)
    desks = jax.random.uniform(k_desk, (candidates, 3), minval=0.1, maxval=0.9)
    held_out = jnp.asarray([look.desk_rgb for look in UNSEEN_LOOKS], jnp.float32)
    far = jnp.abs(desks[:, None] - held_out[None]).max(-1).min(-1) > 0.15
    desk = desks[jnp.where(far.any(), jnp.argmax(far), candidates - 1)]
    return {
        "desk_rgb": desk,
        "desk_stripe": jnp.concatenate(
            [
                jax.random.uniform(k_amp, (1,), maxval=0.2),
                jax.random.uniform(k_freq, (2,), maxval=25.0),
            ]
        ),
        "desk_checker": jnp.zeros(2, jnp.float32),
        "floor_rgb": jax.random.uniform(k_floor, (3,), minval=0.1, maxval=0.8),
        "background_rgb": jax.random.uniform(k_back, (3,), minval=0.3, maxval=0.95),
    }


def apply_at_reset(setting: Setting, geoms: Geoms, key, variant, rp, base_albedo, spots):
    """RenderParams rp and mocap (pos [M, 3], quat [M, 4]) for one world of `setting`.

    variant: the world's variant index (traced); base_albedo [G, 3]: its model colours (the
    gains are relative to them); spots [V, S, 2]: distractor_spots per variant.
    """
    k_look, k_light, k_pos, k_rot, k_spot, k_col, k_yaw, k_rand, k_on = jax.random.split(key, 9)
    if setting.looks:
        looks = setting.looks
        pick = jax.random.randint(k_look, (), 0, len(looks))

        def table(field):
            return jnp.asarray([getattr(look, field) for look in looks], jnp.float32)[pick]

        look = {f: table(f) for f in LOOK_FIELDS}
        rp = _with_look(rp, geoms, base_albedo, look)
    if setting.random_look_share > 0:
        k_draw, k_use = jax.random.split(k_rand)
        drawn = _with_look(rp, geoms, base_albedo, random_look(k_draw))
        use = jax.random.uniform(k_use) < setting.random_look_share
        rp = jax.tree.map(lambda a, b: jnp.where(use, a, b), drawn, rp)
    if max(setting.light_tilt) > 0:
        light = _turned(k_light, rp.light_dir, *setting.light_tilt)
        light = light.at[2].set(-jnp.maximum(jnp.abs(light[2]), 0.3))  # still from above
        rp = rp._replace(light_dir=light / jnp.linalg.norm(light))
    cam = geoms.static_camera
    if max(setting.camera_shift) > 0:
        shift = _offsets(k_pos, 1, *setting.camera_shift)[0]
        rp = rp._replace(cam_pos_offset=rp.cam_pos_offset.at[cam].add(shift))
    if max(setting.camera_turn) > 0:
        turn = _offsets(k_rot, 1, *setting.camera_turn)[0]
        rp = rp._replace(cam_rot_offset=rp.cam_rot_offset.at[cam].add(turn))
    n = setting.distractors
    if not n:
        return rp, None
    here = spots[variant]  # [S, 2]
    order = jax.random.permutation(k_spot, here.shape[0])[:n]
    half_z = jnp.asarray([distractor_half_height(k) for k in range(n)], jnp.float32)
    pos = jnp.concatenate([here[order], half_z[:, None]], -1)
    present = jax.random.uniform(k_on, (n,)) < setting.distractor_share
    pos = jnp.where(present[:, None], pos, jnp.array([0.0, 0.0, HIDDEN_Z]))
    yaw = jax.random.uniform(k_yaw, (n,), maxval=2 * jnp.pi)
    # Capsules and cylinders stand upright: MJCF's local z is their axis, so a yaw about z.
    quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(n), jnp.zeros(n), jnp.sin(yaw / 2)], -1)
    colours = jnp.asarray(_DISTRACTOR_RGB)[
        jax.random.choice(k_col, len(_DISTRACTOR_RGB), (n,), replace=False)
    ]
    ids = jnp.asarray(geoms.distractors)
    rp = rp._replace(rgb_gain=rp.rgb_gain.at[ids].set(rp.rgb_gain[ids] * colours))
    return rp, (pos, quat)
