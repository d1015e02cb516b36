"""CALVIN's 1000 evaluation sequences, regenerated bit-for-bit from its rules.

Published CALVIN numbers are averages over one fixed list of 1000 (initial state, 5 tasks)
pairs. CALVIN does not ship that list; it regenerates it on every evaluation from a symbolic
planner and numpy's legacy RNG (``calvin_agent/evaluation/multistep_sequences.py``,
``get_sequences``). To make our numbers read the same we must rebuild the very same list, so
this module follows that generator step by step (the rules are in the shared reference
calvin.md):

1. the 192 symbolic initial states, in ``itertools.product`` order;
2. ``np.array_split`` of ``n`` over them (the first ``n % 192`` states get one extra sequence);
3. per state ``i``, a legacy RNG seeded with ``i`` draws 5 distinct task names until the draw is
   valid (each task has exactly one precondition branch that holds, 5 distinct categories);
4. pairs are shuffled with a legacy RNG seeded with 0.

We use ``np.random.RandomState(seed)`` instead of reseeding the global RNG: it produces the same
stream as ``np.random.seed(seed)`` followed by module-level calls, without touching global state
(CALVIN itself restores the global state afterwards with ``temp_seed``, and its per-state draws
run in worker processes, so the final shuffle starts from a fresh seed-0 stream either way).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from gr2jax.sim.task_catalog import BLOCK_COLOURS, TASK_NAMES, task_category

SEQUENCE_LENGTH = 5
DEFAULT_NUM_SEQUENCES = 1000

# Key order and value order matter: they fix the order of the Cartesian product, hence which
# state gets seed i and which states get the extra sequence from array_split.
INITIAL_STATE_VALUES: dict[str, tuple] = {
    "led": (0, 1),
    "lightbulb": (0, 1),
    "slider": ("right", "left"),
    "drawer": ("closed", "open"),
    "red_block": ("table", "slider_right", "slider_left"),
    "blue_block": ("table", "slider_right", "slider_left"),
    "pink_block": ("table", "slider_right", "slider_left"),
    "grasped": (0,),
}
BLOCK_KEYS: tuple[str, ...] = tuple(f"{c}_block" for c in BLOCK_COLOURS)
SLIDER_SPOTS: tuple[str, ...] = ("slider_right", "slider_left")

# A branch is (condition, effect). A condition value that is a tuple means "any of these" (CALVIN
# writes it as a list); anything else must match exactly.
Branch = tuple[Mapping[str, object], Mapping[str, object]]
State = dict[str, object]
_FrozenState = tuple[tuple[str, object], ...]  # a State as a hashable, cacheable tuple


# --------------------------------------------------------------------------------------------
# The precondition -> effect table
# --------------------------------------------------------------------------------------------


def _free(**condition: object) -> dict[str, object]:
    """Condition plus "hand empty": every task except place/stack needs a free gripper."""
    return {**condition, "grasped": 0}


def _block_stays_on_table(block: str) -> list[Branch]:
    """rotate/push: the block must be on the table, and it stays there (state unchanged)."""
    return [(_free(**{block: "table"}), {block: "table"})]


def _lift(block: str, where: str) -> list[Branch]:
    """lift_c_block_{table,slider,drawer}: pick the block up from its support."""
    grab = {block: "grasped", "grasped": 1}
    if where == "table":
        return [(_free(**{block: "table"}), grab)]
    if where == "drawer":
        return [(_free(**{block: "drawer", "drawer": "open"}), grab)]
    # A block is reachable in the slider only on the side the door does not cover.
    return [
        (_free(**{block: "slider_left", "slider": "right"}), grab),
        (_free(**{block: "slider_right", "slider": "left"}), grab),
    ]


def _place_in_slider() -> list[Branch]:
    """The grasped block goes to the open (uncovered) side of the slider: one branch per pair."""
    return [
        ({block: "grasped", "slider": side, "grasped": 1}, {block: f"slider_{side}", "grasped": 0})
        for block in BLOCK_KEYS
        for side in ("right", "left")
    ]


def _place_in_drawer() -> list[Branch]:
    """The grasped block goes into the open drawer."""
    return [
        ({block: "grasped", "drawer": "open", "grasped": 1}, {block: "drawer", "grasped": 0})
        for block in BLOCK_KEYS
    ]


def _ordered_block_pairs() -> list[tuple[str, str]]:
    """(top, bottom) pairs in CALVIN's order: red/blue, red/pink, blue/red, ..."""
    return [(a, b) for a in BLOCK_KEYS for b in BLOCK_KEYS if a != b]


