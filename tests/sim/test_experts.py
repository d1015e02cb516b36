"""Scripted experts: representative tasks succeed from a fixed start, a chain runs, the expert
is jittable / vmappable over worlds doing different tasks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gr2jax  # noqa: F401
from gr2jax.sim import env as sim_env
from gr2jax.sim import experts
from gr2jax.sim.task_catalog import TASK_INDEX, TASK_NAMES


@pytest.fixture
def expert_report(script):
    return script("benchmarks/expert_report.py")


# Long rollouts: `make test` runs them at XLA optimization level 1, not 0 (see Makefile).
pytestmark = pytest.mark.long_programs

SINGLE = (
    "open_drawer",
    "turn_on_led",
    "lift_red_block_table",
    "move_slider_left",
    "rotate_red_block_left",
    "push_blue_block_right",
)
CHAIN = ("turn_on_led", "lift_red_block_table", "stack_block")
# Chains that failed before the experts handled what the previous subtask leaves behind, with
# the start (spec keywords) each needs:
CHAINS_AFTER = (
    # place_in_slider ends with the open fingers around the placed block: the next expert must
    # rise clear before it closes them (it used to pick the block up again and miss the lever).
    (
        ("lift_red_block_table", "place_in_slider", "turn_on_lightbulb"),
        dict(pink="slider_right"),
    ),
    # push_into_drawer needs the block untouched at its start: rotate must end released.
    (
        ("rotate_red_block_left", "push_into_drawer"),
        dict(blue="slider_right", pink="slider_left", drawer="open"),
    ),
    # unstack_block succeeds with the top block in the hand: the next expert sets it down on
    # the table instead of dropping it back onto the stack.
    (
        ("lift_red_block_table", "stack_block", "unstack_block", "push_blue_block_left"),
        dict(pink="slider_right"),
    ),
)
L_MAX = 4


def _spec(seed=3, **kw):
    """make_spec's default layout (LED and bulb off, door right, drawer closed, red and blue on
    the table, pink on the shelf's left spot) in variant D, with `kw` changed."""
    return sim_env.make_spec("D", seed=seed, **kw)


def _row(names):
    return [TASK_INDEX[n] for n in names] + [-1] * (L_MAX - len(names))


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def test_task_tables_cover_every_task():
    assert experts.TASK_FAMILY.shape == (len(TASK_NAMES),)
    assert set(experts.TASK_FAMILY.tolist()) == set(range(len(experts.FAMILIES)))
    assert experts.TASK_SIGN[TASK_INDEX["push_red_block_right"]] < 0  # right = -y
    assert experts.TASK_SIGN[TASK_INDEX["rotate_red_block_right"]] < 0  # right = -yaw
    assert experts.TASK_BLOCK[TASK_INDEX["lift_pink_block_slider"]] == 2


def test_feasible_starts_exist_for_every_task(expert_report):
    rng = np.random.default_rng(0)
    for name in TASK_NAMES:
        rows = expert_report.draw_starts(name, "A", 2, rng)
        assert len(rows) == 2 and rows[0][1][-1] == TASK_INDEX[name]


def test_expert_act_jits_and_vmaps_over_mixed_tasks(env):
    tids = jnp.array([TASK_INDEX[n] for n in ("open_drawer", "stack_block", "turn_off_led")])
    specs = _stack([_spec(s) for s in range(3)])
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 3), specs)
    init = jax.jit(jax.vmap(lambda s, t: experts.expert_init(env, s, t)))
    act = jax.jit(jax.vmap(lambda s, e, t: experts.expert_act(env, s, e, t)))
    es = init(state, tids)
    assert es.phase.shape == (3,) and es.plan.pos.shape == (3, experts.P, 3)
    action, es2 = act(state, es, tids)
    a = np.asarray(action)
    assert a.shape == (3, 7) and a.dtype == np.float32 and np.isfinite(a).all()
    assert np.all(np.abs(a) <= 1.0 + 1e-6)
    assert a[0, 6] > 0 and a[1, 6] < 0  # open for the drawer; stack keeps the (held) grip shut
    assert not np.asarray(experts.expert_done(es2)).any()


def test_single_tasks_and_chains_succeed(env):
    """One jitted, vmapped run_chain (lax.scan): six single tasks, one 3-task chain and the
    CHAINS_AFTER chains (the robot is not reset between subtasks)."""
    rows = [_row([n]) for n in SINGLE] + [_row(CHAIN)] + [_row(c) for c, _ in CHAINS_AFTER]
    ids = jnp.asarray(rows, jnp.int32)
    specs = _stack([_spec()] * (len(SINGLE) + 1) + [_spec(**kw) for _, kw in CHAINS_AFTER])
    keys = jax.random.split(jax.random.PRNGKey(1), len(rows))
    run = jax.jit(
        jax.vmap(lambda k, s, t: experts.run_chain(env, k, s, t, max_steps=240, total_steps=480))
    )
    ok = np.asarray(run(keys, specs, ids))
    for i, name in enumerate(SINGLE):
        assert ok[i, 0], f"{name} failed"
    assert ok[len(SINGLE)].all(), f"chain {CHAIN}: {ok[len(SINGLE)]}"
    for j, (chain, kw) in enumerate(CHAINS_AFTER):
        got = ok[len(SINGLE) + 1 + j]
        assert got.all(), f"chain {chain} from {kw}: {got}"


@pytest.mark.slow
def test_expert_report_small_batch(env, expert_report):
    per, _ = expert_report.evaluate(
        env, ["close_drawer", "place_in_slider", "unstack_block"], ["B"], 2, max_steps=360
    )
    assert all(per[t]["B"]["rate"] == 1.0 for t in per), per
