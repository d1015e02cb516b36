"""Exporting a tokenizer for shipping: parameters only, bf16, loadable, checked, refused when
bf16 costs too much."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from gr2jax.config import get_preset
from gr2jax.errors import JobFailed
from gr2jax.tokenizer import export, load_tokenizer, train


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("tok") / "run"
    cfg = dataclasses.replace(
        get_preset("tokenizer_train", "tiny"),
        data="synthetic:24",
        run_dir=str(run_dir),
        steps=4,
        warmup_steps=1,
        batch_size=4,
        holdout_frames=4,
        eval_batch=4,
        grid_frames=2,
        log_every=2,
    )
    train(cfg, progress=False)
    return run_dir


def test_export_writes_bf16_parameters_that_load_as_the_rounded_float32(run, tmp_path):
    out = tmp_path / "ship"
    rep = export.export(run, out, sample_frames=2)
    assert set(rep["psnr_drop_db"]) == {"synthetic"} and rep["dtype"] == "bfloat16"
    (step,) = out.glob("step_*")
    meta = json.loads((step / "meta.json").read_text())
    assert set(meta["structure"]["dict"]) == {"params"}  # no optimizer state
    from safetensors.numpy import load_file

    assert {str(a.dtype) for a in load_file(str(step / "arrays.safetensors")).values()} == {
        "bfloat16"
    }
    trained, shipped = load_tokenizer(run), load_tokenizer(out)
    want = jax.tree.map(lambda x: np.asarray(x.astype("bfloat16"), np.float32), trained.params)
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(shipped.params), strict=True):
        np.testing.assert_array_equal(a, np.asarray(b))
    assert shipped.step == trained.step and shipped.cfg == trained.cfg
    with np.load(out / "sample_frames.npz") as f:
        assert f["synthetic"].shape[0] == 2 and f["synthetic"].dtype == np.uint8
    # stamp: the sample frames' PSNR, re-measured here, is what a test then checks against
    stamped = export.stamp_sample_psnr(out)
    assert stamped == export.sample_psnr(out)
    assert json.loads((out / "export.json").read_text())["sample_psnr_db_cpu"] == stamped


def test_an_export_that_loses_too_much_is_refused_and_writes_nothing(run, tmp_path):
    out = tmp_path / "refused"
    with pytest.raises(JobFailed, match="export dtype=float32"):
        export.export(run, out, max_drop_db=-1.0)  # any rounding "loses" more than -1 dB
    assert not out.exists()


def test_cli_reports_bad_arguments_in_one_line(capsys, script):
    cli = script("experiments/export_tokenizer.py")
    assert cli.main(["run=/nowhere"]) == 2
    assert "needs run=" in capsys.readouterr().err
    assert cli.main(["run=/nowhere", "out=/tmp/x"]) == 2
    assert "does not exist" in capsys.readouterr().err
