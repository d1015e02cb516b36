"""The claims recipe (issue 40): which stages each pair of arms runs and with what, what keeps
D out of the ABC -> D arms, the options' errors, and the table built from finished roots (the
stages themselves are each tested elsewhere; `scale=cpu` runs them end to end)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments" / "recipes"))
import claims  # noqa: E402
import claims_table  # noqa: E402

from gr2jax import checkpoint  # noqa: E402
from gr2jax.errors import InputError  # noqa: E402


def _arg(cmd, key):
    return next(a.partition("=")[2] for a in cmd if a.startswith(f"{key}="))


def test_a_pair_shares_its_data_and_pretraining_and_trains_both_arms_alike(tmp_path):
    o, root = claims.parse([f"root={tmp_path}", "arms=c,d", "seed=1"])
    todo = claims.stage_commands(o, root)
    assert list(todo) == ["data", "pretrain", "ft_c", "eval_c", "ft_d", "eval_d"]
    assert _arg(todo["data"], "what") == "demos,video"  # one process, one compile
    assert _arg(todo["data"], "tokenizer") == str(claims.SHIPPED_TOKENIZER)
    corpus = _arg(todo["pretrain"], "data")
    assert corpus == str(root / "data" / "video_large")
    c, d = todo["ft_c"], todo["ft_d"]
    assert _arg(c, "init") == str(root / "pretrain") and _arg(d, "init") == ""
    for key in ("steps", "batch_size", "lr", "preset", "data", "data_fraction", "variants"):
        assert _arg(c, key) == _arg(d, key), key  # only the initialisation differs
    assert _arg(c, "data_fraction") == "0.1" and _arg(c, "subset_seed") == "1"
    assert _arg(c, "seed") == "1" and _arg(todo["pretrain"], "seed") == "1"
    assert "n=1000" in todo["eval_c"] and "variant=D" in todo["eval_c"]
    o, _ = claims.parse([f"root={tmp_path}", "arms=b,d"])
    assert "pretrain" not in claims.stage_commands(o, root)  # no arm needs it


def test_the_abc_arms_see_nothing_of_d(tmp_path):
    """Their corpus, tokenizer, demonstrations and statistics all come from A, B and C."""
    o, root = claims.parse([f"root={tmp_path}", "arms=e,f"])
    todo = claims.stage_commands(o, root)
    assert list(todo)[:4] == ["video", "tokenizer", "data", "pretrain"]
    for stage in ("video", "data"):
        assert "variants=A,B,C" in todo[stage]
    assert "frames=all" in todo["video"]  # the tokenizer trains on these frames
    tok = str(root / "tokenizer")
    assert _arg(todo["tokenizer"], "data") == _arg(todo["pretrain"], "data")
    assert _arg(todo["tokenizer"], "run_dir") == tok
    for stage in ("data", "pretrain", "ft_e", "ft_f"):
        assert _arg(todo[stage], "tokenizer") == tok, stage
    assert _arg(todo["ft_e"], "variants") == "ABC"  # the stats of A, B, C alone
    assert "variant=D" in todo["eval_f"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["arms=a,e"], "run them in two roots"),
        (["arms=g"], "expected some of a, b, c, d, e, f"),
        (["scale=M"], "scale='M': expected one of gpu, cpu"),
        (["bogus=1"], "unknown option 'bogus'"),
        (["steps=many"], "steps='many': expected a int"),
        (["arms"], "expected key=value"),
    ],
)
def test_bad_options_are_one_clear_line(argv, message):
    with pytest.raises(InputError, match=message):
        claims.parse(argv)


def test_a_root_of_other_options_is_refused(tmp_path, capsys):
    o, root = claims.parse([f"root={tmp_path}", "arms=a,b", "seed=0"])
    (tmp_path / "recipe.json").write_text(json.dumps({**o, "seed": 1}))
    assert claims.main([f"root={tmp_path}", "arms=a,b", "seed=0"]) == 2
    assert "holds the stages of other options" in capsys.readouterr().err


def _finished_arm(root: Path, arm: str, avg_len: float, seed: int, fraction: float) -> None:
    """What a finished arm leaves: its stages' seconds, an evaluation and a checkpoint."""
    with open(root / "stages.jsonl", "a") as f:
        for stage, s in ((f"ft_{arm}", 300.0), (f"eval_{arm}", 150.0), ("data", 100.0)):
            f.write(json.dumps({"stage": stage, "rc": 0, "seconds": s}) + "\n")
    rates = {str(i): max(0.0, avg_len / 5 - 0.1 * i) for i in range(1, 6)}
    (root / f"eval_{arm}").mkdir(parents=True)
    (root / f"eval_{arm}" / "results.json").write_text(
        json.dumps({"metrics": {"n": 1000, "avg_len": avg_len, "success_rates": rates}})
    )
    subset = {"fraction": fraction, "seed": seed, "episodes": 7, "sha256": f"{arm}{seed}" * 8}
    checkpoint.save(
        root / f"ft_{arm}",
        10,
        {"params": {"w": np.zeros(2, np.float32)}},
        metadata={"train_subset": subset},
    )


