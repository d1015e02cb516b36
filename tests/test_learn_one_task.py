"""The learning check's plumbing (benchmarks/learn_one_task.py): its starts and its options."""

import importlib.util
from pathlib import Path

import pytest

from gr2jax.config import ConfigError

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "learn_one_task.py"


@pytest.fixture(scope="module")
def mod():
    spec = importlib.util.spec_from_file_location("learn_one_task", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_starts_are_evaluation_layouts_where_the_task_can_begin(mod):
    opens = mod.start_states("open_drawer", 20, seed=0)
    closes = mod.start_states("close_drawer", 20, seed=0)
    assert len(opens) == 20 and all(s["drawer"] == "closed" for s in opens)
    assert all(s["drawer"] == "open" for s in closes)
    assert opens == mod.start_states("open_drawer", 20, seed=0)  # reproducible
    assert opens != mod.start_states("open_drawer", 20, seed=1)
    with pytest.raises(ConfigError, match="no CALVIN evaluation layout"):
        mod.start_states("stack_block", 4, seed=0)  # needs a grasped block: never a start


def test_bad_options_are_one_line_and_exit_2(mod, capsys):
    assert mod.main(["steps=many"]) == 2
    assert "steps" in capsys.readouterr().err
    assert mod.main(["colour=red"]) == 2
    assert "expected key=value with key in" in capsys.readouterr().err
