"""CALVIN's 1000 evaluation sequences: the rules, and equality with CALVIN's own list.

Generating the list takes a few seconds, so it is built once per module (the module caches it).
"""

import hashlib
from collections import Counter

import numpy as np
import pytest

from gr2jax.eval import sequences as seq
from gr2jax.eval.sequences import (
    apply_task,
    evaluation_sequences,
    is_valid_sequence,
    replay,
    symbolic_initial_states,
)
from gr2jax.sim.task_catalog import TASK_NAMES, task_category

# SHA-256 of repr(evaluation_sequences(1000)). Cross-checked once against an independent,
# literal re-statement of CALVIN's get_sequences (its own rule table, np.random.seed +
# np.random.choice per state, np.repeat, np.random.seed(0) + np.random.shuffle), which gave the
# same digest. A change here means our list no longer matches CALVIN's.
CALVIN_1000_SHA256 = "bc4ebc402fd59f57d29913fa9a7198c97471ce8a626484e7e9ce601e3b78f22f"

FIRST_SEQUENCE = (
    {
        "led": 1,
        "lightbulb": 1,
        "slider": "left",
        "drawer": "open",
        "red_block": "slider_left",
        "blue_block": "table",
        "pink_block": "slider_right",
        "grasped": 0,
    },
    (
        "rotate_blue_block_right",
        "move_slider_right",
        "lift_red_block_slider",
        "place_in_slider",
        "turn_off_lightbulb",
    ),
)


@pytest.fixture(scope="module")
def sequences():
    return evaluation_sequences(1000)


def _state(**overrides):
    """A legal initial-style state with the given changes."""
    base = dict(symbolic_initial_states()[0])
    base.update(overrides)
    return base


# ---- initial states -------------------------------------------------------------------------


def test_192_initial_states_in_product_order():
    states = symbolic_initial_states()
    assert len(states) == 192
    assert len({tuple(s.items()) for s in states}) == 192
    assert all(list(s) == list(seq.INITIAL_STATE_VALUES) for s in states)
    assert all(s["grasped"] == 0 for s in states)
    blocks = [[s[b] for b in seq.BLOCK_KEYS] for s in states]
    assert all(b.count("table") in (1, 2) for b in blocks)
    assert all(b.count("slider_left") <= 1 and b.count("slider_right") <= 1 for b in blocks)
    # itertools.product order: the last key varies fastest, led is the slowest.
    assert states[0] == _state(
        led=0, lightbulb=0, slider="right", drawer="closed", red_block="table",
        blue_block="table", pink_block="slider_right",
    )  # fmt: skip
    assert [s["led"] for s in states] == [0] * 96 + [1] * 96


def test_initial_states_are_fresh_copies():
    symbolic_initial_states()[0]["led"] = 99
    assert symbolic_initial_states()[0]["led"] == 0


# ---- precondition -> effect table -----------------------------------------------------------


def test_every_task_has_a_branch_table():
    assert set(seq.TASK_BRANCHES) == set(TASK_NAMES)
    n_branches = {t: len(b) for t, b in seq.TASK_BRANCHES.items()}
    assert n_branches["place_in_slider"] == 6
    assert n_branches["place_in_drawer"] == 3
    assert n_branches["stack_block"] == 6
    assert n_branches["unstack_block"] == 6
    assert n_branches["push_into_drawer"] == 3
    assert n_branches["lift_pink_block_slider"] == 2


def test_apply_task_effects_and_purity():
    state = _state(red_block="slider_left", slider="right", blue_block="table")
    before = dict(state)
    lifted = apply_task(state, "lift_red_block_slider")
    assert state == before
    assert lifted["red_block"] == "grasped" and lifted["grasped"] == 1
    placed = apply_task(lifted, "place_in_slider")
    assert placed["red_block"] == "slider_right" and placed["grasped"] == 0
    stacked = apply_task(lifted, "stack_block")
    assert stacked["red_block"] == "stacked_top" and stacked["blue_block"] == "stacked_bottom"
    unstacked = apply_task(stacked, "unstack_block")
    assert unstacked["red_block"] == unstacked["blue_block"] == "table"


def test_hand_must_be_free_for_everything_but_place_and_stack():
    grasping = apply_task(_state(red_block="table"), "lift_red_block_table")
    for task in ("open_drawer", "move_slider_left", "turn_on_led", "turn_on_lightbulb"):
        with pytest.raises(ValueError, match="exactly one"):
            apply_task(grasping, task)


