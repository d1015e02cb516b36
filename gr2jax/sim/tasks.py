"""Success checks for CALVIN's 34 tasks as pure JAX over (start, now) task states.

    start = task_state(env, state_at_subtask_start)
    ok = success_all(start, task_state(env, state_now))    # [34] bool, TASK_NAMES order
    ok = success(task_id, start, now)                       # traced task id -> bool

All functions are per world; vmap them over worlds. Thresholds and contact rules follow
calvin.md's table. Frame translation: CALVIN's x axis points to the robot's right, ours is -y
(scene.py), so push_*_right means the block's y shrank by more than 0.10 m; yaw is about +z in
both, so rotate_*_right is a negative yaw.

Contacts: a block "touches" a geom category (scene.CAT_*: desk top, shelf, drawer bottom, robot,
each other block, anything else) when an MJX contact between them has distance < CONTACT_TOL.
Only the explicit collision pairs exist (scene.py), so "other" never appears in practice. The
pairs have no margin, so MJX reports a real distance only for overlapping geoms (a block resting
under gravity overlaps its support by about 1e-4 m) and a far sentinel (1.0) for every other
row, even two faces exactly touching: "touches" means "overlaps", and CONTACT_TOL is only a
bound well below that sentinel. The robot's only colliding geoms are the finger pads.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.sim import robot, scene
from gr2jax.sim.task_catalog import TASK_NAMES

CONTACT_TOL = 1e-3  # metres; below MJX's no-contact sentinel (1.0); resting contacts sit at -1e-4
_NON_ROBOT = np.array([k != scene.CAT_ROBOT for k in range(scene.N_CATEGORIES)])
_BLOCK_CATS = np.array([scene.CAT_RED, scene.CAT_BLUE, scene.CAT_PINK])
_SUPPORT_CATS = {"table": scene.CAT_TABLE, "slider": scene.CAT_SHELF, "drawer": scene.CAT_DRAWER}
_LIFT_RISE = {"table": 0.05, "slider": 0.03, "drawer": 0.05}


class TaskState(NamedTuple):
    """What the success checks read, for one world.

    block_pos [3, 3], block_quat [3, 4] (w x y z), block_linspeed [3], block_angspeed [3],
    fixtures [4] (slider, drawer, button, switch), lightbulb, led (0/1 floats),
    contacts [3, N_CATEGORIES] bool (block b touches category k).
    """

    block_pos: jax.Array
    block_quat: jax.Array
    block_linspeed: jax.Array
    block_angspeed: jax.Array
    fixtures: jax.Array
    lightbulb: jax.Array
    led: jax.Array
    contacts: jax.Array


def block_contacts(index: scene.SceneIndex, data) -> jax.Array:
    """[3, N_CATEGORIES] bool: which geom categories each block touches (MJX contacts)."""
    contact = data._impl.contact
    g1, g2 = contact.geom1, contact.geom2  # [ncon]
    active = contact.dist < CONTACT_TOL
    cat = jnp.asarray(index.geom_category)
    block = jnp.asarray(index.block_geom)[:, None]  # [3, 1]
    cats = jnp.arange(scene.N_CATEGORIES)[:, None, None]  # [K, 1, 1]
    hit = ((g1[None] == block)[None] & (cat[g2][None, None] == cats)) | (
        (g2[None] == block)[None] & (cat[g1][None, None] == cats)
    )  # [K, 3, ncon]
    return jnp.any(hit & active[None, None], axis=-1).T  # [3, K]


def task_state(env, state) -> TaskState:
    """TaskState of one world from an env.EnvState (env: the env.Env it came from)."""
    d, idx = state.data, env.index
    cols = idx.block_qpos[:, None] + np.arange(7)[None, :]
    pose = d.qpos[cols]
    dof = idx.block_dof[:, None] + np.arange(6)[None, :]
    vel = d.qvel[dof]
    return TaskState(
        block_pos=pose[:, :3],
        block_quat=pose[:, 3:],
        block_linspeed=jnp.linalg.norm(vel[:, :3], axis=-1),
        block_angspeed=jnp.linalg.norm(vel[:, 3:], axis=-1),
        fixtures=d.qpos[idx.fixture_qpos],
        lightbulb=state.lightbulb,
        led=state.led,
        contacts=block_contacts(idx, d),
    )


def _euler_xyz_deg(r):
    """[3, 3] -> [3] euler xyz (R = Rz Ry Rx), degrees."""
    roll = jnp.arctan2(r[2, 1], r[2, 2])
    pitch = jnp.arcsin(jnp.clip(-r[2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(r[1, 0], r[0, 0])
    return jnp.rad2deg(jnp.stack([roll, pitch, yaw]))


def _non_robot(contacts):
    return contacts & _NON_ROBOT  # [3, K]


# Our world coordinates -> CALVIN's (its x = our -y, its y = our x, z shared). Rotate's limits
# are on the euler angles of the relative rotation in CALVIN's frame; taken in ours, roll and
# pitch would trade places and verdicts near the 30-degree tilt limits would differ.
_OURS_TO_CALVIN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], np.float32)


def _rotate(b, sign, start: TaskState, now: TaskState):
    r_start = robot.quat_to_mat(start.block_quat[b])
    r_now = robot.quat_to_mat(now.block_quat[b])
    relative = _OURS_TO_CALVIN @ (r_now @ r_start.T) @ _OURS_TO_CALVIN.T
    x, y, z = _euler_xyz_deg(relative)
    z_ok = jnp.where(sign > 0, (z > 60) & (z < 180), (z > -180) & (z < -60))
    moved = jnp.linalg.norm(now.block_pos[b] - start.block_pos[b])
    rests = jnp.any(_non_robot(now.contacts)[b])
    return z_ok & (jnp.abs(x) < 30) & (jnp.abs(y) < 30) & (moved <= 0.1) & rests


def _push(b, sign, start: TaskState, now: TaskState):
    # CALVIN x (to the robot's right) = our -y: "right" = y shrinks.
    calvin_dx = -(now.block_pos[b, 1] - start.block_pos[b, 1])
    moved = jnp.where(sign > 0, calvin_dx > 0.10, calvin_dx < -0.10)
    s, n = _non_robot(start.contacts)[b], _non_robot(now.contacts)[b]
    subset = jnp.all(~s | n)
    return moved & jnp.any(s) & jnp.any(n) & subset


def _robot_only(contacts, b):
    return contacts[b, scene.CAT_ROBOT] & ~jnp.any(_non_robot(contacts)[b])


def _lift(b, where, start: TaskState, now: TaskState):
    rise = now.block_pos[b, 2] - start.block_pos[b, 2]
    return (
        (rise > _LIFT_RISE[where])
        & _robot_only(now.contacts, b)
        & start.contacts[b, _SUPPORT_CATS[where]]
    )


def _place(support_cat, start: TaskState, now: TaskState):
    held = start.contacts[:, scene.CAT_ROBOT]  # [3]
    only_robot = jax.vmap(lambda b: _robot_only(start.contacts, b))(jnp.arange(3))
    released = ~now.contacts[:, scene.CAT_ROBOT] & now.contacts[:, support_cat]
    return (jnp.sum(held) == 1) & jnp.any(held & only_robot & released)


def _push_into_drawer(start: TaskState, now: TaskState):
    s, n = start.contacts, now.contacts
    untouched = ~s[:, scene.CAT_ROBOT] & ~n[:, scene.CAT_ROBOT]
    only_table = s[:, scene.CAT_TABLE] & (jnp.sum(s, axis=-1) == 1)
    return jnp.any(untouched & only_table & n[:, scene.CAT_DRAWER])


def _touches_blocks(contacts):
    return jnp.any(contacts[:, _BLOCK_CATS], axis=-1)  # [3]


def _only_blocks(contacts):
    non_block = np.ones(scene.N_CATEGORIES, bool)
    non_block[_BLOCK_CATS] = False
    return _touches_blocks(contacts) & ~jnp.any(contacts[:, non_block], axis=-1)


def _still(s: TaskState):
    return (s.block_linspeed < 1.0) & (s.block_angspeed < 1.0)


def _stack(start: TaskState, now: TaskState):
    return jnp.any(~_touches_blocks(start.contacts) & _only_blocks(now.contacts) & _still(now))


def _unstack(start: TaskState, now: TaskState):
    return jnp.any(_only_blocks(start.contacts) & _still(start) & ~_touches_blocks(now.contacts))


def _flip(value_start, value_now, turn_on: bool):
    on_start, on_now = value_start > 0.5, value_now > 0.5
    return (~on_start & on_now) if turn_on else (on_start & ~on_now)


def _check(name: str, start: TaskState, now: TaskState):
    parts = name.split("_")
    if name.startswith("rotate_"):
        return _rotate(scene.BLOCKS.index(parts[1]), 1 if parts[-1] == "left" else -1, start, now)
    if name.startswith("push_") and name != "push_into_drawer":
        return _push(scene.BLOCKS.index(parts[1]), 1 if parts[-1] == "right" else -1, start, now)
    if name.startswith("move_slider_"):
        delta = now.fixtures[0] - start.fixtures[0]
        return delta > 0.15 if parts[-1] == "left" else delta < -0.15
    if name in ("open_drawer", "close_drawer"):
        delta = now.fixtures[1] - start.fixtures[1]
        return delta > 0.12 if name == "open_drawer" else delta < -0.12
    if name.startswith("lift_"):
        return _lift(scene.BLOCKS.index(parts[1]), parts[-1], start, now)
    if name == "place_in_slider":
        return _place(scene.CAT_SHELF, start, now)
    if name == "place_in_drawer":
        return _place(scene.CAT_DRAWER, start, now)
    if name == "push_into_drawer":
        return _push_into_drawer(start, now)
    if name == "stack_block":
        return _stack(start, now)
    if name == "unstack_block":
        return _unstack(start, now)
    if name.endswith("lightbulb"):
        return _flip(start.lightbulb, now.lightbulb, name.startswith("turn_on"))
    if name.endswith("led"):
        return _flip(start.led, now.led, name.startswith("turn_on"))
    raise KeyError(f"no success rule for task {name!r}")


def success_all(start: TaskState, now: TaskState) -> jax.Array:
    """[34] bool: every task's success, in TASK_NAMES order."""
    return jnp.stack([jnp.asarray(_check(n, start, now), bool) for n in TASK_NAMES])


def success(task_id, start: TaskState, now: TaskState) -> jax.Array:
    """bool: success of task `task_id` (int, may be traced)."""
    return success_all(start, now)[task_id]
