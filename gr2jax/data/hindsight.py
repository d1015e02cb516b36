"""Hindsight segmentation of an action-free rollout into captioned clips (host side, NumPy only).

CALVIN labels its play data this way: every time the oracle reports a task newly achieved, the
footage since the previous achievement is one clip of that task. `gr2jax.data.generate` records,
for each step of a video rollout, `tasks.success_all(segment start state, state)` where the
segment start is the rollout's first step or the step of the previous achievement (the device
restarts the segment there), and cuts the rollout with `achievement_clips`:

    clips = achievement_clips(achieved, min_len=16, max_len=120, settle=4, unachieved="drop")
    for c in clips:                       # in time order
        frames[c.lo:c.hi], c.tasks        # tasks: the ids achieved at step c.cut ((): generic)

Rows are consecutive control steps counted from the rollout's start (a record's `t`).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np


class Clip(NamedTuple):
    """Steps lo .. hi-1 of a rollout. `cut` is the achievement step (None: unachieved footage)."""

    lo: int
    hi: int
    tasks: tuple[int, ...]  # task ids true at step `cut` (empty for unachieved footage)
    cut: int | None


def achievement_cuts(achieved: np.ndarray) -> np.ndarray:
    """The steps where some task was achieved: int [n], increasing.

    `achieved` is bool [T, n_tasks] (or [T] for a single flag). Step 0 is the first segment's
    own start and is never a cut (nothing can be achieved relative to itself).
    """
    a = np.asarray(achieved, bool)
    any_ = a.any(axis=tuple(range(1, a.ndim))) if a.ndim > 1 else a.copy()
    if len(any_):
        any_[0] = False
    return np.nonzero(any_)[0]


def _split(lo: int, hi: int, max_len: int, min_len: int) -> list[Clip]:
    """[lo, hi) as consecutive pieces of max_len steps; pieces shorter than min_len dropped."""
    out = []
    for a in range(lo, hi, max_len):
        b = min(a + max_len, hi)
        if b - a >= min_len:
            out.append(Clip(a, b, (), None))
    return out


def achievement_clips(
    achieved: np.ndarray,
    *,
    min_len: int,
    max_len: int,
    settle: int = 0,
    unachieved: Literal["drop", "generic"] = "drop",
) -> list[Clip]:
    """Cut one rollout at its achievement steps (`achievement_cuts`); the clips to write.

    achieved: bool [T, n_tasks], row t = which tasks hold at step t relative to the state at
    the start of t's segment (step 0, or the previous cut: a cut step ends one segment and is
    the first step of the next).

    For the cut at step k of the segment starting at step s (s = previous cut, or 0):
    - the segment is dropped when it has fewer than `min_len` steps up to the achievement
      (k - s + 1 < min_len: too little of the task is shown);
    - otherwise the clip ends `settle` steps after k (never reaching the next cut, nor past the
      rollout's end) and holds at most `max_len` steps (the last ones: the clip shows the task
      being done); its tasks are those true at step k.
    Footage not in any achieved clip (the tail from the last cut, or the whole rollout when
    nothing was achieved, and the start of a segment longer than max_len) is dropped with
    unachieved="drop"; with "generic" it is cut into consecutive pieces of at most `max_len`
    steps, each of at least `min_len`, returned with tasks () and cut None.
    Clips are in time order of their first step. Consecutive clips may share steps: a cut step
    ends one segment and starts the next, and settle steps belong to the next segment too.
    """
    a = np.asarray(achieved, bool)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"achieved: expected bool [T, n_tasks], got shape {a.shape}")
    if not 1 <= min_len <= max_len or not 0 <= settle < max_len:
        raise ValueError(
            f"need 1 <= min_len <= max_len and 0 <= settle < max_len, got min_len={min_len}, "
            f"max_len={max_len}, settle={settle}"
        )
    if unachieved not in ("drop", "generic"):
        raise ValueError(f"unachieved={unachieved!r}: expected 'drop' or 'generic'")
    n = len(a)
    cuts = achievement_cuts(a)
    clips: list[Clip] = []
    start = 0
    for i, k in enumerate(cuts):
        k = int(k)
        limit = int(cuts[i + 1]) - 1 if i + 1 < len(cuts) else n - 1
        if k - start + 1 >= min_len:
            hi = min(k + settle, limit) + 1
            lo = max(start, hi - max_len)
            clips.append(Clip(lo, hi, tuple(int(j) for j in np.nonzero(a[k])[0]), k))
            if unachieved == "generic":
                clips.extend(_split(start, lo, max_len, min_len))
        start = k
    if unachieved == "generic":
        clips.extend(_split(start, n, max_len, min_len))
    return sorted(clips, key=lambda c: (c.lo, c.hi))
