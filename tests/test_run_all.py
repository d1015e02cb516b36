"""benchmarks/run_all.py (`make bench`): every command it would run names a script or module
that exists, and the argparse ones accept the arguments it passes (a wrong flag there once made
the control benchmark fail on every `make bench`)."""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ARGPARSE_SCRIPTS = ("benchmarks/bench_sim.py", "benchmarks/bench_control.py")


@pytest.fixture
def run_all(script):
    return script("benchmarks/run_all.py")


def _program(cmd: list[str]) -> tuple[str, list[str]]:
    """("-m module" or the script path, its arguments), past any `env VAR=...` prefix."""
    i = cmd.index(sys.executable)
    if cmd[i + 1] == "-m":
        return cmd[i + 2], cmd[i + 3 :]
    return cmd[i + 1], cmd[i + 2 :]


@pytest.mark.parametrize("dev", ["cpu", "h100"])
@pytest.mark.parametrize("quick", [False, True])
def test_every_benchmark_command_is_runnable(dev, quick, run_all, script):
    todo = run_all.benchmarks(dev, quick)
    assert {"model", "sim", "control", "tokenizer", "eval", "scaling"} <= set(todo)
    assert ("attention_check" in todo) == (dev != "cpu")
    tag = run_all.result_tag(dev, quick)
    for name, cmd in todo.items():
        program, args = _program(cmd)
        if program in ARGPARSE_SCRIPTS:
            parsed = script(program).parser().parse_args(args)  # SystemExit on a bad flag
            assert Path(parsed.out).name.startswith(f"{name}_{tag}"), (name, parsed.out)
        elif program.endswith(".py"):
            assert (ROOT / program).is_file(), f"{name}: {program} missing"
            if name != "attention_check":  # it takes the output path alone
                assert all("=" in a for a in args), (name, args)
            outs = [a.split("=", 1)[1] for a in args if a.startswith("out=")] or args[-1:]
            stem = Path(outs[0]).name.removesuffix(".json")
            assert stem.endswith(f"_{tag}"), f"{name}: output {outs[0]} not tagged _{tag}"
        else:
            assert importlib.util.find_spec(program) is not None, f"{name}: {program} missing"


def test_control_out_has_no_extension(run_all, script):
    # bench_control.py appends .json and .md itself
    _, args = _program(run_all.benchmarks("cpu", False)["control"])
    out = script("benchmarks/bench_control.py").parser().parse_args(args).out
    assert out.endswith("control_cpu") and not out.endswith(".json")


def test_unknown_only_name_is_refused_before_anything_runs(monkeypatch, run_all):
    monkeypatch.setattr(run_all, "device_tag", lambda: "cpu")
    ran = []
    monkeypatch.setattr(run_all.subprocess, "run", lambda *a, **k: ran.append(a))
    with pytest.raises(SystemExit, match=r"unknown \['nope'\].*model"):
        run_all.main(["only=model,nope"])
    assert ran == []
