"""The order rollouts start in sets the engine's tail (gr2jax/data/plan.py longest_first): on
the engine's own refill loop, with a stand-in world where each rollout takes the expert's
expected steps for its tasks (EXPERT_STEPS, with a spread like the measured one), 20,000
demonstrations at 2,048 worlds x 32 steps need fewer chunks when the singles start longest
expected first than in plan order (the chains first either way)."""

import numpy as np
from test_engine import FakeRunner, Track

from gr2jax.data import generate as gen
from gr2jax.data.plan import expected_steps, longest_first
from gr2jax.rollout import engine


def _chunks(order, steps, batch=2048, chunk=32):
    def inputs(rids):  # each world's rollout id (a track's `rollout`), None: empty
        rid = np.array([-1 if r is None else r for r in rids], np.int32)
        length = np.array([0 if r is None else steps[r] for r in rids], np.int32)
        return rid, length

    timing = {}
    engine.run_rollouts(
        FakeRunner(batch, chunk),
        order,
        inputs,
        lambda r: Track(r.rid, []),
        lambda track: None,
        timing=timing,
    )
    return timing["chunks"], timing["busy_per_chunk"]


def test_the_longest_expected_first_shortens_the_tail():
    cfg = gen.with_demo_count(gen.get_data_config("large"), 20000)
    plan = gen.plan_demos(cfg)
    assert {r.kind for r in plan} == {"single", "chain"}
    rng = np.random.default_rng(0)  # the spread of a task's length over starts (p99 ~2x mean)
    steps = {r.rid: max(1, int(expected_steps(r) * rng.lognormal(0, 0.25))) for r in plan}
    chains_first = sorted(plan, key=lambda r: -len(r.tasks))  # the order before
    started = longest_first(plan)
    assert [len(r.tasks) for r in started] == [len(r.tasks) for r in chains_first]
    before, busy_before = _chunks(chains_first, steps)
    after, busy_after = _chunks(started, steps)
    live = sum(steps.values())
    assert sum(busy_after) * 32 >= live  # every step ran
    assert after <= before - 3, (before, after, busy_before[-8:], busy_after[-8:])
    # The singles' expected lengths fall along the order: the shortest start last.
    singles = [expected_steps(r) for r in started if r.kind == "single"]
    assert singles == sorted(singles, reverse=True)
