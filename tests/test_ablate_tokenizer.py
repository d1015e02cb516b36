"""benchmarks/ablate_tokenizer_split.py's pure parts: the variants spec and the Markdown table."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "ablate_tokenizer_split.py"
_spec = importlib.util.spec_from_file_location("ablate_tokenizer_split", _PATH)
ablate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ablate)


def test_variants_name_their_overrides_and_an_empty_set_is_the_preset():
    spec = "f8:; f4:model.downsample=4 model.channel_mult=[1,1,2];pv:model.shared_views=false"
    assert ablate.parse_variants(spec) == {
        "f8": [],
        "f4": ["model.downsample=4", "model.channel_mult=[1,1,2]"],
        "pv": ["model.shared_views=false"],
    }
    assert ablate.parse_variants("") == {}


@pytest.mark.parametrize("spec", ["f8", ":model.downsample=4", "a:;a:model.channels=8"])
def test_a_variant_without_a_new_name_is_refused(spec):
    with pytest.raises(SystemExit, match="expected a new name:overrides"):
        ablate.parse_variants(spec)


def test_the_levers_table_lists_each_variant_and_a_row_per_view():
    view = {"train_psnr_db": 23.0, "holdout_psnr_db": 21.5, "holdout_ssim": 0.6}
    runs = {
        name: {
            "train_scenes": 9,
            "seconds": 10.0,
            "overrides": overrides,
            "views": {v: {**view, "holdout_usage": 0.5} for v in ("static", "wrist")},
        }
        for name, overrides in (("f8", []), ("f4", ["model.downsample=4"]))
    }
    r = {
        "device": "cpu:cpu",
        "data": "d",
        "corpus_frames": 100,
        "corpus_scenes": 10,
        "holdout_frames": 8,
        "holdout_scenes": [9],
        "config": {
            "preset": "tiny",
            "dtype": "float32",
            "steps": "5",
            "batch": "2",
            "frames": "50",
            "augment": "",
            "variants": "f8:;f4:model.downsample=4",
        },
        "runs": runs,
    }
    md = ablate.markdown(r)
    assert md.startswith("# Tokenizer levers")
    assert "- `f8`: `(the preset)`" in md and "- `f4`: `model.downsample=4`" in md
    rows = [line for line in md.splitlines() if line.startswith("| f")]
    assert [row.split(" | ")[0:3] for row in rows] == [
        ["| f8", "9", "static"],
        ["| f8", "9", "wrist"],
        ["| f4", "9", "static"],
        ["| f4", "9", "wrist"],
    ]
    # Without variants the title stays the split ablation's.
    r["config"]["variants"] = ""
    assert ablate.markdown(r).startswith("# Tokenizer: training frames from a prefix")
