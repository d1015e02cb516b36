"""Scripted experts for the 34 CALVIN tasks: batched JAX waypoint machines over the true state.

    es = expert_init(env, env_state, task_id)                 # at the start of a subtask
    action, es = expert_act(env, env_state, es, task_id)      # one world; vmap over worlds
    expert_done(es)                                           # the script has run out
    ok = run_chain(env, key, spec, task_ids)                  # [L] bool, CALVIN chain protocol

Each expert emits the same 7-d relative actions a policy does (xyz * 0.02 m, euler * 0.05 rad
added to the previous TCP *target*, gripper > 0 opens). It reads the true scene (block poses,
handle / button / lever positions, contacts) from the EnvState, never from images.

Design. Every task is a plan of up to P waypoints (TCP target position, yaw, gripper command,
speed, dwell, tolerance). A task family (lax.switch on FAMILY[task_id]) builds the plan; a
generic follower servoes the target toward the current waypoint with speed-limited actions and
advances when the target has arrived, the measured TCP is within the waypoint's tolerance (or
has stopped moving) and the dwell (steps spent in the phase) has passed, or after a timeout.
Yaw is servoed the way round that keeps wrist joint 7 inside its +-2 pi clamp.

Chains. CALVIN does not reset the robot between subtasks, so every plan starts with PRELUDE
shared phases (_prelude) that undo what the previous subtask left: open the gripper (kept closed
for the place / stack families, which start holding a block); back out from under the desk
edge; rise until the pads clear every nearby block (a place ends with open fingers around the
block it just let go: closing them there picks it up again); set down a block that still hangs in
the gripper (unstack_block succeeds the moment the top block is lifted); travel to above the
task's first waypoint, around the door handle if the straight path passes it (the handle is the
one fixture the pads hit at travel heights). The first N_FROZEN prelude phases are fixed at
expert_init; the travel phases and the task's own waypoints are re-planned every step while the
prelude runs and frozen when it ends (so a block dropped by the prelude is picked up where it
fell). Grasp yaws are the block yaw + k pi nearest the current wrist yaw.

Frames: the TCP points down with roll = pi, pitch = 0; at yaw = pi/2 (the ready pose) the
fingers open along world x. The fingers close along a block's short (local y) axis when the TCP
yaw equals the block yaw modulo pi. CALVIN's x is our -y: push_*_right shrinks the block's y,
rotate_*_right is a negative yaw; the switch lever tips toward -y when turned on.

Strategies (what a demonstration looks like):
- rotate: grasp the block on the table, turn 45 degrees, lift it 12 mm, turn on to 100 degrees,
  lower it to 6 mm and let go, rise. The turn passes the 60 degrees the rule needs only in the
  air and the rule needs the block resting on something, so the success fires when it lands,
  with the pads off it: a following push_into_drawer needs the block untouched at its start.
- push: grasp the block at mid-height, slide it 0.085 m along y on the table, lift it 12 mm,
  carry it on to 0.13 m, lower to 6 mm and let go, rise (same reason; the block keeps its table
  contact at start and end, which is what the push rule checks).
- move_slider: closed fingers beside the door handle, push it 0.26 m along y.
- open / close_drawer: open fingers straddling the handle bar (under the desk edge), pull with
  the inner face of the far pad / push with the inner face of the near pad.
- lift_*: grasp at mid-height (pads clear of the support), lift 0.12 m.
- place_in_slider / place_in_drawer / stack_block: carry the held block over the free shelf
  spot / the drawer's exposed floor / the nearest table block, lower, release, rise.
- unstack_block: grasp the top block, lift, carry it to a free table spot, release.
- turn_on/off_led: closed fingers press the button cap 10 mm.
- turn_on/off_lightbulb: closed fingers push the lever top to about 0.5 rad / 0.05 rad.
- push_into_drawer: pick the table block up and drop it into the open drawer (the rule only
  checks that the robot touches it neither at the start nor at the end).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from gr2jax.angles import wrap_pi
from gr2jax.sim import env as sim_env
from gr2jax.sim import scene, tasks
from gr2jax.sim.task_catalog import TASK_NAMES

# ------------------------------------------------------------------------------------------
# Task -> family / parameters (static tables).

FAMILIES: tuple[str, ...] = (
    "rotate",
    "push",
    "slider",
    "drawer",
    "lift_table",
    "lift_slider",
    "lift_drawer",
    "place_slider",
    "place_drawer",
    "stack",
    "unstack",
    "lightbulb",
    "led",
    "push_into_drawer",
)
_HOLDING_FAMILIES = ("place_slider", "place_drawer", "stack")


def _task_family(name: str) -> tuple[int, int, float]:
    """(family index, block index or -1, sign) of a task name."""
    parts = name.split("_")
    block = scene.BLOCKS.index(parts[1]) if parts[1] in scene.BLOCKS else -1
    if name == "push_into_drawer":
        fam, sign = "push_into_drawer", 0.0
    elif name.startswith("rotate_"):
        fam, sign = "rotate", 1.0 if parts[-1] == "left" else -1.0
    elif name.startswith("push_"):
        fam, sign = "push", 1.0 if parts[-1] == "left" else -1.0  # left = +y
    elif name.startswith("move_slider_"):
        fam, sign = "slider", 1.0 if parts[-1] == "left" else -1.0
    elif name in ("open_drawer", "close_drawer"):
        fam, sign = "drawer", 1.0 if name == "open_drawer" else -1.0
    elif name.startswith("lift_"):
        fam, sign = "lift_" + parts[-1], 0.0
    elif name == "place_in_slider":
        fam, sign = "place_slider", 0.0
    elif name == "place_in_drawer":
        fam, sign = "place_drawer", 0.0
    elif name == "stack_block":
        fam, sign = "stack", 0.0
    elif name == "unstack_block":
        fam, sign = "unstack", 0.0
    elif name.endswith("lightbulb"):
        fam, sign = "lightbulb", 1.0 if name.startswith("turn_on") else -1.0
    elif name.endswith("led"):
        fam, sign = "led", 1.0 if name.startswith("turn_on") else -1.0
    else:
        raise KeyError(name)
    return FAMILIES.index(fam), block, sign


_TABLE = np.array([_task_family(n) for n in TASK_NAMES], np.float64)
TASK_FAMILY = _TABLE[:, 0].astype(np.int32)  # [34]
TASK_BLOCK = _TABLE[:, 1].astype(np.int32)  # [34] block index, -1 when the task names none
TASK_SIGN = _TABLE[:, 2].astype(np.float32)  # [34]
_HOLDING = np.array([FAMILIES[f] in _HOLDING_FAMILIES for f in TASK_FAMILY])
_NON_ROBOT = np.arange(scene.N_CATEGORIES) != scene.CAT_ROBOT

# ------------------------------------------------------------------------------------------
# Plan geometry (metres, radians).

P_TASK = 10  # waypoints a family may use
PRELUDE = 9  # shared phases before the task's own (see _prelude)
N_FROZEN = 7  # prelude phases fixed at expert_init; the rest are re-planned while it runs
P = PRELUDE + P_TASK
READY_YAW = np.pi / 2  # TCP yaw of the ready pose (fingers along world x)
SAFE_Z = 0.15  # TCP height for travelling over the desk
PAD_HALF_Z = 0.0185  # finger pad half length along the approach axis
PAD_CLEAR = 0.0195  # lowest TCP height above a support surface (pads 1 mm clear)
OPEN_HALF = 0.0425  # pad inner face to TCP, fingers open
PAD_THICK = 0.008  # pad thickness along the finger axis
ROT_TURN = np.deg2rad(100.0)  # wrist turn for rotate_* (success needs 60..180 degrees)
PUSH_DIST = 0.13  # slide distance for push_* (success needs > 0.10)
DRAWER_OPEN_TO = 0.20  # drawer travel the open expert pulls to
DRAWER_CLOSE_TO = 0.02
SLIDER_PUSH = 0.26
DRAWER_DROP_X = 0.145
SWITCH_ON_TO = 0.5
SWITCH_OFF_TO = 0.05
LEVER_HALF = 0.008
TIMEOUT = 90  # extra steps a phase may wait for the measured TCP before advancing anyway
# rotate / push end with a short drop: the block is lifted LIFT_CLEAR off the table for the last
# part of the motion and let go DROP_GAP above it. Both success rules need the block resting on
# something other than the robot, so they fire when it lands, with the pads already off it: the
# next subtask starts with the block untouched (push_into_drawer's rule needs that at its start).
LIFT_CLEAR = 0.012
DROP_GAP = 0.006
ROT_ON_TABLE = np.deg2rad(45.0)  # turn on the table first (below the 60 degrees success needs)
PUSH_ON_TABLE = 0.085  # slide on the table first (below the 0.10 m success needs)
RISE_CLEAR = 0.012  # pads above the top of any block near the TCP before the prelude moves on
NEAR_XY = 0.08  # "near the TCP" for RISE_CLEAR
HANDLE_HALF_Z = 0.04  # door handle half height (scene.py)
HANDLE_R = 0.07  # xy distance from the door handle within which a travel path must clear it
HANDLE_MARGIN = 0.012
STALL_SPEED = 5e-4  # m per step: the measured TCP has stopped
STALL_STEPS = 3
SET_DOWN_CLEAR = 0.12  # wanted distance from a set-down block to other blocks / fixtures
WRIST_MARGIN = 0.4  # rad kept from joint 7's range limits (see _wrist_safe)
FAST, MID, SLOW = 0.6, 0.4, 0.25  # fraction of the 0.02 m/step action limit


@functools.lru_cache(maxsize=1)
def _ids() -> dict:
    m = scene.build_model("D")

    def gid(n):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)

    def bid(n):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)

    return {
        "drawer_handle": gid("drawer_handle"),
        "door_handle": gid("door_handle"),
        "button_cap": gid("button_cap"),
        "switch_body": bid("switch"),
        "drawer_body": bid("drawer"),
        "cabinet_body": bid("cabinet"),
        "button_body": bid("button_base"),
    }


class Plan(NamedTuple):
    pos: jax.Array  # [P, 3] TCP target
    yaw: jax.Array  # [P]
    grip: jax.Array  # [P] +1 open / -1 close
    speed: jax.Array  # [P] fraction of the action limit
    dwell: jax.Array  # [P] int32 minimum steps in the phase
    tol: jax.Array  # [P] measured-TCP tolerance to advance
    n: jax.Array  # int32 number of phases (prelude included)


class ExpertState(NamedTuple):
    """Per world. phase / timer: the waypoint being followed and steps spent on it."""

    phase: jax.Array  # int32
    timer: jax.Array  # int32
    plan: Plan
    block: jax.Array  # int32 the block the plan is about (-1: none)
    was_closed: jax.Array  # bool, gripper closed when the subtask started
    tcp_prev: jax.Array  # [3] measured TCP at the previous step (to tell when it has stopped)


class _Ctx(NamedTuple):
    """What the planners read from one world."""

    tgt: jax.Array  # [3] current TCP target
    tgt_yaw: jax.Array
    q7: jax.Array  # wrist joint target (joint 7)
    tcp: jax.Array  # [3] measured TCP
    bpos: jax.Array  # [3, 3]
    byaw: jax.Array  # [3]
    bhalf: jax.Array  # [3, 3]
    contacts: jax.Array  # [3, K] bool
    fixtures: jax.Array  # [4]
    drawer_handle: jax.Array  # [3]
    door_handle: jax.Array  # [3]
    button_cap: jax.Array  # [3]
    switch_pivot: jax.Array  # [3]
    drawer_pos: jax.Array  # [3] drawer body origin (front face, under the desk top)
    cabinet_pos: jax.Array  # [3]
    button_pos: jax.Array  # [3]
    block: jax.Array  # int32 task block (-1 none)
    sign: jax.Array  # float32


def _ctx(env, s: sim_env.EnvState, task_id) -> _Ctx:
    d, idx, ids = s.data, env.index, _ids()
    cols = idx.block_qpos[:, None] + np.arange(7)[None, :]
    pose = d.qpos[cols]
    rot = jax.vmap(lambda q: sim_env.robot.quat_to_mat(q))(pose[:, 3:])
    byaw = jnp.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    return _Ctx(
        tgt=s.target_pos,
        tgt_yaw=s.target_euler[2],
        q7=s.q_target[6],
        tcp=d.site_xpos[idx.tcp_site],
        bpos=pose[:, :3],
        byaw=byaw,
        bhalf=env.block_half[s.variant],
        contacts=tasks.block_contacts(idx, d),
        fixtures=d.qpos[idx.fixture_qpos],
        drawer_handle=d.geom_xpos[ids["drawer_handle"]],
        door_handle=d.geom_xpos[ids["door_handle"]],
        button_cap=d.geom_xpos[ids["button_cap"]],
        switch_pivot=d.xpos[ids["switch_body"]],
        drawer_pos=d.xpos[ids["drawer_body"]],
        cabinet_pos=d.xpos[ids["cabinet_body"]],
        button_pos=d.xpos[ids["button_body"]],
        block=jnp.asarray(TASK_BLOCK)[task_id],
        sign=jnp.asarray(TASK_SIGN)[task_id],
    )


def _wp(pos, yaw, grip, speed=FAST, dwell=0, tol=0.01):
    return (
        jnp.asarray(pos, jnp.float32),
        jnp.asarray(yaw, jnp.float32),
        jnp.float32(grip),
        jnp.float32(speed),
        jnp.int32(dwell),
        jnp.float32(tol),
    )


def _xyz(x, y, z):
    return jnp.stack([jnp.asarray(x, jnp.float32), jnp.asarray(y), jnp.asarray(z)])


def _grasp_yaw(c: _Ctx, block_yaw, then_turn=0.0):
    """TCP yaw that closes the fingers across the block's short axis (block yaw + k pi): the one
    the wrist reaches with the least turning (READY_YAW after a reset; in a chain the wrist can
    be anywhere) without driving joint 7 into its range clamp (_wrist_safe), also after a
    further turn by `then_turn` (rotate_*)."""
    k0 = jnp.round((c.tgt_yaw - block_yaw) / jnp.pi)
    cands = block_yaw + jnp.pi * (k0 + jnp.array([0.0, -1.0, 1.0]))
    turn = wrap_pi(cands - c.tgt_yaw)
    lim = 2.0 * jnp.pi - WRIST_MARGIN
    ok = (jnp.abs(c.q7 + turn) <= lim) & (jnp.abs(c.q7 + turn + then_turn) <= lim)
    return cands[jnp.argmin(jnp.where(ok, jnp.abs(turn), jnp.abs(turn) + 10.0))]


def _wrist_safe(dyaw, q7):
    """The yaw error to servo, turned the long way round when the short way would drive joint 7
    into its range clamp (robot.JOINT_RANGES, +-2 pi). With the TCP pointing down, joint 7 yaws
    it nearly one for one (d yaw / d q7 ~ +0.95); a clamped wrist leaves the TCP 1-2 cm off its
    target for the rest of the chain (every tolerance then times out)."""
    lim = 2.0 * jnp.pi - WRIST_MARGIN
    alt = dyaw - 2.0 * jnp.pi * jnp.sign(dyaw)
    bad = jnp.abs(q7 + dyaw) > lim
    return jnp.where(bad & (jnp.abs(q7 + alt) <= lim), alt, dyaw)


def _held_block(c: _Ctx):
    """The block in the gripper (robot contact; else the one nearest the TCP)."""
    dist = jnp.linalg.norm(c.bpos - c.tcp, axis=-1)
    score = jnp.where(c.contacts[:, scene.CAT_ROBOT], dist, dist + 10.0)
    return jnp.argmin(score).astype(jnp.int32)


def _grasp_z(c: _Ctx, b):
    """TCP height to grasp block b: its centre, pads clear of whatever it stands on."""
    bottom = c.bpos[b, 2] - c.bhalf[b, 2]
    return jnp.maximum(c.bpos[b, 2] - 0.003, bottom + PAD_CLEAR)


def _pick(c: _Ctx, b, lift=0.12):
    """Waypoints: above block b, down, close, lift."""
    p = c.bpos[b]
    yaw = _grasp_yaw(c, c.byaw[b])
    zg = _grasp_z(c, b)
    above = jnp.maximum(p[2] + c.bhalf[b, 2] + 0.08, SAFE_Z)
    return [
        _wp(_xyz(p[0], p[1], above), yaw, 1.0, FAST),
        _wp(_xyz(p[0], p[1], zg), yaw, 1.0, MID, tol=0.004),
        _wp(_xyz(p[0], p[1], zg), yaw, -1.0, MID, dwell=12),
        _wp(_xyz(p[0], p[1], zg + lift), yaw, -1.0, SLOW),
    ]


def _seg_dist(p, a, b):
    """Distance from point p to the segment a-b (any dimension)."""
    ab = b - a
    t = jnp.clip(jnp.dot(p - a, ab) / jnp.maximum(jnp.dot(ab, ab), 1e-9), 0.0, 1.0)
    return jnp.linalg.norm(a + t * ab - p)


def _handle_in_way(c: _Ctx, a, b, z):
    """bool: a straight move a -> b (xy) at TCP height z would bring the finger pads onto the
    door handle, the one fixture the pads collide with at travel heights (z ~0.20..0.28, in
    front of the shelf). A carried block catching it is knocked out of the fingers and the door
    is dragged along."""
    h = c.door_handle
    near = _seg_dist(h[:2], a[:2], b[:2]) < HANDLE_R
    top = h[2] + HANDLE_HALF_Z + PAD_HALF_Z + HANDLE_MARGIN
    bottom = h[2] - HANDLE_HALF_Z - PAD_HALF_Z - HANDLE_MARGIN
    return near & (z < top) & (z > bottom)


def _travel(c: _Ctx, a, b, z):
    """Two waypoint positions for travelling from a to above b at height z.

    Straight (up over a, then over b) unless that passes the door handle; then around it: back
    along x from a to HANDLE_R in front of the handle, across, and in along x at b's y (shelf
    spots and table spots lie well clear of the handle in y; going over it instead would put the
    far shelf spots at the edge of the arm's reach). If even that meets the handle, the height
    rises over it."""
    x_front = c.door_handle[0] - HANDLE_R
    cross = _handle_in_way(c, a, b, z)
    v1 = jnp.where(cross, _xyz(jnp.minimum(a[0], x_front), a[1], z), _xyz(a[0], a[1], z))
    v2 = jnp.where(cross, _xyz(jnp.minimum(b[0], x_front), b[1], z), _xyz(b[0], b[1], z))
    legs = (_handle_in_way(c, a, v1, z), _handle_in_way(c, v1, v2, z), _handle_in_way(c, v2, b, z))
    over = c.door_handle[2] + HANDLE_HALF_Z + PAD_HALF_Z + HANDLE_MARGIN
    z2 = jnp.where(cross & (legs[0] | legs[1] | legs[2]), over, z)
    return v1.at[2].set(z2), v2.at[2].set(z2)


def _air_held(c: _Ctx):
    """(whether some block hangs in the gripper touching nothing else, which block)."""
    non_robot = jnp.any(c.contacts & jnp.asarray(_NON_ROBOT), axis=-1)
    held = c.contacts[:, scene.CAT_ROBOT] & ~non_robot
    dist = jnp.linalg.norm(c.bpos - c.tcp, axis=-1)
    b = jnp.argmin(jnp.where(held, dist, dist + 10.0)).astype(jnp.int32)
    return jnp.any(held), b


def _carry_release(c: _Ctx, start, b, goal_centre, yaw, travel_clear=0.10):
    """Waypoints that carry held block b (from TCP `start`) so its centre lands at goal_centre
    [3]: rise, travel (around the door handle if the path passes it) with the block's bottom
    `travel_clear` above the goal, lower, open, rise."""
    off = c.bpos[b] - c.tcp  # block centre relative to the TCP
    goal = goal_centre - off
    z_tr = jnp.maximum(goal[2] + travel_clear, start[2])
    v1, v2 = _travel(c, start, goal, z_tr)
    z_tr = v1[2]
    return [
        _wp(_xyz(start[0], start[1], z_tr), yaw, -1.0, MID),
        _wp(v1, yaw, -1.0, MID),
        _wp(v2, yaw, -1.0, MID),
        _wp(_xyz(goal[0], goal[1], z_tr), yaw, -1.0, MID),
        _wp(goal, yaw, -1.0, SLOW, tol=0.005),
        _wp(goal, yaw, 1.0, SLOW, dwell=10),
        _wp(_xyz(goal[0], goal[1], z_tr), yaw, 1.0, MID),
    ]


def _free_spot(c: _Ctx, candidates, exclude, obstacles=None):
    """Candidate xy [K, 2] farthest from every block but `exclude` (and extra obstacles)."""
    others = jnp.where((jnp.arange(3) == exclude)[:, None], 1e3, c.bpos[:, :2])
    pts = others if obstacles is None else jnp.concatenate([others, obstacles], 0)
    dist = jnp.min(jnp.linalg.norm(candidates[:, None] - pts[None], axis=-1), axis=1)
    return candidates[jnp.argmax(dist)]


# ------------------------------------------------------------------------------------------
# Families. Each returns a list of <= P_TASK waypoints.


def _plan_rotate(c: _Ctx):
    """Grasp, turn 45 degrees on the table, lift LIFT_CLEAR, finish the turn in the air, lower to
    DROP_GAP and let go: the turn passes 60 degrees only in the air, so the success (which needs
    the block resting on a non-robot surface) fires when it lands, untouched."""
    b = c.block
    p = c.bpos[b]
    yaw = _grasp_yaw(c, c.byaw[b], c.sign * ROT_TURN)
    zg = _grasp_z(c, b)
    above = jnp.maximum(p[2] + c.bhalf[b, 2] + 0.08, SAFE_Z)
    half = wrap_pi(yaw + c.sign * ROT_ON_TABLE)
    turned = wrap_pi(yaw + c.sign * ROT_TURN)
    return [
        _wp(_xyz(p[0], p[1], above), yaw, 1.0, FAST),
        _wp(_xyz(p[0], p[1], zg), yaw, 1.0, MID, tol=0.004),
        _wp(_xyz(p[0], p[1], zg), yaw, -1.0, MID, dwell=12),
        _wp(_xyz(p[0], p[1], zg), half, -1.0, 0.5),
        _wp(_xyz(p[0], p[1], zg + LIFT_CLEAR), half, -1.0, SLOW, tol=0.004),
        _wp(_xyz(p[0], p[1], zg + LIFT_CLEAR), turned, -1.0, 0.5),
        _wp(_xyz(p[0], p[1], zg + DROP_GAP), turned, -1.0, SLOW, tol=0.003),
        _wp(_xyz(p[0], p[1], zg + DROP_GAP), turned, 1.0, MID, dwell=10),
        _wp(_xyz(p[0], p[1], above), turned, 1.0, MID),
    ]


def _plan_push(c: _Ctx):
    """Grasp at mid-height, slide PUSH_ON_TABLE along y on the table, lift LIFT_CLEAR, carry the
    rest of PUSH_DIST, lower to DROP_GAP and let go: the block passes the 0.10 m the success
    needs only in the air, so the success fires when it lands, untouched."""
    b = c.block
    p = c.bpos[b]
    yaw = _grasp_yaw(c, c.byaw[b])
    zg = _grasp_z(c, b)
    above = jnp.maximum(p[2] + c.bhalf[b, 2] + 0.08, SAFE_Z)
    y_mid = p[1] + c.sign * PUSH_ON_TABLE
    y1 = p[1] + c.sign * PUSH_DIST
    return [
        _wp(_xyz(p[0], p[1], above), yaw, 1.0, FAST),
        _wp(_xyz(p[0], p[1], zg), yaw, 1.0, MID, tol=0.004),
        _wp(_xyz(p[0], p[1], zg), yaw, -1.0, MID, dwell=12),
        _wp(_xyz(p[0], y_mid, zg), yaw, -1.0, SLOW),
        _wp(_xyz(p[0], y_mid, zg + LIFT_CLEAR), yaw, -1.0, SLOW, tol=0.004),
        _wp(_xyz(p[0], y1, zg + LIFT_CLEAR), yaw, -1.0, SLOW),
        _wp(_xyz(p[0], y1, zg + DROP_GAP), yaw, -1.0, SLOW, tol=0.003),
        _wp(_xyz(p[0], y1, zg + DROP_GAP), yaw, 1.0, MID, dwell=10),
        _wp(_xyz(p[0], y1, above), yaw, 1.0, MID),
    ]


def _plan_slider(c: _Ctx):
    h = c.door_handle
    s = c.sign  # +1: door to +y (left)
    y0 = h[1] - s * 0.045
    y1 = h[1] + s * SLIDER_PUSH
    return [
        _wp(_xyz(h[0], y0, h[2] + 0.10), READY_YAW, -1.0, FAST),
        _wp(_xyz(h[0], y0, h[2]), READY_YAW, -1.0, MID, tol=0.005),
        _wp(_xyz(h[0], y1, h[2]), READY_YAW, -1.0, SLOW),
        _wp(_xyz(h[0], y1 - s * 0.03, h[2]), READY_YAW, -1.0, MID),
        _wp(_xyz(h[0], y1 - s * 0.03, h[2] + 0.10), READY_YAW, -1.0, MID),
    ]


def _plan_drawer(c: _Ctx):
    h = c.drawer_handle  # bar along y, 16 mm square; drawer travel q: handle x = 0.165 - q
    q = c.fixtures[1]
    opening = c.sign > 0
    # Open: the far (+x) pad's inner face pulls on the back of the bar; close: the near pad's
    # inner face pushes its front. Pad stays 17.5 mm off the bar while descending.
    x0 = jnp.where(opening, h[0] - 0.017, h[0] + 0.017)
    q_goal = jnp.where(opening, DRAWER_OPEN_TO, DRAWER_CLOSE_TO)
    bar_x = h[0] + q  # handle x with the drawer closed
    x1 = jnp.where(
        opening,
        bar_x + LEVER_HALF - q_goal - OPEN_HALF,
        bar_x - LEVER_HALF - q_goal + OPEN_HALF,
    )
    x_back = jnp.where(opening, x1 + 0.012, jnp.minimum(x1 - 0.012, 0.13))
    return [
        _wp(_xyz(x0, h[1], jnp.float32(0.10)), READY_YAW, 1.0, FAST),
        _wp(_xyz(x0, h[1], h[2]), READY_YAW, 1.0, MID, tol=0.005),
        _wp(_xyz(x1, h[1], h[2]), READY_YAW, 1.0, SLOW),
        _wp(_xyz(x_back, h[1], h[2]), READY_YAW, 1.0, MID),
        _wp(_xyz(x_back, h[1], jnp.float32(SAFE_Z)), READY_YAW, 1.0, MID),
    ]


def _plan_lift(c: _Ctx):
    return _pick(c, c.block)


def _plan_place_slider(c: _Ctx):
    b = _held_block(c)
    cy = c.cabinet_pos[1]
    door_left = c.fixtures[0] > 0.5 * sim_env.SLIDER_LEFT
    # The door at 0 covers the right spot, at 0.28 the left one: use the uncovered side.
    side = jnp.where(door_left, -1.0, 1.0)
    spot = cy + side * scene.SHELF_SPOT_Y
    cands = jnp.stack(
        [
            _xyz(scene.CABINET_X, spot, 0.0)[:2],
            _xyz(scene.CABINET_X, spot + side * 0.09, 0.0)[:2],
            _xyz(scene.CABINET_X, spot - side * 0.07, 0.0)[:2],
        ]
    )
    xy = _free_spot(c, cands, b)
    goal = _xyz(xy[0], xy[1], scene.SHELF_Z + c.bhalf[b, 2] + 0.004)
    return _carry_release(c, c.tgt, b, goal, c.tgt_yaw)


def _drawer_goal_xy(c: _Ctx, exclude):
    """Where to set a block down in the open drawer: near the desk edge (x = 0.145; the arm's
    elbow limit leaves nothing closer to the base reachable straight down), on the drawer's
    outer side (|y| large), away from blocks already there."""
    q = c.fixtures[1]
    x = jnp.minimum(DRAWER_DROP_X, scene.DESK_X[0] - 0.5 * q)
    dy = c.drawer_pos[1]
    out = jnp.sign(dy)
    cands = jnp.stack(
        [_xyz(x, dy + out * off, 0.0)[:2] for off in (0.05, 0.0, -0.05)]
    )  # most reachable first
    others = jnp.where((jnp.arange(3) == exclude)[:, None], 1e3, c.bpos[:, :2])
    dist = jnp.min(jnp.linalg.norm(cands[:, None] - others[None], axis=-1), axis=1)
    score = jnp.minimum(dist, 0.08) - 1e-3 * jnp.arange(3)
    return cands[jnp.argmax(score)]


def _plan_place_drawer(c: _Ctx):
    b = _held_block(c)
    xy = _drawer_goal_xy(c, b)
    goal = _xyz(xy[0], xy[1], scene.DRAWER_BOTTOM_Z + c.bhalf[b, 2] + 0.004)
    return _carry_release(c, c.tgt, b, goal, READY_YAW, travel_clear=0.20)


def _plan_stack(c: _Ctx):
    b = _held_block(c)
    on_table = c.contacts[:, scene.CAT_TABLE] & ~c.contacts[:, scene.CAT_ROBOT]
    dist = jnp.linalg.norm(c.bpos[:, :2] - c.tcp[:2], axis=-1)
    score = jnp.where(on_table & (jnp.arange(3) != b), dist, dist + 10.0)
    o = jnp.argmin(score)
    goal = c.bpos[o] + _xyz(0.0, 0.0, c.bhalf[o, 2] + c.bhalf[b, 2] + 0.004)
    return _carry_release(c, c.tgt, b, goal, c.tgt_yaw, travel_clear=0.08)


def _plan_unstack(c: _Ctx):
    touches_block = jnp.any(c.contacts[:, 4:7], axis=-1)
    t = jnp.argmax(jnp.where(touches_block, c.bpos[:, 2], -1.0)).astype(jnp.int32)
    pick = _pick(c, t, lift=0.08)
    p = c.bpos[t]
    cands = jnp.stack(
        [
            _xyz(p[0], p[1] - 0.14, 0.0)[:2],
            _xyz(p[0], p[1] + 0.14, 0.0)[:2],
            _xyz(p[0] - 0.10, p[1], 0.0)[:2],
            _xyz(p[0] + 0.10, p[1], 0.0)[:2],
        ]
    )
    cands = jnp.clip(cands, jnp.array([0.30, -0.35]), jnp.array([0.62, 0.35]))
    fixtures = jnp.stack([c.button_pos[:2], c.switch_pivot[:2]])
    xy = _free_spot(c, cands, t, fixtures)
    goal = _xyz(xy[0], xy[1], c.bhalf[t, 2] + 0.004)
    # The carry offset is read at plan time (block on the stack, not yet grasped): assume the
    # block will sit centred in the fingers at the grasp height.
    zg = _grasp_z(c, t)
    yaw = _grasp_yaw(c, c.byaw[t])
    tcp_goal = _xyz(xy[0], xy[1], goal[2] + (zg - p[2]))
    z_tr = zg + 0.08
    return pick + [
        _wp(_xyz(tcp_goal[0], tcp_goal[1], z_tr), yaw, -1.0, MID),
        _wp(tcp_goal, yaw, -1.0, SLOW, tol=0.005),
        _wp(tcp_goal, yaw, 1.0, SLOW, dwell=10),
        _wp(_xyz(tcp_goal[0], tcp_goal[1], z_tr), yaw, 1.0, MID),
    ]


def _plan_lightbulb(c: _Ctx):
    pv = c.switch_pivot  # lever pivot; lever tips toward -y as the switch turns on
    th0 = c.fixtures[3]
    on = c.sign > 0
    h0, h1 = 0.065, 0.06  # pad centre height above the pivot: approach / end of push
    face = LEVER_HALF / jnp.cos(th0) + 0.011  # lever half width + pad half width (along y)
    y_lever = -h0 * jnp.tan(th0)
    y0 = jnp.where(on, y_lever + face + 0.02, y_lever - face - 0.025)
    th1 = jnp.where(on, SWITCH_ON_TO, SWITCH_OFF_TO)
    face1 = LEVER_HALF / jnp.cos(th1) + 0.011
    y1 = -h1 * jnp.tan(th1) + jnp.where(on, face1, -face1)
    y_back = jnp.where(on, y1 + 0.03, y1 - 0.03)
    return [
        _wp(pv + _xyz(0.0, y0, 0.16), READY_YAW, -1.0, FAST),
        _wp(pv + _xyz(0.0, y0, h0), READY_YAW, -1.0, MID, tol=0.005),
        _wp(pv + _xyz(0.0, y1, h1), READY_YAW, -1.0, SLOW),
        _wp(pv + _xyz(0.0, y_back, h1), READY_YAW, -1.0, MID),
        _wp(pv + _xyz(0.0, y_back, 0.16), READY_YAW, -1.0, MID),
    ]


def _plan_led(c: _Ctx):
    cap = c.button_cap
    top = cap[2] + 0.008
    press = top + PAD_HALF_Z - 0.010
    return [
        _wp(_xyz(cap[0], cap[1], top + 0.08), READY_YAW, -1.0, FAST),
        _wp(_xyz(cap[0], cap[1], top + 0.02), READY_YAW, -1.0, MID, tol=0.005),
        _wp(_xyz(cap[0], cap[1], press), READY_YAW, -1.0, SLOW, dwell=6),
        _wp(_xyz(cap[0], cap[1], top + 0.08), READY_YAW, -1.0, MID),
    ]


def _plan_push_into_drawer(c: _Ctx):
    only_table = c.contacts[:, scene.CAT_TABLE] & (jnp.sum(c.contacts, axis=-1) == 1)
    dist = jnp.linalg.norm(c.bpos[:, :2] - c.drawer_pos[:2], axis=-1)
    b = jnp.argmin(jnp.where(only_table, dist, dist + 10.0)).astype(jnp.int32)
    pick = _pick(c, b, lift=0.10)
    p = c.bpos[b]
    zg = _grasp_z(c, b)
    yaw = _grasp_yaw(c, c.byaw[b])
    xy = _drawer_goal_xy(c, b)
    goal_z = scene.DRAWER_BOTTOM_Z + c.bhalf[b, 2] + 0.01
    tcp_goal = _xyz(xy[0], xy[1], goal_z + (zg - p[2]))
    z_tr = zg + 0.10
    return pick[:3] + [
        _wp(_xyz(p[0], p[1], z_tr), yaw, -1.0, SLOW),
        _wp(_xyz(tcp_goal[0], tcp_goal[1], z_tr), READY_YAW, -1.0, MID),
        _wp(tcp_goal, READY_YAW, -1.0, SLOW, tol=0.005),
        _wp(tcp_goal, READY_YAW, 1.0, SLOW, dwell=10),
        _wp(_xyz(tcp_goal[0], tcp_goal[1], z_tr), READY_YAW, 1.0, MID),
    ]


_PLANNERS = {
    "rotate": _plan_rotate,
    "push": _plan_push,
    "slider": _plan_slider,
    "drawer": _plan_drawer,
    "lift_table": _plan_lift,
    "lift_slider": _plan_lift,
    "lift_drawer": _plan_lift,
    "place_slider": _plan_place_slider,
    "place_drawer": _plan_place_drawer,
    "stack": _plan_stack,
    "unstack": _plan_unstack,
    "lightbulb": _plan_lightbulb,
    "led": _plan_led,
    "push_into_drawer": _plan_push_into_drawer,
}


def _set_down_xy(c: _Ctx, b):
    """A free table spot for block b (hanging in the gripper) next to where it is: the first
    candidate with SET_DOWN_CLEAR to every other block, the button and the switch (else the
    clearest). Beside it in x first: push_* moves blocks along y, so blocks side by side in x
    stay out of each other's way."""
    p = c.bpos[b, :2]
    offs = jnp.array(
        [[-0.12, 0.0], [0.12, 0.0], [0.0, -0.15], [0.0, 0.15], [-0.1, -0.1], [-0.1, 0.1]]
    )
    cands = jnp.clip(p[None] + offs, jnp.array([0.30, -0.35]), jnp.array([0.52, 0.35]))
    others = jnp.where((jnp.arange(3) == b)[:, None], 1e3, c.bpos[:, :2])
    pts = jnp.concatenate([others, jnp.stack([c.button_pos[:2], c.switch_pivot[:2]])], 0)
    dist = jnp.min(jnp.linalg.norm(cands[:, None] - pts[None], axis=-1), axis=1)
    score = jnp.minimum(dist, SET_DOWN_CLEAR) - 1e-3 * jnp.arange(offs.shape[0])
    return cands[jnp.argmax(score)]