def test_apply_task_rejects_no_and_several_branches():
    with pytest.raises(ValueError, match="but 0 do"):
        apply_task(_state(drawer="open"), "open_drawer")
    # Lifting red while blue and pink both lie on the table: stack_block is ambiguous.
    state = _state(red_block="slider_left", slider="right", blue_block="table", pink_block="table")
    with pytest.raises(ValueError, match="but 2 do"):
        apply_task(apply_task(state, "lift_red_block_slider"), "stack_block")
    with pytest.raises(KeyError, match="unknown task"):
        apply_task(state, "fly_away")


def test_push_into_drawer_needs_the_other_blocks_in_the_slider():
    alone = _state(
        drawer="open", red_block="table", blue_block="slider_left", pink_block="slider_right"
    )
    assert apply_task(alone, "push_into_drawer")["red_block"] == "drawer"
    crowded = dict(alone, pink_block="table")
    with pytest.raises(ValueError, match="exactly one precondition branch .* but 0 do"):
        apply_task(crowded, "push_into_drawer")


def test_is_valid_sequence_rejects_repeated_categories():
    state = _state(led=0, lightbulb=0)
    assert not is_valid_sequence(state, ["turn_on_led", "turn_on_lightbulb"])
    assert is_valid_sequence(state, ["turn_on_led", "open_drawer"])


# ---- the generator --------------------------------------------------------------------------


def test_array_split_counts():
    counts = seq.sequences_per_state(1000, 192)
    assert counts == [6] * 40 + [5] * 152
    assert sum(counts) == 1000


def test_counts_per_initial_state(sequences):
    assert len(sequences) == 1000
    per_state = Counter(tuple(s.items()) for s, _ in sequences)
    expected = seq.sequences_per_state(1000, 192)
    assert [per_state[tuple(s.items())] for s in symbolic_initial_states()] == expected


def test_first_sequence_matches_calvin(sequences):
    assert sequences[0] == FIRST_SEQUENCE


def test_matches_calvin_list_exactly(sequences):
    assert hashlib.sha256(repr(sequences).encode()).hexdigest() == CALVIN_1000_SHA256


def test_five_distinct_categories(sequences):
    for _, tasks in sequences:
        assert len(tasks) == 5
        assert len({task_category(t) for t in tasks}) == 5


def test_every_sequence_replays(sequences):
    for state, tasks in sequences:
        assert len(replay(state, tasks)) == 5  # apply_task raises on any invalid step


def test_deterministic_and_cache_safe(sequences):
    again = evaluation_sequences(1000)
    assert again == sequences
    again[0][0]["led"] = 99
    assert evaluation_sequences(1000)[0][0]["led"] == FIRST_SEQUENCE[0]["led"]
    # Rebuilt from scratch (bypassing the cache), a short list comes out the same too; the
    # digest test pins the full list across processes and numpy versions.
    small = seq._cached_sequences.__wrapped__(60)
    assert small == seq._cached_sequences.__wrapped__(60)
    assert len(small) == 60


# ---- fidelity of the fast legacy-RNG path ---------------------------------------------------


def _literal_calvin_draws(state, count, seed):
    """CALVIN's get_sequences_for_state2 as written: global RNG, one choice() per draw."""
    saved = np.random.get_state()  # noqa: NPY002
    try:
        np.random.seed(seed)  # noqa: NPY002 - mirrors CALVIN's use of the global legacy RNG
        found = []
        while len(found) < count:
            draw = np.random.choice(TASK_NAMES, size=5, replace=False)  # noqa: NPY002
            if is_valid_sequence(state, draw.tolist()):
                found.append(tuple(draw.tolist()))
        return found
    finally:
        np.random.set_state(saved)  # noqa: NPY002


def test_chunked_draws_equal_legacy_choice():
    rng = np.random.RandomState(3)
    reference = np.random.RandomState(3)
    heads = seq._legacy_choice_heads(rng)
    expected = [reference.choice(len(TASK_NAMES), size=5, replace=False) for _ in heads]
    np.testing.assert_array_equal(heads, np.stack(expected))
    # Both streams consumed exactly the same random numbers.
    assert rng.randint(2**31) == reference.randint(2**31)


@pytest.mark.parametrize("index", [0, 7])
def test_per_state_draws_equal_literal_calvin_loop(index):
    state = symbolic_initial_states()[index]
    assert seq._draw_sequences(state, 6, index) == _literal_calvin_draws(state, 6, index)
