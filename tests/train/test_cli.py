"""The pre-training and fine-tuning entry points: a mendable input ends in one line on stderr
and exit status 2, a diverged loss in status 1, and anything else keeps its traceback."""

import importlib.util
from pathlib import Path

import pytest

from gr2jax.train.loop import TrainingDiverged

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def load_cli(name):
    spec = importlib.util.spec_from_file_location(f"cli_{name}", EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", ["pretrain", "finetune"])
def test_unknown_option_is_one_line_and_status_2(name, capsys):
    assert load_cli(name).main(["bogus_option=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"{name}: unknown config key 'bogus_option'")
    assert "valid keys:" in err and "Traceback" not in err


@pytest.mark.parametrize("name", ["pretrain", "finetune"])
def test_missing_dataset_is_named(name, tmp_path, capsys):
    missing = tmp_path / "no_such_dataset"
    assert load_cli(name).main([f"data={missing}", f"run_dir={tmp_path / 'run'}"]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "make data" in err
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_diverged_loss_is_status_1(monkeypatch, capsys):
    cli = load_cli("pretrain")

    def diverge(cfg):
        raise TrainingDiverged("loss became non-finite by step 7; last good checkpoint: step 5")

    monkeypatch.setattr(cli, "run_pretrain", diverge)
    assert cli.main([]) == 1
    assert "non-finite by step 7" in capsys.readouterr().err


def test_a_bug_keeps_its_traceback(monkeypatch):
    cli = load_cli("finetune")

    def bug(cfg):
        raise RuntimeError("not an input error")

    monkeypatch.setattr(cli, "run_finetune", bug)
    with pytest.raises(RuntimeError, match="not an input error"):
        cli.main([])


@pytest.mark.parametrize("name", ["pretrain", "finetune"])
def test_help_lists_every_option_with_its_default_and_comment(name, monkeypatch, capsys):
    cli = load_cli(name)
    monkeypatch.setattr(cli, f"run_{name}", lambda cfg: pytest.fail("-h must not run the job"))
    assert cli.main(["-h"]) == 0
    out = capsys.readouterr().out
    assert "preset=tiny" in out and "max_seconds=0.0" in out and "record=true" in out
    assert "0: all visible devices" in out  # num_devices' comment, beside its field
    assert ("init=runs/pretrain_tiny" in out) == (name == "finetune")


def test_a_finished_run_says_nothing_was_trained(monkeypatch, capsys):
    cli = load_cli("pretrain")
    done = {"complete": True, "step": 150, "resumed_from": 150, "run_dir": "r", "summary": "s"}
    monkeypatch.setattr(cli, "run_pretrain", lambda cfg: done)
    assert cli.main([]) == 0
    assert "had already reached step 150; nothing trained" in capsys.readouterr().out
    monkeypatch.setattr(cli, "run_pretrain", lambda cfg: dict(done, resumed_from=100))
    assert cli.main([]) == 0
    assert "nothing trained" not in capsys.readouterr().out
