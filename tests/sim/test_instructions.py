"""Instruction sets: coverage, sizes, and train / held-out eval disjointness."""

from collections import Counter

import numpy as np
import pytest

from gr2jax.sim.instructions import (
    EVAL_INSTRUCTION,
    TRAIN_INSTRUCTIONS,
    normalise,
    sample_train_instruction,
)
from gr2jax.sim.task_catalog import TASK_NAMES


def test_every_task_covered_in_catalog_order():
    assert tuple(TRAIN_INSTRUCTIONS) == TASK_NAMES
    assert tuple(EVAL_INSTRUCTION) == TASK_NAMES


@pytest.mark.parametrize("task", TASK_NAMES)
def test_paraphrase_counts_within_calvin_range(task):
    assert 7 <= len(TRAIN_INSTRUCTIONS[task]) <= 20


@pytest.mark.parametrize("task", TASK_NAMES)
def test_paraphrases_are_clean_and_unique_within_task(task):
    phrases = [*TRAIN_INSTRUCTIONS[task], EVAL_INSTRUCTION[task]]
    assert all(p == normalise(p) and p for p in phrases)
    assert len({normalise(p) for p in TRAIN_INSTRUCTIONS[task]}) == len(TRAIN_INSTRUCTIONS[task])


def test_eval_never_appears_in_training():
    train = {normalise(p) for phrases in TRAIN_INSTRUCTIONS.values() for p in phrases}
    for task, text in EVAL_INSTRUCTION.items():
        assert normalise(text) not in train, task


def test_no_phrase_shared_between_tasks():
    owners = Counter()
    for task in TASK_NAMES:
        for p in {normalise(p) for p in (*TRAIN_INSTRUCTIONS[task], EVAL_INSTRUCTION[task])}:
            owners[p] += 1
    assert [p for p, n in owners.items() if n > 1] == []


def test_normalise_catches_case_and_spacing():
    assert normalise("  Open   the\tDrawer ") == "open the drawer"


def test_calvin_held_out_examples_kept():
    assert EVAL_INSTRUCTION["open_drawer"] == "pull the handle to open the drawer"
    assert EVAL_INSTRUCTION["turn_on_led"] == "press the button to turn on the led light"
    assert (
        EVAL_INSTRUCTION["lift_red_block_slider"] == "lift the red block from the sliding cabinet"
    )
    assert EVAL_INSTRUCTION["push_into_drawer"] == "slide the block that it falls into the drawer"


def test_block_phrases_name_their_colour_only():
    for task in TASK_NAMES:
        colour = next((c for c in ("red", "blue", "pink") if f"_{c}_" in task), None)
        if colour is None:
            continue
        for p in (*TRAIN_INSTRUCTIONS[task], EVAL_INSTRUCTION[task]):
            assert colour in p.split(), (task, p)
            assert not ({"red", "blue", "pink"} - {colour}) & set(p.split()), (task, p)


def test_sampling_is_reproducible_and_covers_the_set():
    task = "open_drawer"
    a = [sample_train_instruction(task, np.random.default_rng(0)) for _ in range(3)]
    assert len(set(a)) == 1
    rng = np.random.default_rng(1)
    drawn = {sample_train_instruction(task, rng) for _ in range(400)}
    assert drawn == set(TRAIN_INSTRUCTIONS[task])
    with pytest.raises(KeyError):
        sample_train_instruction("fly_away", rng)
