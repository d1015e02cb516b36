"""The issue-9 recipe driver: its stage commands, argument errors, and the results table."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments" / "recipes"))
import issue9  # noqa: E402


def test_every_scale_builds_every_stage_with_its_ablation_settings(tmp_path):
    for scale in issue9.SCALES.values():
        todo = issue9.stages(scale, tmp_path)
        assert list(todo)[:3] == ["data", "tokenizer", "pretrain"]
        assert {f"eval_{n}" for n in issue9.FINETUNES} <= set(todo)
        assert f"init={tmp_path / 'pretrain'}" in todo["ft_abcd"]
        assert "init=" in todo["ft_abcd_scratch"]
        assert "data_fraction=0.1" in todo["ft_10"] and "variants=ABC" in todo["ft_abc"]
        assert "variant=D" in todo["eval_ft_abc"] and "policy=random" in todo["eval_random"]
    # At S scale GR-2's 1000 sequences run in parts (resumable), the bounds in one batch.
    todo = issue9.stages(issue9.SCALES["S"], tmp_path)
    assert "worlds=250" in todo["eval_ft_abcd"] and not any(
        a.startswith("worlds=") for a in todo["eval_expert"]
    )


def test_bad_arguments_are_refused(capsys):
    """Usage errors are one line on stderr with exit 2, as every entry point's are."""
    assert issue9.main(["scale=M"]) == 2
    err = capsys.readouterr().err
    assert "scale='M': expected scale= (one of tiny" in err and len(err.splitlines()) == 1
    assert issue9.main(["bogus"]) == 2
    assert "unknown arguments ['bogus']" in capsys.readouterr().err
    assert issue9.main(["only=nothing", "root=/tmp/issue9_args_test"]) == 2
    assert "only=: unknown stages ['nothing']" in capsys.readouterr().err
    assert issue9.main(["budget_s=9m"]) == 2
    assert "budget_s='9m': expected seconds" in capsys.readouterr().err


def test_a_second_caller_on_one_root_is_refused(tmp_path, capsys):
    from gr2jax import locks

    with locks.exclusive(tmp_path, "issue-9 recipe", option="root"):
        assert issue9.main([f"root={tmp_path}", "only=data"]) == 2
    assert "being written by another issue-9 recipe" in capsys.readouterr().err
    assert not (tmp_path / "recipe.json").exists()  # refused before anything was written


def test_a_root_of_another_scale_is_refused(tmp_path, capsys):
    issue9.check_root_scale(tmp_path, "tiny")  # a fresh root records its scale
    issue9.check_root_scale(tmp_path, "tiny")
    (tmp_path / "data.done").write_text("")
    assert issue9.main([f"root={tmp_path}", "scale=S", "only=data"]) == 2
    assert "holds the stages of scale=tiny, not scale=S" in capsys.readouterr().err
    # A root from before the marker is taken at the scale asked for, and says so.
    (tmp_path / "recipe.json").unlink()
    issue9.check_root_scale(tmp_path, "S")
    assert "its finished stages count as S" in capsys.readouterr().out
    assert json.loads((tmp_path / "recipe.json").read_text()) == {"scale": "S"}


def test_results_table_reads_eval_and_training_summaries(tmp_path):
    for name, avg in (("ft_abcd", 2.5), ("random", 0.0)):
        d = tmp_path / "eval" / name
        d.mkdir(parents=True)
        metrics = {"n": 4, "avg_len": avg, "success_rates": {str(i): 0.5 for i in range(1, 6)}}
        d.joinpath("results.json").write_text(
            json.dumps({"metrics": metrics, "config": {"policy": "gr2", "device": "cpu"}})
        )
    (tmp_path / "ft_abcd").mkdir()
    (tmp_path / "ft_abcd" / "summary.json").write_text(
        json.dumps({"steps": 7, "final_val_loss": 1.5})
    )
    (tmp_path / "stages.jsonl").write_text(json.dumps({"stage": "ft_abcd", "rc": 0, "seconds": 12}))
    report = issue9.results_table(tmp_path, "tiny")
    assert [r["run"] for r in report["runs"]] == ["ft_abcd", "random"]
    assert report["runs"][0]["steps"] == 7 and report["runs"][0]["train_s"] == 12
    md = (tmp_path / "results.md").read_text()
    assert "| ft_abcd | yes | 100% of ABCD | 7 | 1.500 | 4 |" in md and "GR-1 (paper)" in md
