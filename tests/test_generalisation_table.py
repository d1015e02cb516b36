"""experiments/generalisation_table.py: eval results per setting -> table.json, .md, chart."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import generalisation_table as gt  # noqa: E402

from gr2jax.errors import InputError  # noqa: E402


def _result(path: Path, setting: str, policy: str, rates) -> Path:
    path.mkdir(parents=True)
    metrics = {
        "n": 100,
        "success_rates": {str(k + 1): r for k, r in enumerate(rates)},
        "avg_len": sum(rates),
    }
    config = {"policy": policy, "setting": setting, "device": "gpu:NVIDIA H200"}
    (path / "results.json").write_text(json.dumps({"config": config, "metrics": metrics}))
    return path


def test_rows_ratios_markdown_and_chart(tmp_path):
    runs = [
        _result(tmp_path / "a", "unseen_background", "gr2", [0.4, 0.2, 0.1, 0.0, 0.0]),
        _result(tmp_path / "b", "simple", "gr2", [0.5, 0.25, 0.1, 0.05, 0.0]),
        _result(tmp_path / "c", "simple", "expert", [1.0, 1.0, 1.0, 1.0, 0.98]),
    ]
    table = gt.write_table(runs, tmp_path / "out")
    rows = table["rows"]
    assert [(r["setting"], r["policy"]) for r in rows] == [
        ("simple", "expert"),
        ("simple", "gr2"),
        ("unseen_background", "gr2"),
    ]
    assert rows[2]["of_simple"] == pytest.approx(0.8) and rows[2]["success"] == 0.4
    assert rows[1]["avg_len"] == pytest.approx(0.9)
    saved = json.loads((tmp_path / "out" / "table.json").read_text())
    assert saved["rows"] == rows
    md = (tmp_path / "out" / "table.md").read_text()
    assert "| unseen_background | gr2 | 100 | 0.400 | 0.80 |" in md
    assert (tmp_path / "out" / "chart.png").read_bytes()[:4] == b"\x89PNG"


def test_a_folder_without_results_is_one_clear_error(tmp_path):
    with pytest.raises(InputError, match="results.json: missing; expected an eval_sim.py"):
        gt.read_row(tmp_path)
    (tmp_path / "results.json").write_text("{}")
    with pytest.raises(InputError, match="not the results.json eval_sim.py writes"):
        gt.read_row(tmp_path)
    done = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "generalisation_table.py"), f"runs={tmp_path}"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "out" in done.stderr
