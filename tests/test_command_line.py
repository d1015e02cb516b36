"""The programs' one command line (gr2jax/cli.py): options read into a dataclass by name,
required ones named when missing, a config's overrides passed on, and -h listing every option
with its default, type and help, from the dataclass itself."""

import dataclasses
import importlib.util
from pathlib import Path

import pytest

from gr2jax import cli
from gr2jax.config import ConfigError

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


@dataclasses.dataclass(frozen=True)
class _Options:
    run: str = ""  # the run to read (required)
    steps: int = 3
    names: tuple[str, ...] = ("a",)


def test_parse_applies_options_and_names_what_is_wrong():
    o, rest = cli.parse(_Options(), ["run=r", "steps=5", "names=x,y"], required=("run",))
    assert o == _Options("r", 5, ("x", "y")) and rest == []
    o, rest = cli.parse(_Options(), ["run=r", "model.depth=2", "seed=1"], rest=True)
    assert o.run == "r" and rest == ["model.depth=2", "seed=1"]  # a config's overrides
    with pytest.raises(ConfigError, match="unknown option 'seed'; options: names, run, steps"):
        cli.parse(_Options(), ["seed=1"])
    with pytest.raises(ConfigError, match=r"missing run=\.\.\."):
        cli.parse(_Options(), ["steps=5"], required=("run",))
    with pytest.raises(ConfigError, match="'five' is not a valid int"):
        cli.parse(_Options(), ["steps=five"])
    with pytest.raises(ConfigError, match="expected key=value"):
        cli.parse(_Options(), ["run"])


def _program(name):
    spec = importlib.util.spec_from_file_location(f"prog_{name}", EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "name, line",
    [
        ("export_policy", "dtype=bfloat16  (one of 'bfloat16', 'float32')"),
        ("export_tokenizer", "max_drop_db=0.1  (float)"),
        ("tokenize_dataset", "batch=256  (int)"),
        ("make_data", "demos=None  (int | None)"),
        ("train_tokenizer", "stop_at=None  (int | None)"),
        ("eval_sim", "worlds=0  (int)"),
        ("instruction_table", "check=false  (bool)"),
    ],
)
def test_every_program_lists_its_options_with_types(name, line, capsys):
    assert _program(name).main(["-h"]) == 0
    out = capsys.readouterr().out
    assert "options (key=default  (type)):" in out and line in out
    if name in ("make_data", "train_tokenizer"):  # and the config its other keys override
        assert "keys (preset 'default'" in out and "batch=" in out


def test_a_program_missing_a_required_option_says_which(capsys):
    assert _program("export_policy").main(["out=/tmp/x"]) == 2
    assert "export_policy: missing run=..." in capsys.readouterr().err