def _prelude(c: _Ctx, holding, was_closed, first):
    """The PRELUDE shared phases, from the state at the start of the subtask. `first` is the
    task's first waypoint (pos, yaw, grip, ...), which only the last two phases read.

    0 grip: open (after 10 steps of dwell if it was closed) unless the task holds a block or a
      block hangs in the gripper; 1 back out from under the desk edge;
    2 rise until the pads clear every block near the TCP (the previous subtask may have ended
      with the fingers around a block it just released: closing them there would pick it up
      again), waiting for the measured TCP;
    3-6 set down a block that hangs in the gripper when the task does not hold one (unstack_block
      succeeds as soon as the top block is lifted, so the next subtask starts with it in the
      hand): carry it to a free table spot, lower it to DROP_GAP, open, rise. No-ops otherwise;
    7-8 (re-planned every step) travel to above the first task waypoint, around the door
      handle if the straight path passes it (_travel). No-ops for the tasks that hold a block
      (_carry_release plans their travel).
    Phases 0-6 (N_FROZEN) are fixed at expert_init: they read the subtask's start."""
    t, yaw0 = c.tgt, c.tgt_yaw
    air, hb = _air_held(c)
    set_down = air & ~holding
    closed = holding | set_down
    grip = jnp.where(closed, -1.0, 1.0)
    grip_after = jnp.where(holding, -1.0, 1.0)  # after a set-down the gripper is open
    dwell = jnp.where(~closed & was_closed, 10, 0)
    x_out = jnp.where((t[2] < 0.0) & (t[0] > 0.14), 0.14, t[0])
    near = (jnp.linalg.norm(c.bpos[:, :2] - t[:2], axis=-1) < NEAR_XY) & ~(
        air & (jnp.arange(3) == hb)
    )  # the block in the hand moves with it
    top = jnp.max(jnp.where(near, c.bpos[:, 2] + c.bhalf[:, 2], -1.0))
    z_rise = jnp.maximum(jnp.maximum(t[2], SAFE_Z), top + PAD_HALF_Z + RISE_CLEAR)
    z_rise = jnp.where(set_down, jnp.maximum(t[2] + 0.04, SAFE_Z), z_rise)
    rise = _xyz(x_out, t[1], z_rise)
    # Set-down (the block's bottom DROP_GAP over the table when the gripper opens).
    xy = _set_down_xy(c, hb) - (c.bpos[hb, :2] - c.tcp[:2])
    z_low = c.bhalf[hb, 2] + DROP_GAP - (c.bpos[hb, 2] - c.tcp[2])
    low = _xyz(xy[0], xy[1], z_low)
    sd_tol = jnp.where(set_down, 0.01, 1.0)

    def sd(pos):
        return jnp.where(set_down, pos, rise)

    # Travel (re-planned from where the target is now, so it stays consistent while it runs).
    v1, v2 = _travel(c, t, first[0], jnp.maximum(t[2], first[0][2]))
    up = jnp.where(holding, t, v1)
    over = jnp.where(holding, t, v2)
    return [
        _wp(t, yaw0, grip, MID, dwell=dwell, tol=1.0),
        _wp(_xyz(x_out, t[1], t[2]), yaw0, grip, MID, tol=1.0),
        _wp(rise, yaw0, grip, MID, tol=0.01),
        _wp(sd(_xyz(xy[0], xy[1], z_rise)), yaw0, grip, MID, tol=sd_tol),
        _wp(sd(low), yaw0, grip, SLOW, tol=jnp.where(set_down, 0.004, 1.0)),
        _wp(sd(low), yaw0, grip_after, SLOW, dwell=jnp.where(set_down, 10, 0), tol=1.0),
        _wp(sd(_xyz(xy[0], xy[1], jnp.maximum(z_rise, SAFE_Z))), yaw0, grip_after, MID, tol=sd_tol),
        _wp(up, yaw0, grip_after, MID, tol=1.0),
        _wp(over, first[1], grip_after, FAST, tol=1.0),
    ]


