"""Hindsight segmentation of video rollouts (gr2jax/data/hindsight.py): pure NumPy, no simulator."""

import numpy as np
import pytest

from gr2jax.data.hindsight import Clip, achievement_clips, achievement_cuts

N_TASKS = 6


def flags(T, events):
    """bool [T, N_TASKS] with task ids `ids` true at step k for each (k, ids) in events."""
    a = np.zeros((T, N_TASKS), bool)
    for k, ids in events:
        a[k, list(ids)] = True
    return a


def clips(a, **kw):
    kw = {"min_len": 5, "max_len": 100, "settle": 0, "unachieved": "drop", **kw}
    return achievement_clips(a, **kw)


def test_cuts_exactly_at_achievements_and_captions_the_achieved_task():
    a = flags(60, [(20, [3]), (45, [1, 4])])
    np.testing.assert_array_equal(achievement_cuts(a), [20, 45])
    assert clips(a) == [Clip(0, 21, (3,), 20), Clip(20, 46, (1, 4), 45)]
    # One flag per step works too ([T] bool); step 0 never cuts (a segment's own start).
    b = np.zeros(30, bool)
    b[[0, 12]] = True
    assert clips(b) == [Clip(0, 13, (0,), 12)]


def test_settle_steps_stop_before_the_next_cut_and_the_rollout_end():
    a = flags(50, [(20, [2]), (40, [5]), (48, [0])])
    got = clips(a, settle=4, min_len=3)
    assert got == [
        Clip(0, 25, (2,), 20),  # 20 + 4 settle steps
        Clip(20, 45, (5,), 40),
        Clip(40, 50, (0,), 48),  # only 1 step left after 48
    ]
    close = flags(40, [(20, [1]), (22, [2])])
    # Settle stops at step 21 (22 is the next cut); the 3-step segment 20..22 is too short.
    assert clips(close, settle=5) == [Clip(0, 22, (1,), 20)]


def test_min_len_drops_short_segments_but_they_still_cut():
    a = flags(80, [(10, [1]), (40, [2])])
    assert clips(a, min_len=16) == [Clip(10, 41, (2,), 40)]  # 0..10 has 11 steps
    assert clips(a, min_len=11) == [Clip(0, 11, (1,), 10), Clip(10, 41, (2,), 40)]


def test_max_len_keeps_the_last_steps_before_the_achievement():
    a = flags(200, [(90, [4]), (150, [1])])
    got = clips(a, max_len=30, settle=2)
    assert got == [Clip(63, 93, (4,), 90), Clip(123, 153, (1,), 150)]
    assert all(c.hi - c.lo <= 30 and c.lo <= c.cut < c.hi for c in got)


def test_tail_and_unachieved_footage():
    a = flags(200, [(150, [3])])
    # drop: only the achievement (its last max_len steps); the tail 150..199 is dropped.
    assert clips(a, max_len=60, min_len=16) == [Clip(91, 151, (3,), 150)]
    # generic: the rest in pieces of <= max_len steps, each >= min_len, tasks () and cut None.
    got = clips(a, max_len=60, min_len=16, unachieved="generic")
    assert got == [
        Clip(0, 60, (), None),
        Clip(60, 91, (), None),  # the segment's start before its last 60 steps
        Clip(91, 151, (3,), 150),
        Clip(150, 200, (), None),  # the tail from the last cut
    ]
    short_tail = flags(160, [(150, [3])])
    assert clips(short_tail, max_len=200, min_len=16, unachieved="generic") == [
        Clip(0, 151, (3,), 150)  # tail 150..159 has 10 < 16 steps
    ]
    nothing = np.zeros((130, N_TASKS), bool)
    assert clips(nothing) == []
    assert clips(nothing, max_len=50, min_len=20, unachieved="generic") == [
        Clip(0, 50, (), None),
        Clip(50, 100, (), None),
        Clip(100, 130, (), None),
    ]
    assert clips(np.zeros((0, N_TASKS), bool), unachieved="generic") == []


def test_bad_arguments():
    a = flags(10, [])
    for kw in ({"min_len": 0}, {"min_len": 20, "max_len": 10}, {"settle": 100}, {"settle": -1}):
        with pytest.raises(ValueError, match="need 1 <= min_len <= max_len and 0 <= settle"):
            clips(a, **kw)
    with pytest.raises(ValueError, match="unachieved"):
        clips(a, unachieved="keep")
    with pytest.raises(ValueError, match="shape"):
        clips(np.zeros((2, 3, 4), bool))


def test_matches_the_devices_restart_rule_on_a_toy_oracle():
    """Flags made as the generator's rollout makes them (success against the segment's first
    state, the segment restarting after each achievement): every clip's task really was
    achieved relative to its segment start, exactly at the clip's cut and not before."""
    rng = np.random.default_rng(0)
    T, k = 300, 3
    state = np.cumsum(rng.integers(0, 2, (T, k)), axis=0)  # counters that only go up

    def success(start, now):  # task i: counter i rose by 7 since the start
        return now - start >= 7

    achieved, start = np.zeros((T, k), bool), 0
    for t in range(T):
        if t > start:
            achieved[t] = success(state[start], state[t])
            if achieved[t].any():
                start = t  # the next segment starts at the achievement step
    got = clips(achieved, min_len=1, max_len=1000)
    assert len(got) == len(achievement_cuts(achieved)) > 10
    seg_start = 0
    for c in got:
        assert c.lo == seg_start and c.hi == c.cut + 1
        hit = success(state[seg_start], state[c.cut])
        assert set(np.nonzero(hit)[0]) == set(c.tasks) and c.tasks
        assert not any(success(state[seg_start], state[t]).any() for t in range(c.lo, c.cut))
        seg_start = c.cut
