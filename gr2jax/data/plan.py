"""Symbolic planning: which layouts and tasks each rollout of a generation performs (a pure
function of the config), and the order they start on the engine."""

from __future__ import annotations

import functools
import itertools
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from gr2jax.config import ConfigError
from gr2jax.data.datagen_config import (
    _STREAM_DEMOS,
    _STREAM_VIDEO,
    DataConfig,
    GenerationError,
)
from gr2jax.eval import sequences
from gr2jax.sim.task_catalog import TASK_NAMES, task_category

# ------------------------------------------------------------------------------------------
# Symbolic planning: which layouts and tasks to roll out

BLOCK_KEYS = sequences.BLOCK_KEYS
_PLACES = ("table", "slider_right", "slider_left", "drawer")  # what env.make_spec can lay out


@functools.cache
def resettable_states() -> tuple[tuple[tuple[str, object], ...], ...]:
    """Every symbolic state env.reset can lay out (hand empty), frozen for caching.

    CALVIN's initial-state keys; blocks on the table (up to 3 slots), in either shelf spot (at
    most one each) or in the drawer (at most one, open or closed). A superset of CALVIN's 192.
    """
    keys = ("led", "lightbulb", "slider", "drawer", *BLOCK_KEYS)
    out = []
    for values in itertools.product(
        (0, 1), (0, 1), ("right", "left"), ("closed", "open"), _PLACES, _PLACES, _PLACES
    ):
        blocks = values[4:]
        if any(blocks.count(p) > 1 for p in ("slider_right", "slider_left", "drawer")):
            continue
        out.append(tuple(zip(keys, values, strict=True)) + (("grasped", 0),))
    return tuple(out)


def _applicable(state: Mapping[str, object], task: str) -> bool:
    return len(sequences.matching_branches(state, task)) == 1


@functools.cache
def single_task_names() -> tuple[str, ...]:
    """Tasks that some resettable layout allows (all but place_*, stack and unstack, which need
    a grasped block or a stack: those are demonstrated inside chains)."""
    return tuple(t for t in TASK_NAMES if any(_applicable(dict(s), t) for s in resettable_states()))


@functools.cache
def _states_for_task(task: str) -> tuple[tuple[tuple[str, object], ...], ...]:
    return tuple(s for s in resettable_states() if _applicable(dict(s), task))


def _freeze(state: Mapping[str, object]) -> tuple:
    return tuple(sorted(state.items()))


@functools.cache
def _successors(frozen_state: tuple) -> tuple[tuple[str, str, tuple], ...]:
    """(task, its category, the state after it) for every task valid from a state, in
    TASK_NAMES order (valid: exactly one matching precondition branch)."""
    state = dict(frozen_state)
    out = []
    for task in TASK_NAMES:
        branches = sequences.matching_branches(state, task)
        if len(branches) == 1:
            out.append((task, task_category(task), _freeze({**state, **branches[0][1]})))
    return tuple(out)


@functools.cache
def _chain_count(frozen_state: tuple, used: frozenset, length: int) -> int:
    """How many valid `length`-task chains continue from a state, no category in `used`."""
    if length == 0:
        return 1
    return sum(
        _chain_count(after, used | {cat}, length - 1)
        for _, cat, after in _successors(frozen_state)
        if cat not in used
    )


def _kth_chain(frozen_state: tuple, length: int, k: int) -> tuple[str, ...]:
    """The k-th valid chain from a state (chains in TASK_NAMES order, first task first), found
    by its counts without listing the others."""
    state, used, out = frozen_state, frozenset(), []
    for remaining in range(length, 0, -1):
        for task, cat, after in _successors(state):
            if cat in used:
                continue
            n = _chain_count(after, used | {cat}, remaining - 1)
            if k < n:
                state, used = after, used | {cat}
                out.append(task)
                break
            k -= n
    return tuple(out)


def chain_count(frozen_state: tuple, length: int) -> int:
    """The number of valid `length`-task chains from a state under sequences.py's rules (each
    step has exactly one matching precondition branch; no category twice)."""
    return _chain_count(_freeze(dict(frozen_state)), frozenset(), length)


def sample_chain(
    rng: np.random.Generator, states: Sequence[tuple], length: int
) -> tuple[dict, tuple[str, ...]]:
    """(state, tasks): a uniform state of `states`, then a uniform valid chain from it.

    Uniform over valid sequences is the distribution of CALVIN's rejection sampler; the draw
    uses a numpy Generator (PCG64) seeded from our config, not the evaluation's legacy RNG.
    The chain is the k-th of them, found from memoised counts without listing them (listing
    every chain of CALVIN's 192 layouts took 17 s).
    """
    for _ in range(1000):
        state = states[int(rng.integers(len(states)))]
        n = chain_count(state, length)
        if n:
            return dict(state), _kth_chain(_freeze(dict(state)), length, int(rng.integers(n)))
    raise GenerationError(f"no valid {length}-task chain from the sampled layouts")