def test_the_table_gathers_the_roots_rows_means_and_gaps(tmp_path):
    roots = []
    for seed, (lc, ld) in enumerate(((1.6, 0.9), (1.4, 1.0))):
        o, root = claims.parse([f"root={tmp_path / f'cd{seed}'}", "arms=c,d", f"seed={seed}"])
        root.mkdir()
        _finished_arm(root, "c", lc, seed, 0.1)
        _finished_arm(root, "d", ld, seed, 0.1)
        if seed == 0:  # its pre-training: a corpus of 2 clips from 2 scenes, a held-out loss
            (root / "pretrain").mkdir()
            (root / "pretrain" / "metrics.jsonl").write_text(
                json.dumps({"split": "train", "step": 40, "loss": 4.0})
                + "\n"
                + json.dumps({"split": "val", "step": 40, "loss": 3.25})
                + "\n"
            )
            corpus = root / "data" / "video_large"
            corpus.mkdir(parents=True)
            clips = [{"length": 30, "variant": "A", "seed": 1}, {"length": 12, "variant": "B"}]
            (corpus / "meta.json").write_text(json.dumps({"episodes": clips}))
        rows = claims.write_arms(root, o)
        assert [r["arm"] for r in rows] == ["c", "d"]
        roots.append(root)
    c0 = rows[0]
    assert c0["subset_sha"] == "c1" * 8 and c0["seed"] == 1 and c0["pretrained"]
    assert c0["video_variants"] == "ABCD" and rows[1]["video_variants"] is None
    assert c0["device_seconds"] == 450.0 and c0["shared_device_seconds"] == 200.0
    out = tmp_path / "claims_h100"
    table = claims_table.write_table(roots, out)
    assert len(table["rows"]) == 4 and table["leases"] == 2
    assert table["means"]["c"]["avg_len"] == pytest.approx(1.5)
    gap = table["gaps"][0]
    assert gap["pair"] == "c-d" and gap["gap"] == pytest.approx(0.55) and gap["met"]
    md = (out / "table.md").read_text()
    assert "| c-d | +0.55 | >= 0.5 | yes |" in md and "GR-1 scratch, ABC -> D | 2.40" in md
    assert table["pretraining"] == [
        {"root": str(roots[0]), "clips": 2, "frames": 42, "scenes": 2, "steps": 40,
         "held_out_video_loss": 3.25}
    ]  # fmt: skip
    assert "| cd0 | 2 | 42 | 2 | 40 | 3.250 |" in md
    assert json.loads((out / "table.json").read_text())["rows"][0]["arm"] == "c"
    from PIL import Image

    assert Image.open(out / "chart.png").size == (980, 420)
    with pytest.raises(InputError, match="missing; expected a claims root"):
        claims_table.write_table([tmp_path / "nowhere"], out)


def test_help_prints_the_recipe(capsys):
    assert claims.main(["-h"]) == 0
    assert "Arms (issue 40's a-f)" in capsys.readouterr().out
