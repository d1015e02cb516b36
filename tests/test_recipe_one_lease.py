"""The one-lease recipe: its stage commands, options and errors, skipping finished stages, and
the report it builds from the stages' files (the stages themselves are each tested elsewhere)."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments" / "recipes"))
import one_lease  # noqa: E402

from gr2jax import checkpoint  # noqa: E402
from gr2jax.errors import InputError  # noqa: E402


def test_the_gpu_recipe_trains_from_scratch_on_the_shipped_tokenizer_in_one_time_box(tmp_path):
    o, root, setup = one_lease.parse([f"root={tmp_path}", "demos=5000", "ft.warmup_steps=100"])
    assert o["demos"] == 5000 and root == tmp_path.resolve() and setup is None
    todo = one_lease.stage_commands(o, root)
    assert list(todo) == list(one_lease.STAGES)
    assert "demos=5000" in todo["data"] and "batch=2048" in todo["data"]
    assert f"tokenizer={one_lease.TOKENIZER}" in todo["data"]  # codes made in the data pass
    ft = todo["finetune"]
    assert "init=" in ft and "fit_schedule=true" in ft and "max_seconds=780" in ft
    assert "val_episodes=200" in ft  # enough held out to see overfitting
    store = next(a.partition("=")[2] for a in ft if a.startswith("token_store="))
    assert Path(store).parent == root / "data" and "demos_large_tokens_" in store
    assert "warmup_steps=100" in ft
    assert "preset=XS" in ft and "model.backbone.attention=cudnn" in ft
    assert "exec=stride:5" in todo["eval"] and "n=1000" in todo["eval"]
    assert "worlds=500" in todo["eval"] and "stream=true" in todo["eval"]
    cpu, _, _ = one_lease.parse(["scale=cpu"])
    assert not any(a.startswith("batch=") for a in one_lease.stage_commands(cpu, root)["data"])


def test_bad_options_are_one_clear_line():
    for argv, message in (
        (["scale=M"], "scale='M': expected one of gpu, cpu"),
        (["bogus=1"], "unknown option 'bogus'"),
        (["demos=many"], "demos='many': expected a int"),
        (["demos"], "expected key=value"),
        (["setup_seconds=abc"], "setup_seconds='abc': expected a number of seconds"),
    ):
        with pytest.raises(InputError, match=message):
            one_lease.parse(argv)
    assert one_lease.main(["demos=many"]) == 2


def test_finished_stages_are_skipped_and_another_recipe_in_the_root_is_refused(tmp_path, capsys):
    root = tmp_path / "r"
    args = ["scale=cpu", f"root={root}"]
    root.mkdir()
    for name in one_lease.STAGES:
        (root / f"{name}.done").write_text("{}")
    assert one_lease.main(args) == 0  # nothing left to run: only the report
    assert json.loads((root / "report.json").read_text())["preset"] == "tiny"
    assert one_lease.main([*args, "demos=41"]) == 2
    assert "holds the stages of another recipe" in capsys.readouterr().err
    (root / "recipe.json").write_text('{"scale": "cp')  # a torn or hand-damaged record
    assert one_lease.main(args) == 2
    assert "recipe.json is not the JSON a run of this recipe writes" in capsys.readouterr().err
    from gr2jax.locks import exclusive

    with exclusive(root.resolve(), "one-lease recipe", option="root"):
        assert one_lease.main(args) == 2  # a second recipe on the root, refused at once
    assert "being written by another one-lease recipe" in capsys.readouterr().err


def test_the_report_sums_the_stages_and_reads_training_export_and_evaluation(tmp_path):
    o, root, _ = one_lease.parse(["scale=cpu", f"root={tmp_path}"])
    log = [{"stage": s, "rc": 0, "seconds": 10.0} for s in one_lease.STAGES]
    log.insert(1, {"stage": "finetune", "rc": 75, "seconds": 5.0})  # a first, paused try
    (tmp_path / "stages.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log))
    (tmp_path / "ft").mkdir()
    rows = [
        {"step": 10, "split": "train", "loss": 2.0, "tokens_per_s": 100.0},
        {"step": 20, "split": "train", "loss": 1.0, "tokens_per_s": 300.0},
        {"step": 30, "split": "train", "loss": 0.5, "tokens_per_s": 200.0},
        {"step": 30, "split": "val", "loss": 0.7},
    ]
    (tmp_path / "ft" / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    import numpy as np

    checkpoint.save(tmp_path / "policy", 30, {"params": {"w": np.zeros((3, 4), np.float32)}})
    (tmp_path / "eval").mkdir()
    metrics = {"n": 4, "avg_len": 1.25, "success_rates": {str(i): 1 / i for i in range(1, 6)}}
    results = {"metrics": metrics, "config": {"device": "gpu:Test"}}
    (tmp_path / "eval" / "results.json").write_text(json.dumps(results))
    r = one_lease.write_report(tmp_path, o, setup_seconds=12.0)
    assert r["stages"]["finetune"] == 15.0 and r["device_seconds_total"] == 45.0
    assert r["setup_seconds"] == 12.0 and r["device"] == "gpu:Test"
    assert r["steps"] == 30 and r["tokens_per_s"] == 300.0  # the median after the first log
    assert r["params"] == 12 and r["training"]["final_val"]["loss"] == 0.7
    assert r["eval"]["avg_len"] == 1.25 and r["eval"]["success"][1] == 0.5
    assert "| 4 | 1.000 | 0.500 |" in (tmp_path / "report.md").read_text()


@pytest.mark.slow
def test_the_cpu_scale_runs_every_stage_and_reports(tmp_path):
    """The recipe as a user runs it on a CPU (~13 minutes): every stage, the export, the report."""
    root = tmp_path / "one_lease"
    assert one_lease.main(["scale=cpu", f"root={root}"]) == 0
    r = json.loads((root / "report.json").read_text())
    assert set(r["stages"]) == set(one_lease.STAGES) and r["device_seconds_total"] > 0
    assert r["eval"]["n"] == 2 and 0.0 <= r["eval"]["avg_len"] <= 5.0
    assert r["params"] > 1e6 and r["steps"] == 20 and r["episodes"] >= 16
    assert checkpoint.latest_step(root / "policy") == 20


def test_a_budget_gives_training_what_the_earlier_stages_left():
    o, _, _ = one_lease.parse(["budget_seconds=900", "eval_reserve=240", "ft_seconds=420"])
    assert one_lease.fitted_ft_seconds(o, 200.0) == 420  # ft_seconds caps it
    assert one_lease.fitted_ft_seconds(o, 400.0) == 260
    assert one_lease.fitted_ft_seconds(o, 850.0) == one_lease.MIN_FT_SECONDS
    free, _, _ = one_lease.parse(["budget_seconds=900", "ft_seconds=0"])
    assert one_lease.fitted_ft_seconds(free, 100.0) == 900 - 100 - free["eval_reserve"]