class Rollout(NamedTuple):
    """One planned rollout: a layout, the tasks to perform in order, and its noise settings."""

    rid: int  # index in the plan: seeds every random draw of this rollout
    kind: str  # "single", "chain" or "video"
    variant: str
    state: dict  # symbolic layout (sequences.py keys)
    tasks: tuple[str, ...]
    yaw_seed: int  # ResetSpec.seed (block yaws)


def plan_demos(cfg: DataConfig) -> list[Rollout]:
    """Singles first (variants interleaved), then chains; a pure function of the config."""
    rng = np.random.default_rng([cfg.seed, _STREAM_DEMOS])
    allowed = cfg.demos.tasks or single_task_names()
    unreachable = [t for t in allowed if t not in single_task_names()]
    if unreachable:
        raise ConfigError(
            f"demos.tasks {unreachable} cannot start from a reset layout (they need a grasped "
            "block or a stack); they are demonstrated inside chains"
        )
    out: list[Rollout] = []
    for _ in range(cfg.demos.singles_per_variant):
        for v in cfg.variants:
            task = allowed[int(rng.integers(len(allowed)))]
            states = _states_for_task(task)
            state = dict(states[int(rng.integers(len(states)))])
            out.append(Rollout(len(out), "single", v, state, (task,), int(rng.integers(2**31))))
    initial = sequences._initial_states()  # CALVIN's 192 evaluation layouts, hashable
    for _ in range(cfg.demos.chains_per_variant):
        for v in cfg.variants:
            state, tasks = sample_chain(rng, initial, cfg.chain_length)
            out.append(Rollout(len(out), "chain", v, state, tasks, int(rng.integers(2**31))))
    return out


# The scripted expert's mean control steps per task (100 starts per task in each of A-D,
# benchmarks/results/experts_h100_{A,D}.json and experts_h200_BC.json): only the order in
# which rollouts start depends on them.
EXPERT_STEPS = {
    "rotate_red_block_right": 115, "rotate_red_block_left": 116,
    "rotate_blue_block_right": 116, "rotate_blue_block_left": 116,
    "rotate_pink_block_right": 116, "rotate_pink_block_left": 116,
    "push_red_block_right": 95, "push_red_block_left": 93,
    "push_blue_block_right": 95, "push_blue_block_left": 94,
    "push_pink_block_right": 95, "push_pink_block_left": 95,
    "move_slider_left": 84, "move_slider_right": 93, "open_drawer": 110, "close_drawer": 127,
    "lift_red_block_table": 72, "lift_red_block_slider": 70, "lift_red_block_drawer": 101,
    "lift_blue_block_table": 72, "lift_blue_block_slider": 69, "lift_blue_block_drawer": 101,
    "lift_pink_block_table": 73, "lift_pink_block_slider": 70, "lift_pink_block_drawer": 101,
    "place_in_slider": 105, "place_in_drawer": 133, "stack_block": 68, "unstack_block": 50,
    "turn_on_lightbulb": 74, "turn_off_lightbulb": 77, "turn_on_led": 60, "turn_off_led": 60,
    "push_into_drawer": 182,
}  # fmt: skip


def expected_steps(rollout: Rollout) -> int:
    """The expert's expected control steps for a rollout's tasks (EXPERT_STEPS summed)."""
    return sum(EXPERT_STEPS.get(t, 100) for t in rollout.tasks)


def longest_first(rollouts: Sequence[Rollout]) -> list[Rollout]:
    """The rollouts in the order they start on the engine: the longest expected first (most
    subtasks, then the expert's expected steps; stable), so the last to start are the
    shortest.

    The worlds run in one batch of fixed shape, so the last rollouts to start set the tail,
    where most worlds idle. In plan order the 5-task chains came last: on an H100, 12,000
    demonstrations at 4,096 worlds spent 130 of 345 s on their last 600 rollouts, mostly
    chains (datagen_h100_12k_longest_first.log). Started first, they run beside the singles;
    the singles then by expected length (lifts and the LED last, ~60-70 steps; a block's
    rotation or the drawer first, ~110-130): in a scheduling model of 20,000 demonstrations at
    2,048 worlds x 32 steps (tests/data/test_plan_order.py) that takes 5 chunks of a mostly
    empty batch off the tail."""
    # A video rollout runs its step budget whatever its tasks: those keep their plan order.
    return sorted(
        rollouts, key=lambda r: (-len(r.tasks), 0 if r.kind == "video" else -expected_steps(r))
    )


def plan_video(cfg: DataConfig) -> list[Rollout]:
    """Chains from any resettable layout, variants in turn."""
    rng = np.random.default_rng([cfg.seed, _STREAM_VIDEO])
    out: list[Rollout] = []
    for i in range(cfg.video.rollouts):
        v = cfg.variants[i % len(cfg.variants)]
        state, tasks = sample_chain(rng, resettable_states(), cfg.chain_length)
        out.append(Rollout(i, "video", v, state, tasks, int(rng.integers(2**31))))
    return out