def _stack() -> list[Branch]:
    """The grasped block goes on top of a block that lies on the table."""
    return [
        (
            {top: "grasped", bottom: "table", "grasped": 1},
            {top: "stacked_top", bottom: "stacked_bottom", "grasped": 0},
        )
        for top, bottom in _ordered_block_pairs()
    ]


def _unstack() -> list[Branch]:
    """Taking the top block off a stack puts both blocks back on the table."""
    return [
        (
            _free(**{top: "stacked_top", bottom: "stacked_bottom"}),
            {top: "table", bottom: "table"},
        )
        for top, bottom in _ordered_block_pairs()
    ]


def _push_into_drawer() -> list[Branch]:
    """Only unambiguous when exactly one block is on the table and the others are in the slider."""
    branches: list[Branch] = []
    for block in BLOCK_KEYS:
        others = {o: SLIDER_SPOTS for o in BLOCK_KEYS if o != block}
        branches.append(
            (_free(**{block: "table", **others, "drawer": "open"}), {block: "drawer", "grasped": 0})
        )
    return branches


def _toggle(key: str, before: object, after: object) -> list[Branch]:
    """Articulated objects and lights: a single branch from one value to the other."""
    return [(_free(**{key: before}), {key: after})]


def _branches_for(task: str) -> list[Branch]:
    """Dispatch a task name to its branch builder; names follow CALVIN's naming scheme."""
    parts = task.split("_")
    fixed = {
        "move_slider_left": lambda: _toggle("slider", "right", "left"),
        "move_slider_right": lambda: _toggle("slider", "left", "right"),
        "open_drawer": lambda: _toggle("drawer", "closed", "open"),
        "close_drawer": lambda: _toggle("drawer", "open", "closed"),
        "turn_on_lightbulb": lambda: _toggle("lightbulb", 0, 1),
        "turn_off_lightbulb": lambda: _toggle("lightbulb", 1, 0),
        "turn_on_led": lambda: _toggle("led", 0, 1),
        "turn_off_led": lambda: _toggle("led", 1, 0),
        "place_in_slider": _place_in_slider,
        "place_in_drawer": _place_in_drawer,
        "stack_block": _stack,
        "unstack_block": _unstack,
        "push_into_drawer": _push_into_drawer,
    }
    if task in fixed:
        return fixed[task]()
    if parts[0] in ("rotate", "push"):  # rotate_c_block_dir / push_c_block_dir
        return _block_stays_on_table(f"{parts[1]}_block")
    if parts[0] == "lift":  # lift_c_block_where
        return _lift(f"{parts[1]}_block", parts[3])
    raise KeyError(f"no precondition table for task {task!r}")


TASK_BRANCHES: dict[str, tuple[Branch, ...]] = {t: tuple(_branches_for(t)) for t in TASK_NAMES}


# --------------------------------------------------------------------------------------------
# Symbolic planning
# --------------------------------------------------------------------------------------------


def _holds(state: Mapping[str, object], condition: Mapping[str, object]) -> bool:
    """A condition holds when every key matches (a tuple value means "one of")."""
    for key, want in condition.items():
        have = state[key]
        if isinstance(want, tuple):
            if have not in want:
                return False
        elif have != want:
            return False
    return True


def matching_branches(state: Mapping[str, object], task: str) -> list[Branch]:
    """All branches of ``task`` whose precondition holds in ``state`` (valid iff exactly one)."""
    if task not in TASK_BRANCHES:
        raise KeyError(f"unknown task {task!r}; expected one of {', '.join(TASK_NAMES)}")
    return [branch for branch in TASK_BRANCHES[task] if _holds(state, branch[0])]


def apply_task(state: Mapping[str, object], task: str) -> State:
    """The symbolic state after ``task`` succeeds; ``state`` itself is left untouched.

    Raises ValueError when the task is not applicable or ambiguous: a sequence whose next
    subtask has zero or several matching branches is exactly what the generator rejects.
    """
    branches = matching_branches(state, task)
    if len(branches) != 1:
        raise ValueError(
            f"task {task!r} needs exactly one precondition branch to hold in state "
            f"{dict(state)}, but {len(branches)} do"
        )
    return {**state, **branches[0][1]}


