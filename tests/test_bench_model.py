"""benchmarks/bench_model.py: the names its configs take (a preset with a code grid after "@",
the config tuple's defaults) build the model they say, and a bad entry is refused by name."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_model.py"
_spec = importlib.util.spec_from_file_location("bench_model", _PATH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_a_preset_name_may_carry_a_code_grid_and_patch():
    plain = bench.preset_config("B", "bfloat16", "cudnn", "dots", "loop", 1)
    assert (plain.grid, plain.code_patch, plain.backbone.remat) == (8, 1, "dots")
    patched = bench.preset_config("B@16p2", "bfloat16", "cudnn")
    assert (patched.grid, patched.code_patch, patched.tokens_per_view) == (16, 2, 64)
    assert patched.backbone == bench.preset_config("B", "bfloat16", "cudnn").backbone
    assert bench.preset_config("S@16", "float32", "xla").code_patch == 1  # a token per code


def test_config_entries_fill_their_defaults_and_refuse_a_wrong_field_count():
    assert bench.parse_config("B@16p2:none:pretrain:32") == (
        "B@16p2",
        "none",
        "pretrain",
        "32",
        "step",
        "loop",
        "0",
    )
    assert bench.parse_config("B:dots:finetune:64:dense:batched:2")[4:] == ("dense", "batched", "2")
    with pytest.raises(SystemExit, match="expected preset:remat:mode:batch"):
        bench.parse_config("B:none:pretrain")
