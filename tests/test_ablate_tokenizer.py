"""benchmarks/ablate_tokenizer_split.py's pure parts: the variants spec and the Markdown table."""

import importlib.util
import json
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


def test_a_variants_stop_at_is_taken_out_of_its_config_overrides():
    assert ablate.split_stop_at(["l2_weight=4", "steps=1700", "stop_at=1200"]) == (
        ["l2_weight=4", "steps=1700"],
        1200,
    )
    assert ablate.split_stop_at(["l2_weight=4"]) == (["l2_weight=4"], None)
    for bad in (["stop_at=x"], ["stop_at=1", "stop_at=2"], ["stop_at=-3"], ["stop_at=0"]):
        with pytest.raises(SystemExit, match="stop_at: expected one whole number > 0"):
            ablate.split_stop_at(bad)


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


def test_a_levers_run_trains_each_variant_on_one_split_and_writes_its_table(tmp_path):
    """Two steps per variant (a 4x-downsampling one, a per-view one) on a 10-scene store of
    32x32 frames: every variant is trained on the same frames, judged on the same held-out
    scenes, and its model lever is recorded."""
    from gr2jax.data.writer import DatasetWriter
    from gr2jax.tokenizer import synthetic_frames

    data = tmp_path / "videos"
    cams = {"static": [32, 32], "wrist": [32, 32]}
    with DatasetWriter(data, {"kind": "video", "cameras": cams, "control_rate_hz": 30}) as w:
        for rid in range(10):
            f = synthetic_frames(4, size=32, seed=rid)
            w.add_episode(frames={"static": f, "wrist": f[:, ::-1].copy()}, caption="c", seed=rid)
    out = tmp_path / "levers.json"
    ablate.main(
        [
            f"data={data}",
            "preset=tiny",
            "frames=12",
            "steps=2",
            "batch=2",
            "holdout=4",
            "every=5",
            # f4's schedule spans 3 steps and its stop_at ends it at 2, as a time box would.
            "variants=f4:model.downsample=4 model.channel_mult=[1,1,2] steps=3 stop_at=2;"
            "pv:model.shared_views=false",
            f"run_dir={tmp_path / 'runs'}",
            f"out={out}",
        ]
    )
    result = json.loads(out.read_text())
    runs = result["runs"]
    assert list(runs) == ["f4", "pv"]
    assert [(r["downsample"], r["shared_views"]) for r in runs.values()] == [(4, True), (8, False)]
    assert all(r["step"] == 2 and r["train_scenes"] == 8 for r in runs.values())
    assert runs["f4"]["overrides"][-2:] == ["steps=3", "stop_at=2"]
    assert result["holdout_scenes"] == [4, 9]
    md = out.with_suffix(".md").read_text()
    assert md.startswith("# Tokenizer levers") and md.count("| pv |") == 2
    # A bad variant is refused before any run trains, the good one named before it included.
    with pytest.raises(SystemExit, match="variant f2: .*channel_mult"):
        ablate.main(
            [
                f"data={data}",
                "frames=12",
                "holdout=4",
                "every=5",
                "variants=ok:;f2:model.downsample=2",  # tiny's four levels need 8
                f"run_dir={tmp_path / 'bad'}",
                f"out={out}",
            ]
        )
    assert not (tmp_path / "bad").exists()