def is_valid_sequence(state: Mapping[str, object], tasks: Sequence[str]) -> bool:
    """CALVIN's ``check_sequence``: every step unambiguous, and no category repeated."""
    for task in tasks:
        branches = matching_branches(state, task)
        if len(branches) != 1:
            return False
        state = {**state, **branches[0][1]}
    categories = [task_category(t) for t in tasks]
    return len(set(categories)) == len(categories)


def replay(state: Mapping[str, object], tasks: Iterable[str]) -> list[State]:
    """The states after each task of a sequence (raises on an invalid step)."""
    states = []
    for task in tasks:
        state = apply_task(state, task)
        states.append(state)
    return states


# --------------------------------------------------------------------------------------------
# The generator
# --------------------------------------------------------------------------------------------


def _is_initial_layout(values: tuple) -> bool:
    """1 or 2 blocks on the table and at most one block on each slider side."""
    return (
        values.count("table") in (1, 2)
        and values.count("slider_right") < 2
        and values.count("slider_left") < 2
    )


@functools.cache
def _initial_states() -> tuple[_FrozenState, ...]:
    """Hashable form of the initial states, computed once."""
    combos = itertools.product(*INITIAL_STATE_VALUES.values())
    return tuple(
        tuple(zip(INITIAL_STATE_VALUES, v, strict=True)) for v in combos if _is_initial_layout(v)
    )


def symbolic_initial_states() -> list[State]:
    """CALVIN's 192 symbolic initial states, in generation order (fresh dicts each call)."""
    return [dict(items) for items in _initial_states()]


# One legacy ``choice(34 names, size=5, replace=False)`` is ``permutation(34)[:5]``: a
# Fisher-Yates shuffle of arange(34) that, for i = 33 down to 1, swaps position i with a
# position j drawn uniformly from [0, i] by masked rejection sampling of 32-bit words.
_NUM_TASKS = len(TASK_NAMES)
_SWAP_BOUNDS = np.arange(_NUM_TASKS - 1, 0, -1)
_CATEGORY_OF = np.array([task_category(t) for t in TASK_NAMES])
_DRAWS_PER_CHUNK = 4096
_SWAP_UPPER = np.tile(_SWAP_BOUNDS + 1, _DRAWS_PER_CHUNK)


def _legacy_choice_swaps(rng: np.random.RandomState) -> np.ndarray:
    """The swaps of the next ``_DRAWS_PER_CHUNK`` ``rng.choice(TASK_NAMES, 5, replace=False)``:
    int8 (stage, draw), stage s swapping position ``_SWAP_BOUNDS[s]`` with the value given.

    Why not call ``choice`` in a loop: a state needs ~36000 draws on average (about 1 in 7000 is
    valid), ~7 million in all, and per-call overhead made that take minutes. The legacy
    ``randint`` with an array of upper bounds draws each j with the same masked rejection
    sampling as the shuffle, consuming the same 32-bit words, so one call yields every swap of
    a chunk of shuffles. Equality with the literal ``np.random.seed``/``np.random.choice`` loop
    is tested in tests/eval/.
    """
    swaps = rng.randint(0, _SWAP_UPPER, dtype=np.int64).reshape(_DRAWS_PER_CHUNK, -1)
    return np.ascontiguousarray(swaps.T.astype(np.int8))


