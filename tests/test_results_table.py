"""benchmarks/results_table.py over the committed results: every file lands in a table (a new
layout cannot silently drop out of RESULTS.md), and each row names its file and device."""

import importlib.util
from pathlib import Path

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "results_table.py"
_spec = importlib.util.spec_from_file_location("results_table", _PATH)
table = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table)


def test_every_committed_results_file_is_tabulated():
    files = table.result_files()
    assert len(files) > 20
    md = table.markdown(files)
    assert "not tabulated" not in md, md[md.find("Files not tabulated") :]
    for name, _ in files:
        assert f"| {name} |" in md or name in table.OWN_REPORT, f"{name} has no row"


def test_results_md_names_every_entry_and_lists_the_archive_apart():
    files = table.result_files()
    md = table.markdown(files)
    assert not any(n.startswith("archive") for n, _ in files)  # archived runs leave the tables
    for p in table.RESULTS.iterdir():
        if p != table.ARCHIVE and not p.name.startswith("SUMMARY"):
            name = table.entry_name(p)
            assert f"| {name}" in md or f"`{name}`" in md, f"RESULTS.md does not name {p.name}"
    archive = md[md.find("## Archive: superseded runs") :]
    for p in table.ARCHIVE.iterdir() if table.ARCHIVE.is_dir() else ():
        name = table.entry_name(p)
        assert f"| archive/{name} |" in archive and name in table.SUPERSEDED, name


def test_tokenizer_split_rows_show_both_runs_per_view():
    d = {
        "device": "cpu:cpu",
        "runs": {
            run: {
                "train_scenes": scenes,
                "step": 5,
                "views": {
                    "static": {"train_psnr_db": 25.0, "holdout_psnr_db": held, "holdout_usage": 0.5}
                },
            }
            for run, scenes, held in (("prefix", 2, 19.0), ("spread", 9, 21.5))
        },
    }
    rows = table.tokenizer_split_rows("tokenizer_split_x", d)
    assert [r[2:4] + r[6:7] for r in rows] == [["prefix", "2", "19.00"], ["spread", "9", "21.50"]]