def _stack_wps(wps, rows):
    n = len(wps)
    wps = wps + [wps[-1]] * (rows - n)
    pos, yaw, grip, speed, dwell, tol = (jnp.stack(list(x)) for x in zip(*wps, strict=True))
    return Plan(pos, yaw, grip, speed, dwell, tol, jnp.int32(n))


def _make_plan(env, s: sim_env.EnvState, task_id, was_closed) -> Plan:
    task_id = jnp.asarray(task_id, jnp.int32)
    c = _ctx(env, s, task_id)
    lo = jnp.asarray(env.config.workspace_lo, jnp.float32)
    hi = jnp.asarray(env.config.workspace_hi, jnp.float32)
    holding = jnp.asarray(_HOLDING)[task_id]

    def branch(fam):
        planner = _PLANNERS[fam]
        return lambda ctx: _stack_wps(planner(ctx), P_TASK)

    fam = jnp.asarray(TASK_FAMILY)[task_id]
    own = jax.lax.switch(fam, [branch(f) for f in FAMILIES], c)
    first = (own.pos[0], own.yaw[0], own.grip[0])
    pre = _stack_wps(_prelude(c, holding, was_closed, first), PRELUDE)
    plan = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), pre[:-1], own[:-1])
    pos = jnp.clip(plan[0], lo + 1e-3, hi - 1e-3)
    return Plan(pos, wrap_pi(plan[1]), *plan[2:], PRELUDE + own.n)


