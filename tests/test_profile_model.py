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


HLO = """\
%fused_computation.4 (param_0.7: f32[32,32]) -> f32[32,32] {
  %copy.5 = f32[32,32]{1,0} copy(%param_0.7)
  ROOT %rev.2 = f32[32,32]{1,0} reverse(%copy.5), dimensions={1}
}
%wrapped_copy_computation (param_0.9: f32[32,32]) -> f32[32,32] {
  ROOT %copy.6 = f32[32,32]{0,1} copy(%param_0.9), metadata={op_name="w"}
}
%region_0.5 (arg_tuple.1: (s32[], bf16[8,1024,64])) -> (s32[], bf16[8,1024,64]) {
  %copy.13 = bf16[8,1024,64]{2,1,0} copy(%get-tuple-element.19), metadata={op_name="body/rev"}
  %copy.12 = s32[] copy(%get-tuple-element.18)
  %loop_add_fusion = f32[4]{0} fusion(%a, %b), kind=kLoop, calls=%fused_computation.1
  %cs = (bf16[2,64]{1,0}, bf16[2,64]{1,0}, u32[]) copy-start(%p), metadata={op_name="jit(f)/slice"}
}
ENTRY %main.7 (x.1: f32[32,32], w.1: f32[4,32,32]) -> f32[32,32] {
 %wrapped_copy = f32[32,32]{0,1} fusion(%x), calls=%wrapped_copy_computation, metadata={op_name="w"}
  ROOT %copy.18 = f32[64,32]{1,0} copy(%x.1), metadata={op_name="body/rev"}
}
"""


def test_hlo_copies_lists_unfused_copies_by_size_and_source():
    c = prof.hlo_copies(HLO)
    names = [r["name"] for r in c["top"]]
    # copies inside fusion bodies are not kernels of their own; the add fusion is no copy
    assert names == ["copy.13", "copy.18", "wrapped_copy", "cs", "copy.12"]
    assert c["top"][0] == {
        "name": "copy.13",
        "shape": "bf16[8, 1024, 64]",
        "bytes": 8 * 1024 * 64 * 2,
        "computation": "region_0.5",
        "op_name": "body/rev",
    }
    assert c["top"][3]["bytes"] == 2 * 64 * 2  # copy-start: its first (destination) shape
    assert c["copies"] == 5 and c["bytes"] == sum(r["bytes"] for r in c["top"])
    rev = c["by_source"][0]
    assert rev == {
        "op_name": "body/rev",
        "bytes": 8 * 1024 * 64 * 2 + 64 * 32 * 4,
        "count": 2,
    }


def test_hlo_copies_reads_a_real_compiled_module():
    import jax
    import jax.numpy as jnp

    def f(x, w):
        def body(h, wi):
            return jnp.tanh(h[:, ::-1] @ wi).T, h.sum()

        return jax.lax.scan(body, x, w)

    text = jax.jit(f).lower(jnp.ones((32, 32)), jnp.ones((4, 32, 32))).compile().as_text()
    c = prof.hlo_copies(text)
    assert c["copies"] >= 1 and all(r["bytes"] >= 4 for r in c["top"])
    assert not any(r["computation"].startswith("fused_computation") for r in c["top"])
