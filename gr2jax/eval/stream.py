"""CALVIN's sequences streamed through a fixed batch of worlds: a world whose sequence is over
takes the next one.

    result = stream_rollouts(world, policy, params, fresh, table, total=1000, worlds=500)
    result.scores        # [total] subtasks completed in a row, per sequence

`rollout.run_rollout` gives every sequence its own world and runs the batch until the last
sequence ends: a trained GR-2 XS at avg len 1.08 left 59% of the computed world-steps to
finished, frozen worlds (`one_lease_h100_20k/eval/`, 2 x 500 worlds). Here the scan is the
same (`rollout.make_step`: the execution rules, the stride waits, the bookkeeping), but between
chunks the host reads the worlds' bookkeeping, collects each finished sequence's score and
steps, and refills its world with the next sequence: a fresh env state from its layout
(`fresh`), its tasks, a new Book that begins at subtask 0 (the policy's history and the
execution buffer are cleared when it begins, as at every subtask). No world idles longer than
a chunk while sequences wait.

A refill lands at a chunk boundary (a multiple of `chunk_steps`), so with `chunk_steps` a
multiple of `stride:M`'s M a refilled sequence begins at once, on a prediction step. Recorded
worlds are never refilled: each keeps its first sequence, as in a one-batch evaluation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.eval.rollout import (
    MAX_STEPS,
    ExecRule,
    RolloutResult,
    World,
    finished_result,
    init_book,
    make_chunk_fn,
    make_step,
    rollout_init,
    scan_budget,
)
from gr2jax.rollout.policy import Policy, tree_where

# fresh(index int [W]) -> (env_state [W], task_ids int32 [W, L]): world w reset for sequence
# index[w]; an index of -1 is a world that is not refilled (any sequence's state will do).
Fresh = Callable[[np.ndarray], tuple]


def _refill(world: World, rs, mask, env_fresh):
    """The carry with the worlds in `mask` [W] on a fresh sequence: its env state, its current
    TaskState, and a Book that begins subtask 0 at the next step."""
    num_worlds, length = rs.book.subtask_steps.shape
    return rs._replace(
        env=tree_where(mask, env_fresh, rs.env),
        book=tree_where(mask, init_book(num_worlds, length), rs.book),
        now=tree_where(mask, world.task_state(env_fresh), rs.now),
    )


def stream_rollouts(
    world: World,
    policy: Policy,
    params,
    fresh: Fresh,
    instruction_table,
    *,
    total: int,
    worlds: int,
    rule: ExecRule | None = None,
    max_steps: int = MAX_STEPS,
    chunk_steps: int = 60,
    key=None,
    record: Sequence[int] = (),
    progress: bool = True,
    max_total_steps: int | None = None,
    programs: dict | None = None,
) -> RolloutResult:
    """`total` sequences through `worlds` worlds; sequence i's score is `scores[i]`.

    `record`: worlds (< worlds) recorded as in `rollout.run_rollout`; they run sequences
    0..len(record)-1 and are not refilled. `programs`: compiled programs kept across calls
    with the same world, policy and rule (keyed by the shapes and options)."""
    rule = ExecRule() if rule is None else rule
    if worlds < 1 or total < 1:
        raise ValueError(f"stream_rollouts: worlds={worlds} and total={total} must be >= 1")
    record = tuple(int(i) for i in record)
    keep = np.zeros(worlds, bool)  # recorded worlds: never refilled
    keep[list(record)] = True
    assign = np.where(np.arange(worlds) < total, np.arange(worlds), -1)  # world -> sequence
    queue = iter(range(min(worlds, total), total))
    scores = np.zeros(total, np.int64)
    collected, completed = 0, 0  # sequences over, and the subtasks they completed
    key = jax.random.PRNGKey(0) if key is None else key
    instruction_table = jnp.asarray(instruction_table, jnp.float32)

    t0 = time.perf_counter()
    env_state, task_ids = fresh(assign)
    task_ids = jnp.asarray(task_ids, jnp.int32)
    length = task_ids.shape[1]
    subtask_steps = np.zeros((total, length), np.int64)
    programs = {} if programs is None else programs
    shapes = ("stream", worlds, length, record, chunk_steps, max_steps, rule)
    if ("init", shapes) not in programs:
        programs["init", shapes] = jax.jit(lambda e, k, d: rollout_init(world, policy, e, k, d))
        programs["refill", shapes] = jax.jit(lambda rs, m, e: _refill(world, rs, m, e))
    rs = programs["init", shapes](env_state, key, jnp.asarray(assign < 0))
    if ("chunk", shapes) not in programs:
        step = make_step(world, policy, rule, max_steps=max_steps, record=record)
        chunk_fn = make_chunk_fn(step, chunk_steps, donate=jax.default_backend() != "cpu")
        programs["chunk", shapes] = chunk_fn.lower(
            params, rs, task_ids, instruction_table
        ).compile()
    compiled, refill = programs["chunk", shapes], programs["refill", shapes]
    compile_s = time.perf_counter() - t0

    # Every sequence could in the worst case run after the others, in the same world.
    budget = scan_budget(length, max_steps, rule) * math.ceil(total / worlds) + chunk_steps
    limit = budget if max_total_steps is None else max_total_steps
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"eval {policy.name}", unit="seq")
    frames = []
    t1 = time.perf_counter()
    steps_run = 0
    while steps_run < limit:
        rs, ys = compiled(params, rs, task_ids, instruction_table)
        steps_run += chunk_steps
        if record:
            frames.append(jax.device_get(ys))
        book = jax.device_get(rs.book)
        over = np.nonzero(book.done & (assign >= 0))[0]
        for w in over:
            scores[assign[w]] = book.subtask[w]
            subtask_steps[assign[w]] = book.subtask_steps[w]
            completed += int(book.subtask[w])
            assign[w] = -1
        collected += len(over)
        mask = np.zeros(worlds, bool)
        for w in over:
            if keep[w]:
                continue
            nxt = next(queue, None)
            if nxt is None:
                break
            assign[w], mask[w] = nxt, True
        if mask.any():
            env_fresh, tasks_fresh = fresh(np.where(mask, assign, -1))
            rs = refill(rs, jnp.asarray(mask), env_fresh)
            task_ids = jnp.where(jnp.asarray(mask)[:, None], jnp.asarray(tasks_fresh), task_ids)
        if bar is not None:
            bar.update(len(over))
            bar.set_postfix(avg_len=f"{completed / max(collected, 1):.2f}")
        if collected == total:
            break
    for w in np.nonzero(assign >= 0)[0]:  # cut short by max_total_steps: as they stand
        scores[assign[w]] = book.subtask[w]
        subtask_steps[assign[w]] = book.subtask_steps[w]
    run_s = time.perf_counter() - t1
    if bar is not None:
        bar.close()
    return finished_result(rs, scores, subtask_steps, world, compile_s, run_s, frames, record)
