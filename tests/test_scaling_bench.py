"""benchmarks/bench_scaling.py on 2 simulated CPU devices (conftest sets jax_num_cpu_devices=2):
the efficiency arithmetic, the agreement check, argument refusals, and a tiny end-to-end run
whose 1- and 2-device losses agree."""

import importlib.util
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from gr2jax.config import ConfigError

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_scaling.py"
_spec = importlib.util.spec_from_file_location("bench_scaling", _PATH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

needs_2 = pytest.mark.skipif(jax.device_count() < 2, reason="needs 2 (simulated) devices")


def test_efficiency_is_throughput_over_n_times_one_device():
    runs = [
        {"preset": "S", "mode": "pretrain", "devices": 1, "tokens_per_s": 100.0},
        {"preset": "S", "mode": "pretrain", "devices": 2, "tokens_per_s": 180.0},
        {"preset": "S", "mode": "pretrain", "devices": 8, "tokens_per_s": 760.0},
        {"preset": "S", "mode": "finetune", "devices": 2, "tokens_per_s": 150.0},  # no baseline
        {"preset": "B", "mode": "pretrain", "devices": 1, "error": "OOM"},
        {"preset": "B", "mode": "pretrain", "devices": 2, "tokens_per_s": 50.0},
    ]
    eff = [r["scaling_efficiency"] for r in bench.add_efficiency(runs)]
    assert eff[:3] == pytest.approx([1.0, 0.9, 0.95])
    assert eff[3:] == [None, None, None]


def test_compare_runs_passes_within_rtol_only():
    params = {"w": np.ones(3, np.float32)}
    ok = bench.compare_runs([10.0, 9.0], [10.0, 9.00005], params, params, rtol=1e-5)
    assert ok["pass"] and ok["max_abs_loss_diff"] == pytest.approx(5e-5, rel=1e-3)
    assert ok["loss_tolerance"] == pytest.approx(1e-4) and ok["max_abs_param_diff"] == 0.0
    bad = bench.compare_runs([10.0, 9.0], [10.0, 9.01], params, {"w": params["w"] + 1}, 1e-5)
    assert not bad["pass"] and bad["max_abs_param_diff"] == 1.0


def test_defaults_cap_devices_at_the_visible_count():
    args = bench.parse_args([], gpu=True, visible=4)
    assert args["devices"] == (1, 2, 4) and args["per_device_batch"] == 16
    assert (args["agree_devices"], args["agree_batch"], args["rtol"]) == (4, 8, 1e-2)
    cpu = bench.parse_args(["presets=tiny"], gpu=False, visible=2)
    assert (cpu["dtype"], cpu["rtol"], cpu["presets"]) == ("float32", 1e-5, ("tiny",))


@pytest.mark.parametrize(
    "argv,match",
    [
        (["devices=1,2,4"], "asked for 4 devices but only 2 are visible.*device_count=4"),
        (["agree_devices=8"], "asked for 8 devices but only 2 are visible"),
        (["devices=1,2", "agree_batch=3"], "agree_batch=3 does not divide by agree_devices=2"),
        (["devices=0,1"], "devices=\\(0, 1\\)"),
        (["modes=pretrain,rl"], "modes: 'rl' is not valid"),
        (["per_device_batch=0"], "per_device_batch=0 must be >= 1"),
        (["backend=mpi"], "backend: 'mpi' is not valid"),
        (["presets=tiny,XXL"], "unknown gr2 preset 'XXL'"),
        (["dtype=fp8"], "dtype: 'fp8' is not valid"),
        (["batch=4"], "expected key=value with key in"),
    ],
)
def test_bad_arguments_are_refused_before_compiling(argv, match):
    with pytest.raises(ConfigError, match=match):
        bench.parse_args(argv, gpu=False, visible=2)


@needs_2
# The data-parallel steps are tested in test_parallel.py and train/test_device_invariance.py;
# this runs the benchmark script itself end to end (slow: ~50 s).
@pytest.mark.slow
def test_tiny_end_to_end_on_two_devices(tmp_path):
    """Throughput on 1 and 2 devices and the loss agreement, as the CLI runs them: pre-training
    and one timed step, to stay quick (fine-tuning compiles 3x slower; its device-count
    invariance is tests/train/test_device_invariance.py's, and the smoke run in
    benchmarks/results/scaling_cpu_sim2.json has both modes)."""
    out = tmp_path / "scaling.json"
    argv = ["presets=tiny", "modes=pretrain", "devices=1,2", "per_device_batch=1", "iters=1"]
    bench.main([*argv, "warmup=0", "agree_steps=2", f"out={out}"])
    res = json.loads(out.read_text())
    assert res["device_count"] == 2 and res["device"].startswith("cpu")
    one, two = res["runs"]
    assert (one["devices"], one["global_batch"], two["devices"], two["global_batch"]) == (
        1,
        1,
        2,
        2,
    )
    assert two["tokens_per_s"] == pytest.approx(2 * two["seq_len"] / two["step_s"])
    want = two["tokens_per_s"] / (2 * one["tokens_per_s"])
    assert two["scaling_efficiency"] == pytest.approx(want) and one["scaling_efficiency"] == 1
    (a,) = res["agreement"]
    assert (a["mode"], a["devices"], a["global_batch"], len(a["losses_n"])) == ("pretrain", 2, 4, 2)
    assert a["pass"] and a["max_abs_param_diff"] < 1e-4, a
    md = out.with_suffix(".md").read_text()
    assert "| tiny | pretrain | 2 | 2 x" in md and "| yes |" in md
