"""benchmarks/profile_model.py: kernel classification, the busy-time union over overlapping
streams, and the trace summary on a synthetic trace shaped like jax's GPU trace (a process per
device whose "Stream" threads hold the kernels, and "XLA Ops" lines that repeat them)."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "profile_model.py"
_spec = importlib.util.spec_from_file_location("profile_model", _PATH)
prof = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(prof)


@pytest.mark.parametrize(
    "name, kind",
    [
        ("sm90_xmma_gemm_bf16bf16_bf16f32_f32_tn_n_tilesize128x128x64", "matmul"),
        ("nvjet_tst_128x256_64x4_2x1_v_bz_coopA_TNN", "matmul"),
        ("cudnn_generated_fort_native_sdpa_sm90_flash_fprop", "attention"),
        ("loop_add_fusion_3", "fusion"),
        ("input_reduce_fusion_12", "fusion"),
        ("Memcpy DtoD", "copy"),
        ("some_custom_kernel", "other"),
    ],
)
def test_kernel_kind(name, kind):
    assert prof.kernel_kind(name) == kind


def test_union_length_counts_overlap_once():
    assert prof.union_length([]) == 0
    assert prof.union_length([(0, 10), (5, 15), (20, 25)]) == 20
    assert prof.union_length([(0, 10), (2, 3)]) == 10


def _meta(kind, pid, name, tid=None):
    e = {"ph": "M", "name": kind, "pid": pid, "args": {"name": name}}
    return e if tid is None else {**e, "tid": tid}


def test_summary_keeps_stream_kernels_of_gpu_processes_only():
    kernels = [("gemm_a", 0, 40), ("loop_fusion", 40, 10), ("cudnn_sdpa", 60, 30)]
    events = [
        _meta("process_name", 1, "/device:GPU:0"),
        _meta("thread_name", 1, "Stream #13(Compute)", tid=13),
        _meta("thread_name", 1, "XLA Ops", tid=2),
        _meta("process_name", 9, "/host:CPU"),
        *[{"ph": "X", "pid": 1, "tid": 13, "name": n, "ts": t, "dur": d} for n, t, d in kernels],
        # the per-op line repeats the kernels; the host does other work: neither counts
        *[{"ph": "X", "pid": 1, "tid": 2, "name": n, "ts": t, "dur": d} for n, t, d in kernels],
        {"ph": "X", "pid": 9, "tid": 1, "name": "gemm_host", "ts": 0, "dur": 500},
    ]
    s = prof.summarize_trace({"traceEvents": events}, steps=2)
    assert s["kernels"] == 3
    assert s["busy_s_per_step"] == pytest.approx(80e-6 / 2)
    assert s["kind_s_per_step"] == pytest.approx(
        {"matmul": 20e-6, "attention": 15e-6, "fusion": 5e-6}
    )
    assert s["top_kernels"][0] == {"name": "gemm_a", "kind": "matmul", "s_per_step": 20e-6}
    assert prof.summarize_trace({"traceEvents": events[3:4]}, steps=1) == {"kernels": 0}


def test_summary_without_stream_names_drops_the_derived_op_lines():
    events = [
        _meta("process_name", 1, "/device:GPU:0"),
        _meta("thread_name", 1, "XLA Ops", tid=2),
        {"ph": "X", "pid": 1, "tid": 5, "name": "gemm_a", "ts": 0, "dur": 10},
        {"ph": "X", "pid": 1, "tid": 2, "name": "gemm_a", "ts": 0, "dur": 10},
    ]
    assert prof.summarize_trace({"traceEvents": events}, steps=1)["kernels"] == 1
