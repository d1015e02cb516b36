"""The 34 success oracles: each fires on a hand-made change and stays quiet on its near-miss."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gr2jax  # noqa: F401
from gr2jax.sim import scene, tasks
from gr2jax.sim.task_catalog import TASK_INDEX, TASK_NAMES

T, S, DR, R = scene.CAT_TABLE, scene.CAT_SHELF, scene.CAT_DRAWER, scene.CAT_ROBOT
BLOCK_CAT = (scene.CAT_RED, scene.CAT_BLUE, scene.CAT_PINK)


def make_state(
    pos=None, yaw=(0.0, 0.0, 0.0), contacts=None, fixtures=(0, 0, 0, 0), bulb=0, led=0, speed=0.0
):
    pos = (
        np.array([[0.4, -0.1, 0.02], [0.4, 0.1, 0.02], [0.6, 0.16, 0.13]])
        if pos is None
        else np.asarray(pos, float)
    )
    yaw = np.asarray(yaw)
    quat = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)
    c = np.zeros((3, scene.N_CATEGORIES), bool)
    for b, cats in (contacts or {}).items():
        c[b, list(cats)] = True
    return tasks.TaskState(
        block_pos=jnp.asarray(pos, jnp.float32),
        block_quat=jnp.asarray(quat, jnp.float32),
        block_linspeed=jnp.full(3, speed, jnp.float32),
        block_angspeed=jnp.full(3, speed, jnp.float32),
        fixtures=jnp.asarray(fixtures, jnp.float32),
        lightbulb=jnp.float32(bulb),
        led=jnp.float32(led),
        contacts=jnp.asarray(c),
    )


_success = jax.jit(tasks.success_all)


def fired(start, now):
    ok = np.asarray(_success(start, now))
    return {TASK_NAMES[i] for i in np.nonzero(ok)[0]}


ON_TABLE = {0: [T], 1: [T], 2: [S]}
BASE = make_state(contacts=ON_TABLE)


def moved(b, delta, **kw):
    pos = np.asarray(BASE.block_pos).copy()
    pos[b] += delta
    return make_state(pos=pos, contacts=kw.pop("contacts", ON_TABLE), **kw)


def test_nothing_fires_when_nothing_changes():
    assert fired(BASE, BASE) == set()


@pytest.mark.parametrize("b,colour", list(enumerate(scene.BLOCKS)))
def test_rotate(b, colour):
    yaw = np.zeros(3)
    yaw[b] = -np.pi / 2
    assert f"rotate_{colour}_block_right" in fired(BASE, make_state(yaw=yaw, contacts=ON_TABLE))
    yaw[b] = np.pi / 2
    assert f"rotate_{colour}_block_left" in fired(BASE, make_state(yaw=yaw, contacts=ON_TABLE))
    yaw[b] = np.deg2rad(50)  # near miss: not past 60 degrees
    assert f"rotate_{colour}_block_left" not in fired(BASE, make_state(yaw=yaw, contacts=ON_TABLE))
    yaw[b] = np.pi / 2  # held in the air by the robot only: not resting
    held = {**ON_TABLE, b: [R]}
    assert f"rotate_{colour}_block_left" not in fired(BASE, make_state(yaw=yaw, contacts=held))


def _quat(r):
    """[3, 3] rotation -> (w, x, y, z) quaternion (r's trace > -1 here)."""
    w = np.sqrt(1.0 + np.trace(r)) / 2
    return np.array(
        [
            w,
            (r[2, 1] - r[1, 2]) / (4 * w),
            (r[0, 2] - r[2, 0]) / (4 * w),
            (r[1, 0] - r[0, 1]) / (4 * w),
        ]
    )


def _axis_rot(axis, deg):
    """Rotation by `deg` degrees about coordinate axis 0, 1 or 2 (x, y, z)."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i] = r[j, j] = c
    r[i, j], r[j, i] = -s, s
    return r


def test_rotate_tilt_limits_are_calvins_euler_angles_in_its_frame():
    """CALVIN's x is our -y: a left turn by 90 degrees with tilts of 29 degrees about our y and
    20 about our x (both under 30 in our frame) has roll -30.5 degrees in CALVIN's frame, so
    CALVIN rejects it; 15 and 10 degrees pass in both."""

    def turned(pitch, roll):
        r = _axis_rot(2, 90) @ _axis_rot(1, pitch) @ _axis_rot(0, roll)
        quat = np.tile([1.0, 0, 0, 0], (3, 1))
        quat[0] = _quat(r)
        return BASE._replace(block_quat=jnp.asarray(quat, jnp.float32))

    assert "rotate_red_block_left" not in fired(BASE, turned(29, 20))
    assert "rotate_red_block_left" in fired(BASE, turned(15, 10))


def test_push_right_is_minus_y_and_needs_support():
    assert "push_red_block_right" in fired(BASE, moved(0, [0, -0.11, 0]))
    assert "push_red_block_left" in fired(BASE, moved(0, [0, 0.11, 0]))
    assert fired(BASE, moved(0, [0, -0.09, 0])) == set()  # near miss
    lifted = moved(0, [0, -0.11, 0], contacts={0: [R], 1: [T], 2: [S]})
    assert "push_red_block_right" not in fired(BASE, lifted)


@pytest.mark.parametrize(
    "name,idx,delta",
    [
        ("move_slider_left", 0, 0.16),
        ("move_slider_right", 0, -0.16),
        ("open_drawer", 1, 0.13),
        ("close_drawer", 1, -0.13),
    ],
)
def test_slider_and_drawer(name, idx, delta):
    start_f = np.array([0.14, 0.11, 0, 0])
    now_f = start_f.copy()
    now_f[idx] += delta
    start = make_state(contacts=ON_TABLE, fixtures=start_f)
    assert fired(start, make_state(contacts=ON_TABLE, fixtures=now_f)) == {name}
    now_f[idx] = start_f[idx] + 0.9 * (0.15 if idx == 0 else 0.12) * np.sign(delta)
    assert fired(start, make_state(contacts=ON_TABLE, fixtures=now_f)) == set()


def test_lift_from_table_slider_drawer():
    assert fired(BASE, moved(1, [0, 0, 0.06], contacts={0: [T], 1: [R], 2: [S]})) == {
        "lift_blue_block_table"
    }
    # Still touching the table as well as the robot: not lifted.
    assert fired(BASE, moved(1, [0, 0, 0.06], contacts={0: [T], 1: [R, T], 2: [S]})) == set()
    assert "lift_pink_block_slider" in fired(
        BASE, moved(2, [0, 0, 0.035], contacts={0: [T], 1: [T], 2: [R]})
    )
    assert "lift_pink_block_slider" not in fired(
        BASE, moved(2, [0, 0, 0.025], contacts={0: [T], 1: [T], 2: [R]})
    )
    start = make_state(contacts={0: [DR], 1: [T], 2: [S]})
    now = make_state(
        pos=np.asarray(start.block_pos) + [[0, 0, 0.06], [0, 0, 0], [0, 0, 0]],
        contacts={0: [R], 1: [T], 2: [S]},
    )
    assert fired(start, now) == {"lift_red_block_drawer"}


def test_place_in_slider_and_drawer():
    start = make_state(contacts={0: [R], 1: [T], 2: [S]})
    assert "place_in_slider" in fired(start, make_state(contacts={0: [S], 1: [T], 2: [S]}))
    assert "place_in_drawer" in fired(start, make_state(contacts={0: [DR], 1: [T], 2: [S]}))
    # Still in the gripper: not placed.
    assert "place_in_slider" not in fired(start, make_state(contacts={0: [S, R], 1: [T], 2: [S]}))
    # Robot touched two blocks at the start: not a clean place.
    two = make_state(contacts={0: [R], 1: [R], 2: [S]})
    assert "place_in_slider" not in fired(two, make_state(contacts={0: [S], 1: [T], 2: [S]}))


def test_push_into_drawer():
    now = make_state(contacts={0: [DR], 1: [T], 2: [S]})
    assert "push_into_drawer" in fired(BASE, now)
    pushed_by_hand = make_state(contacts={0: [DR, R], 1: [T], 2: [S]})
    assert "push_into_drawer" not in fired(BASE, pushed_by_hand)


def test_stack_and_unstack():
    stacked = make_state(contacts={0: [T, BLOCK_CAT[1]], 1: [BLOCK_CAT[0]], 2: [S]})
    assert "stack_block" in fired(BASE, stacked)
    still_held = make_state(contacts={0: [T, BLOCK_CAT[1]], 1: [BLOCK_CAT[0], R], 2: [S]})
    assert "stack_block" not in fired(BASE, still_held)
    falling = make_state(contacts={0: [T, BLOCK_CAT[1]], 1: [BLOCK_CAT[0]], 2: [S]}, speed=1.5)
    assert "stack_block" not in fired(BASE, falling)
    assert "unstack_block" in fired(stacked, BASE)
    assert "unstack_block" not in fired(stacked, stacked)


@pytest.mark.parametrize("kind", ["lightbulb", "led"])
def test_lights(kind):
    off, on = (
        make_state(contacts=ON_TABLE),
        make_state(contacts=ON_TABLE, **{"bulb" if kind == "lightbulb" else "led": 1}),
    )
    assert fired(off, on) == {f"turn_on_{kind}"}
    assert fired(on, off) == {f"turn_off_{kind}"}
    assert fired(on, on) == set()


def test_success_by_traced_task_id():
    now = moved(0, [0, 0.11, 0])
    f = jax.jit(tasks.success)
    assert bool(f(TASK_INDEX["push_red_block_left"], BASE, now))
    assert not bool(f(TASK_INDEX["push_red_block_right"], BASE, now))


def test_contacts_from_the_simulator(env, world):
    """On a settled reset, table blocks touch the desk top and the shelf block the shelf."""
    ts = tasks.task_state(env, world)
    c = np.asarray(ts.contacts)
    assert c[0, T] and c[1, T] and c[2, S]
    assert not c[:, R].any()
    assert fired(ts, ts) == set()
