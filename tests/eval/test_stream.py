"""Sequences streamed through fewer worlds (gr2jax/eval/stream.py) on the toy world of
test_rollout.py: every sequence gets the score and steps it gets in a world of its own, the
policy's history is cleared when a refilled sequence begins, recorded worlds keep their first
sequence, and the batch finishes in fewer control steps than the same worlds run in parts."""

import jax.numpy as jnp
import numpy as np
import pytest
from test_rollout import counter_policy, fn_policy, run_toy, stride_policy, toy_state, toy_world

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.eval import stream
from gr2jax.eval.rollout import ExecRule
from gr2jax.sim.task_catalog import TASK_NAMES

BAD = 7  # the task no policy here can do
# Seven sequences that fail at different subtasks (scores 5, 2, 0, 4, 5, 1, 3).
TASKS = np.array(
    [
        [0, 1, 2, 3, 4],
        [0, 1, 7, 2, 3],
        [7, 0, 1, 2, 3],
        [0, 1, 2, 3, 7],
        [4, 3, 2, 1, 0],
        [2, 7, 0, 1, 3],
        [1, 2, 3, 7, 0],
    ],
    np.int32,
)


def skip_bad():
    return fn_policy(lambda t: jnp.where(t == BAD, 0.0, 1.0))


def run_stream(policy, worlds, tasks=TASKS, max_steps=6, chunk_steps=4, **kw):
    fresh_calls = []

    def fresh(index):
        fresh_calls.append(np.asarray(index).copy())
        return toy_state(worlds), tasks[np.maximum(index, 0)]

    res = stream.stream_rollouts(
        toy_world(),
        policy,
        None,
        fresh,
        np.zeros((len(TASK_NAMES), 1)),
        total=len(tasks),
        worlds=worlds,
        max_steps=max_steps,
        chunk_steps=chunk_steps,
        progress=False,
        **kw,
    )
    return res, fresh_calls


@pytest.mark.parametrize("worlds", [1, 3, 7, 9])
def test_each_sequence_scores_as_in_a_world_of_its_own(worlds):
    alone = run_toy(skip_bad(), tasks=TASKS, max_steps=6, chunk_steps=4)
    res, calls = run_stream(skip_bad(), worlds)
    np.testing.assert_array_equal(alone.scores, [5, 2, 0, 4, 5, 1, 3])
    np.testing.assert_array_equal(res.scores, alone.scores)
    np.testing.assert_array_equal(res.subtask_steps, alone.subtask_steps)
    # Each sequence was reset once, in exactly one world.
    started = np.concatenate([c[c >= 0] for c in calls])
    assert sorted(started.tolist()) == list(range(len(TASKS)))
    assert res.num_worlds == worlds and res.active_control_steps == alone.active_control_steps


def test_streaming_takes_fewer_steps_than_the_same_worlds_in_parts():
    res, _ = run_stream(skip_bad(), worlds=3)
    parts = [
        run_toy(skip_bad(), tasks=TASKS[a : a + 3], max_steps=6, chunk_steps=4) for a in (0, 3, 6)
    ]
    assert res.steps < sum(p.steps for p in parts)


def test_a_refilled_sequence_begins_with_a_cleared_history():
    # counter_policy moves only on the 3rd step since its last reset.
    res, _ = run_stream(counter_policy(), worlds=2, tasks=TASKS[[0, 4, 0]], chunk_steps=5)
    np.testing.assert_array_equal(res.scores, [5, 5, 5])
    np.testing.assert_array_equal(res.subtask_steps, np.full((3, 5), 3))


def test_stride_waits_are_kept_and_refills_begin_on_prediction_steps():
    rule = ExecRule("stride", m=2)
    alone = run_toy(stride_policy(), tasks=TASKS[:5], max_steps=6, chunk_steps=4, rule=rule)
    res, _ = run_stream(stride_policy(), worlds=2, tasks=TASKS[:5], rule=rule)
    np.testing.assert_array_equal(res.scores, alone.scores)
    np.testing.assert_array_equal(res.subtask_steps, alone.subtask_steps)


def test_recorded_worlds_keep_their_first_sequence():
    res, calls = run_stream(skip_bad(), worlds=3, record=(0,), chunk_steps=4)
    rec = res.recording
    assert rec["task"].shape[1] == 1
    began = rec["task"][rec["begin"][:, 0], 0]
    np.testing.assert_array_equal(began, TASKS[0])  # sequence 0's five subtasks, nothing after
    assert all(c[0] == -1 for c in calls[1:])  # world 0 was never reset again
    assert res.scores.tolist() == [5, 2, 0, 4, 5, 1, 3]


def test_max_total_steps_stops_with_every_sequence_as_it_stands():
    res, _ = run_stream(skip_bad(), worlds=2, max_total_steps=4, chunk_steps=4)
    assert res.steps == 4
    assert res.scores[0] == 4 and res.scores[1] == 2  # 4 steps: four and two subtasks done
    assert (res.scores[2:] == 0).all()  # never started


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="worlds=0"):
        run_stream(skip_bad(), worlds=0)
