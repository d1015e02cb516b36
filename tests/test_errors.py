"""Every command line reports a mendable input in one line with exit status 2 and a job that
could not finish with status 1, and lets a bug keep its traceback (gr2jax.errors)."""

import importlib.util
from pathlib import Path

import pytest

from gr2jax import errors
from gr2jax.checkpoint import CheckpointError
from gr2jax.config import ConfigError
from gr2jax.data.generate import GenerationError
from gr2jax.data.store import DatasetError
from gr2jax.tokenizer.data import DataError
from gr2jax.train.batches import BatchError
from gr2jax.train.loop import TrainingDiverged

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
CLIS = ["pretrain", "finetune", "train_tokenizer", "tokenize_dataset", "make_data", "eval_sim"]


def load_cli(name):
    spec = importlib.util.spec_from_file_location(f"cli_{name}", EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_error_kinds():
    for cls in (ConfigError, DatasetError, DataError, BatchError, CheckpointError):
        assert issubclass(cls, errors.InputError) and issubclass(cls, ValueError)
    for cls in (TrainingDiverged, GenerationError):
        assert issubclass(cls, errors.JobFailed) and not issubclass(cls, ValueError)


def _raise(exc):
    def body():
        raise exc

    return body


@pytest.mark.parametrize(
    "exc, status",
    [
        (ConfigError("steps must be >= 1"), 2),
        (FileNotFoundError("runs/x: no checkpoint"), 2),
        (PermissionError("out/: read-only"), 2),
        (TrainingDiverged("loss non-finite at step 7"), 1),
        (GenerationError("no successful demonstrations"), 1),
    ],
)
def test_report_errors_statuses(exc, status, capsys):
    assert errors.report_errors("job", _raise(exc)) == status
    err = capsys.readouterr().err
    assert err == f"job: {exc}\n"


def test_report_errors_passes_status_and_bugs():
    assert errors.report_errors("job", lambda: 75) == 75
    for bug in (ValueError("a bug"), KeyError("k"), RuntimeError("r")):
        with pytest.raises(type(bug)):
            errors.report_errors("job", _raise(bug))


@pytest.mark.parametrize("name", CLIS)
def test_every_cli_refuses_an_unknown_option_in_one_line(name, capsys):
    assert load_cli(name).main(["bogus_option=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{name}: ") and "bogus_option" in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_cli_messages_for_bad_values(capsys):
    assert load_cli("train_tokenizer").main(["stop_at=soon"]) == 2
    assert "stop_at: cannot read 'soon' as int (or none)" in capsys.readouterr().err
    # Caught when the rule is built, before any environment is compiled.
    assert load_cli("eval_sim").main(["exec=chunk:x"]) == 2
    assert "execution rule 'chunk:x'; expected first, chunk:M" in capsys.readouterr().err
    assert load_cli("eval_sim").main(["exec=chunk:0"]) == 2
    assert "ExecRule.m must be >= 1, got 0" in capsys.readouterr().err
    assert load_cli("tokenize_dataset").main(["data=x", "checkpoint=/no/such/run", "out=y"]) == 2
    assert "/no/such/run" in capsys.readouterr().err
    assert load_cli("tokenize_dataset").main(["data=x", "checkpoint=c", "out=y", "batch=0"]) == 2
    assert "batch=0 must be >= 1" in capsys.readouterr().err


def test_make_data_generation_failure_is_status_1(monkeypatch, capsys):
    cli = load_cli("make_data")

    def fail(*args, **kw):
        raise GenerationError("no successful demonstrations: open_drawer 0/1")

    monkeypatch.setattr(cli, "make_data", fail)
    assert cli.main(["what=demos"]) == 1
    assert capsys.readouterr().err == "make_data: no successful demonstrations: open_drawer 0/1\n"


def test_make_data_with_a_missing_tokenizer_is_one_line_before_anything_is_written(
    tmp_path, capsys
):
    cli = load_cli("make_data")
    out = tmp_path / "data"
    argv = [f"out={out}", "what=demos", "demos=2", f"tokenizer={tmp_path / 'nope'}"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("make_data: tokenizer checkpoint path") and err.count("\n") == 1
    assert not out.exists() or not any(out.iterdir())  # no staging, no progress record


def test_a_truncated_codes_file_in_a_token_store_is_a_data_error_naming_it(tmp_path):
    import json

    import numpy as np

    from gr2jax.tokenizer.store import STORE_FORMAT, episode_file, load_token_store

    store = tmp_path / "codes"
    (store / "static").mkdir(parents=True)
    good = np.zeros((5, 4, 4), np.uint16)
    for i in range(2):
        np.save(store / episode_file("static", i), good)
    meta = {"format": STORE_FORMAT, "source": "x", "tokenizer": {"checkpoint": "t"}}
    meta |= {"views": {"static": {}}, "episodes": 2, "lengths": [5, 5]}
    (store / "meta.json").write_text(json.dumps(meta))
    assert load_token_store(store)[1]["static"][1].shape == (5, 4, 4)
    broken = store / episode_file("static", 1)
    broken.write_bytes(broken.read_bytes()[:90])  # an interrupted copy
    with pytest.raises(DataError, match=r"episode_000001\.npy: not a readable codes file"):
        load_token_store(store)
    assert issubclass(DataError, errors.InputError)  # exit 2


def test_a_folder_option_naming_a_file_is_a_sentence(tmp_path, capsys):
    """run_dir=/out= pointing at a file: not "[Errno 17] File exists"."""
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")

    def make_run_dir(path):
        return lambda: path.mkdir(parents=True, exist_ok=True) or 0

    assert errors.report_errors("finetune", make_run_dir(a_file)) == 2
    assert f"{a_file} is a file, where a folder was expected" in capsys.readouterr().err
    assert errors.report_errors("finetune", make_run_dir(a_file / "step_1")) == 2
    assert f"{a_file} is a file, where a folder was expected" in capsys.readouterr().err
    assert a_file.read_text() == "mine"  # nothing lost


def test_folder_options_naming_a_file_through_the_programs(tmp_path, capsys):
    """The real entry points, each given a file where a folder goes: one sentence, exit 2, the
    file untouched (a tokenizer= file used to be 'trained' as an empty run)."""
    from gr2jax.tokenizer.store import tokenize_dataset
    from gr2jax.train.pipeline import PretrainConfig, ensure_tokenizer

    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    with pytest.raises(errors.InputError, match="tokenizer=.*is a file, where a folder was"):
        ensure_tokenizer(PretrainConfig(tokenizer=str(a_file)), [])
    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "tokenizer_default"
    with pytest.raises(errors.InputError, match="out=.*is a file, where a folder was"):
        tokenize_dataset("synthetic:4", shipped, a_file, progress=False)
    make_data = load_cli("make_data")
    assert make_data.main([f"out={a_file}", "what=demos"]) == 2
    assert "is a file, where a folder was expected" in capsys.readouterr().err
    assert a_file.read_text() == "mine"