# ------------------------------------------------------------------------------------------
# Public API.


def expert_init(env, env_state: sim_env.EnvState, task_id) -> ExpertState:
    """The expert at the start of a subtask (task_id: index into TASK_NAMES, may be traced)."""
    task_id = jnp.asarray(task_id, jnp.int32)
    was_closed = env_state.gripper_action < 0
    plan = _make_plan(env, env_state, task_id, was_closed)
    return ExpertState(
        phase=jnp.int32(0),
        timer=jnp.int32(0),
        plan=plan,
        block=jnp.asarray(TASK_BLOCK)[task_id],
        was_closed=was_closed,
        tcp_prev=env_state.data.site_xpos[env.index.tcp_site],
    )


def expert_act(env, env_state: sim_env.EnvState, es: ExpertState, task_id):
    """One step of the expert for one world -> (action float32 [7], new ExpertState)."""
    task_id = jnp.asarray(task_id, jnp.int32)
    # While the prelude runs, its first N_FROZEN phases keep what expert_init planned and the
    # rest (travel, the task's own waypoints) follow the scene as it is now.
    fresh = _make_plan(env, env_state, task_id, es.was_closed)
    frozen_rows = jnp.arange(P) < N_FROZEN

    def merge(a_es, a_new):
        if a_es.ndim == 0:
            return a_new
        keep = frozen_rows.reshape((P,) + (1,) * (a_es.ndim - 1))
        return jnp.where(keep, a_es, a_new)

    replanned = jax.tree_util.tree_map(merge, es.plan, fresh)
    plan = jax.tree_util.tree_map(
        lambda a, b: jnp.where(es.phase < PRELUDE, a, b), replanned, es.plan
    )
    tgt, eul = env_state.target_pos, env_state.target_euler
    tcp = env_state.data.site_xpos[env.index.tcp_site]

    def errors(k):
        k = jnp.clip(k, 0, P - 1)
        dp = plan.pos[k] - tgt
        dyaw = _wrist_safe(wrap_pi(plan.yaw[k] - eul[2]), env_state.q_target[6])
        return k, dp, dyaw

    # Has the current waypoint been reached (by the target, and by the measured TCP)?
    k, dp, dyaw = errors(es.phase)
    arrived = (jnp.linalg.norm(dp) < 1e-4) & (jnp.abs(dyaw) < 1e-3)
    settled = jnp.linalg.norm(plan.pos[k] - tcp) < plan.tol[k]
    # Once the measured TCP has stopped it is as close as it gets (at some poses, e.g. over the
    # base for the open drawer's handle, the arm stays ~1-2 cm off its target; against a fixture
    # that has reached its stop, position servos push no harder by waiting), so waiting for
    # TIMEOUT gains nothing. STALL_STEPS guards against the moment the TCP starts to move.
    stalled = jnp.linalg.norm(tcp - es.tcp_prev) < STALL_SPEED
    settled = settled | (stalled & (es.timer >= plan.dwell[k] + STALL_STEPS))
    ready = (
        arrived & (settled | (es.timer >= plan.dwell[k] + TIMEOUT)) & (es.timer >= plan.dwell[k])
    )
    ready = ready & (es.phase < plan.n)
    phase = es.phase + ready.astype(jnp.int32)
    timer = jnp.where(ready, 0, es.timer + 1)

    k, dp, dyaw = errors(phase)
    done = phase >= plan.n
    vmax = plan.speed[k] * sim_env.POS_SCALE
    norm = jnp.linalg.norm(dp)
    move = dp * jnp.minimum(1.0, vmax / jnp.maximum(norm, 1e-9))
    a_pos = move / sim_env.POS_SCALE
    a_yaw = jnp.clip(dyaw / sim_env.ROT_SCALE, -plan.speed[k] * 1.5, plan.speed[k] * 1.5)
    a_rp = jnp.clip(wrap_pi(jnp.array([jnp.pi, 0.0]) - eul[:2]) / sim_env.ROT_SCALE, -1.0, 1.0)
    action = jnp.concatenate([a_pos, a_rp, a_yaw[None], plan.grip[k][None]])
    last_grip = plan.grip[jnp.clip(plan.n - 1, 0, P - 1)]
    idle = jnp.zeros(7).at[6].set(last_grip)
    action = jnp.where(done, idle, action).astype(jnp.float32)
    # Keep the gripper's sign exact (the env thresholds at 0).
    return action, es._replace(phase=phase, timer=timer, plan=plan, tcp_prev=tcp)