def _trace_heads(swaps: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Task indices at output `positions` [P] of the shuffles of `swaps` (stage, draw): [draw, P].

    Where did the value at output position p come from? Undo the swaps last-to-first; since
    the shuffle starts from arange, the origin position is the task index. A swap of i and j
    moves i -> j and j -> i: origin += (j - i) * ([origin == i] - [origin == j]).
    """
    origin = np.repeat(positions.astype(np.int8)[:, None], swaps.shape[1], 1)
    for stage in range(len(_SWAP_BOUNDS) - 1, -1, -1):
        i, j = np.int8(_SWAP_BOUNDS[stage]), swaps[stage]
        origin += (j - i) * ((origin == i).view(np.int8) - (origin == j).view(np.int8))
    return origin.T.astype(np.int64)


def _legacy_choice_heads(rng: np.random.RandomState) -> np.ndarray:
    """Task indices of the next ``_DRAWS_PER_CHUNK`` ``rng.choice(TASK_NAMES, 5, replace=False)``:
    int array of shape (_DRAWS_PER_CHUNK, 5)."""
    return _trace_heads(_legacy_choice_swaps(rng), np.arange(SEQUENCE_LENGTH))


def _pair_table(state: Mapping[str, object]) -> np.ndarray:
    """(34, 34) bools: can task a then task b open a valid sequence from ``state``?

    A vectorised necessary condition that rejects nearly all draws before the exact check.
    """
    table = np.zeros((_NUM_TASKS, _NUM_TASKS), dtype=bool)
    for a, first in enumerate(TASK_NAMES):
        branches = matching_branches(state, first)
        if len(branches) != 1:
            continue
        after = {**state, **branches[0][1]}
        for b, second in enumerate(TASK_NAMES):
            table[a, b] = (
                _CATEGORY_OF[a] != _CATEGORY_OF[b] and len(matching_branches(after, second)) == 1
            )
    return table


def _plausible_heads(pairs_ok: np.ndarray, swaps: np.ndarray) -> np.ndarray:
    """[M, 5] task indices of the draws of `swaps` whose first two tasks fit and whose 5
    categories are distinct, in draw order. The first two are traced for every draw and the
    other three only for those whose pair fits (a few percent): the tracing is the cost."""
    first = _trace_heads(swaps, np.arange(2))
    fits = pairs_ok[first[:, 0], first[:, 1]]
    heads = np.concatenate([first[fits], _trace_heads(swaps[:, fits], np.arange(2, 5))], 1)
    cats = np.sort(_CATEGORY_OF[heads], axis=1)
    return heads[np.all(np.diff(cats, axis=1) != 0, axis=1)]


def _draw_sequences(state: Mapping[str, object], count: int, seed: int) -> list[tuple[str, ...]]:
    """CALVIN's ``get_sequences_for_state2``: the first ``count`` valid draws of a seeded RNG.

    Duplicates are kept (CALVIN does not filter them). Draws are made in chunks; RNG state left
    unused after the last needed draw does not matter, as every state has its own seed.
    """
    rng = np.random.RandomState(seed)
    pairs_ok = _pair_table(state)
    found: list[tuple[str, ...]] = []
    while len(found) < count:
        for row in _plausible_heads(pairs_ok, _legacy_choice_swaps(rng)).tolist():
            draw = tuple(TASK_NAMES[k] for k in row)
            if is_valid_sequence(state, draw):
                found.append(draw)
                if len(found) == count:
                    break
    return found


def sequences_per_state(n: int, num_states: int) -> list[int]:
    """How ``np.array_split(range(n), num_states)`` divides ``n`` sequences over the states."""
    return [len(part) for part in np.array_split(np.arange(n), num_states)]


@functools.cache
def _cached_sequences(n: int) -> tuple[tuple[_FrozenState, tuple[str, ...]], ...]:
    """The full list for ``n`` sequences in hashable form; it takes seconds, so build it once."""
    states = _initial_states()
    pairs = []
    for seed, (state, count) in enumerate(
        zip(states, sequences_per_state(n, len(states)), strict=True)
    ):
        pairs.extend((state, tasks) for tasks in _draw_sequences(dict(state), count, seed))
    # CALVIN shuffles a Python list in place; the legacy shuffle's permutation depends only on
    # the list length, so shuffling our list gives the same order.
    np.random.RandomState(0).shuffle(pairs)
    return tuple(pairs)


def evaluation_sequences(n: int = DEFAULT_NUM_SEQUENCES) -> list[tuple[State, tuple[str, ...]]]:
    """CALVIN's evaluation list: ``n`` pairs of (symbolic initial state, 5 task names).

    ``n=1000`` is the benchmark. Each call returns fresh state dicts, so callers may mutate them
    without corrupting the cache.
    """
    if n < 0:
        raise ValueError(f"n must be non-negative, got {n}")
    return [(dict(state), tasks) for state, tasks in _cached_sequences(n)]
