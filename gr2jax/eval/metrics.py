"""CALVIN's metrics from per-sequence scores (subtasks completed in a row, 0..5).

success rate of k tasks in a row (k = 1..5) = fraction of sequences with score >= k;
average length = mean score. Per task: a sequence attempts its subtask j when score >= j and
completes it when score > j (it stops at its first failure).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gr2jax.sim.task_catalog import TASK_NAMES

SEQUENCE_LENGTH = 5


def success_rates(scores, length: int = SEQUENCE_LENGTH) -> list[float]:
    """[rate of >= 1, ..., rate of >= length] tasks in a row."""
    s = np.asarray(scores)
    if s.size == 0:
        return [0.0] * length
    return [float(np.mean(s >= k)) for k in range(1, length + 1)]


def average_length(scores) -> float:
    s = np.asarray(scores)
    return float(s.mean()) if s.size else 0.0


def per_task(
    scores, sequences: Sequence[Sequence[str]], subtask_steps=None
) -> dict[str, dict[str, float]]:
    """task -> {attempts, successes, rate, mean_steps (of its successes)}; tasks never tried
    are left out. `sequences`: the 5 task names of each sequence; subtask_steps [N, L]."""
    attempts: dict[str, int] = {}
    successes: dict[str, int] = {}
    steps: dict[str, list[int]] = {}
    for i, (score, tasks) in enumerate(zip(np.asarray(scores), sequences, strict=True)):
        for j, task in enumerate(tasks):
            if j > score:
                break
            attempts[task] = attempts.get(task, 0) + 1
            if j < score:
                successes[task] = successes.get(task, 0) + 1
                if subtask_steps is not None:
                    steps.setdefault(task, []).append(int(subtask_steps[i][j]))
    out = {}
    for task in TASK_NAMES:
        if task not in attempts:
            continue
        n, k = attempts[task], successes.get(task, 0)
        out[task] = {"attempts": n, "successes": k, "rate": k / n}
        if task in steps:
            out[task]["mean_steps"] = float(np.mean(steps[task]))
    return out


def summarize(scores, sequences=None, subtask_steps=None, length: int = SEQUENCE_LENGTH) -> dict:
    """{"n", "success_rates" {"1".."5"}, "avg_len", "score_counts" [0..5], "per_task"}."""
    s = np.asarray(scores, int)
    out = {
        "n": int(s.size),
        "success_rates": {
            str(k): r for k, r in zip(range(1, length + 1), success_rates(s, length), strict=True)
        },
        "avg_len": average_length(s),
        "score_counts": np.bincount(s, minlength=length + 1).tolist() if s.size else [],
    }
    if sequences is not None:
        out["per_task"] = per_task(s, sequences, subtask_steps)
    return out