def expert_done(es: ExpertState) -> jax.Array:
    """bool: the expert has followed its whole plan (tasks.success is still the truth)."""
    return es.phase >= es.plan.n


# ------------------------------------------------------------------------------------------
# Chains (CALVIN protocol: the subtask ends at its first successful step; no reset between).


class ChainResult(NamedTuple):
    success: jax.Array  # [L] bool
    steps: jax.Array  # [L] int32 steps used by each subtask (0 if never started)


def _chain(env, state, task_ids, max_steps, total_steps, early_exit=False):
    """Roll a chain from `state`; task_ids [L] int32 (-1: skip, counts as success)."""
    task_ids = jnp.asarray(task_ids, jnp.int32)
    n_tasks = task_ids.shape[0]

    def tid_at(k):
        return task_ids[jnp.clip(k, 0, n_tasks - 1)]

    start = tasks.task_state(env, state)
    es = expert_init(env, state, jnp.maximum(tid_at(0), 0))
    carry0 = (
        state,
        es,
        start,
        jnp.int32(0),  # k: current subtask
        jnp.int32(0),  # steps in the subtask
        jnp.zeros(n_tasks, bool),
        jnp.zeros(n_tasks, jnp.int32),
        jnp.bool_(False),  # failed
    )

    def body(carry, _):
        state, es, start, k, t, succ, steps, failed = carry
        active = (k < n_tasks) & ~failed
        tid = tid_at(k)
        skip = tid < 0
        tid_ok = jnp.maximum(tid, 0)
        action, es2 = expert_act(env, state, es, tid_ok)
        state2 = env.step(state, action)
        now = tasks.task_state(env, state2)
        ok = active & (skip | tasks.success(tid_ok, start, now))
        t2 = t + 1
        timeout = active & ~ok & (t2 >= max_steps)
        kk = jnp.clip(k, 0, n_tasks - 1)
        succ = succ.at[kk].set(succ[kk] | ok)
        steps = steps.at[kk].set(jnp.where(active, t2, steps[kk]))
        # Skipped entries take no env step.
        state_next = jax.tree_util.tree_map(
            lambda a, b: jnp.where(active & ~skip, a, b), state2, state
        )
        k2 = k + ok.astype(jnp.int32)
        nxt = jnp.maximum(tid_at(k2), 0)
        es_new = expert_init(env, state_next, nxt)
        es_next = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), es_new, es2)
        start_next = jax.tree_util.tree_map(
            lambda a, b: jnp.where(ok, a, b), tasks.task_state(env, state_next), start
        )
        carry = (
            state_next,
            es_next,
            start_next,
            k2,
            jnp.where(ok, 0, t2),
            succ,
            steps,
            failed | timeout,
        )
        return carry, None

    if early_exit:

        def cond(c):
            i, carry = c
            return (i < total_steps) & (carry[3] < n_tasks) & ~carry[7]

        def wbody(c):
            i, carry = c
            return i + 1, body(carry, None)[0]

        _, carry = jax.lax.while_loop(cond, wbody, (jnp.int32(0), carry0))
    else:
        carry, _ = jax.lax.scan(body, carry0, None, length=total_steps)
    return ChainResult(carry[5], carry[6]), carry[0]


def run_chain(env, key, spec: sim_env.ResetSpec, task_ids, max_steps: int = 360, total_steps=None):
    """Reset from `spec`, then solve task_ids [L] in order from where each left the scene.

    The subtask's start state is taken anew when it begins; it succeeds at its first step where
    tasks.success holds (CALVIN's protocol), fails after max_steps, and the chain stops at the
    first failure. Returns success [L] bool. A lax.scan of `total_steps` steps (default
    L * max_steps); jit it with env / max_steps static and vmap over (key, spec, task_ids).
    """
    return run_chain_full(env, key, spec, task_ids, max_steps, total_steps)[0].success


def run_chain_full(
    env, key, spec, task_ids, max_steps: int = 360, total_steps=None, early_exit=False
):
    """run_chain returning (ChainResult(success [L], steps [L]), final EnvState).

    early_exit=True runs a lax.while_loop that stops once the chain is over (under vmap: once
    every world's chain is over) instead of always running total_steps."""
    n_tasks = int(np.shape(task_ids)[0])
    total = n_tasks * max_steps if total_steps is None else int(total_steps)
    state = env.reset(key, spec)
    return _chain(env, state, task_ids, max_steps, total, early_exit)
