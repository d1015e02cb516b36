"""Where a GR-2 training step's time and memory go: XLA's memory analysis of the compiled step,
then a profiler trace of a few steps, summed per GPU kernel and per kind of kernel.

    python benchmarks/profile_model.py preset=B batch=16 remat=none out=profile_B.json

Kinds: matmul (cuBLAS / cuBLASLt / CUTLASS gemms), attention (cuDNN fused attention), fusion
(XLA's elementwise / reduction kernels: norms, GELU, casts, the optimizer), copy (memcpy and
memset), other. `busy_s` is the union of kernel time on the device; `step_s - busy_s` per step
is time the GPU sat idle (launch gaps, host work). Runs on the CPU too (no kernel names there,
only the memory analysis and timings). `hlo_copies` lists the copies in the compiled step's
HLO with the JAX op each came from, to tell what the trace's memcpy time is.
"""

from __future__ import annotations

import collections
import gzip
import json
import re
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_model, run from anywhere
from bench_model import (  # noqa: E402
    device_name,
    preset_config,
    timed_train_steps,
    train_flops,
    train_setup,
)

from gr2jax.model.gr2 import make_layout  # noqa: E402

KINDS = (  # first match wins; names as cuBLAS / cuDNN / XLA emit them
    ("attention", ("cudnn", "fmha", "flash", "sdpa")),
    ("matmul", ("gemm", "cutlass", "xmma", "nvjet", "cublas", "sm90_", "sm80_")),
    ("copy", ("memcpy", "memset", "copy")),
    ("fusion", ("fusion", "reduce", "loop_", "input_", "transpose", "convert", "scatter")),
)


def kernel_kind(name: str) -> str:
    low = name.lower()
    for kind, keys in KINDS:
        if any(k in low for k in keys):
            return kind
    return "other"


def union_length(intervals: list[tuple[float, float]]) -> float:
    """Total length covered by [start, end) intervals (overlapping streams count once)."""
    total, end = 0.0, -np.inf
    for s, e in sorted(intervals):
        if s > end:
            total += e - s
            end = e
        elif e > end:
            total += e - end
            end = e
    return total


def device_events(trace: dict) -> list[dict]:
    """Kernel events ('X') of jax's trace: on the GPU processes, only the "Stream #n" threads
    (the "XLA Modules" / "XLA Ops" lines of the same process repeat those spans per op)."""
    meta = [e for e in trace.get("traceEvents", []) if e.get("ph") == "M"]
    procs = {
        e["pid"]: e.get("args", {}).get("name", "") for e in meta if e["name"] == "process_name"
    }
    gpu = {pid for pid, n in procs.items() if "gpu" in n.lower()}
    threads = {
        (e["pid"], e.get("tid")): e.get("args", {}).get("name", "")
        for e in meta
        if e["name"] == "thread_name" and e["pid"] in gpu
    }
    streams = {key for key, n in threads.items() if n.lower().startswith("stream")}
    # Without "Stream" names, keep every line but the derived per-module / per-op ones.
    derived = {key for key, n in threads.items() if n.lower().startswith(("xla", "launch"))}
    keep = (lambda key: key in streams) if streams else (lambda key: key not in derived)
    return [
        e
        for e in trace.get("traceEvents", [])
        if e.get("ph") == "X"
        and e.get("pid") in gpu
        and "dur" in e
        and keep((e["pid"], e.get("tid")))
    ]


def summarize_trace(trace: dict, steps: int, top: int = 25) -> dict:
    events = device_events(trace)
    if not events:
        return {"kernels": 0}
    per_name = collections.Counter()
    per_kind = collections.Counter()
    for e in events:
        per_name[e["name"]] += e["dur"]
        per_kind[kernel_kind(e["name"])] += e["dur"]
    busy = union_length([(e["ts"], e["ts"] + e["dur"]) for e in events])
    total = sum(per_kind.values())
    return {
        "kernels": len(events),
        "kernels_per_step": len(events) / steps,
        "busy_s_per_step": busy / 1e6 / steps,
        "kind_s_per_step": {k: v / 1e6 / steps for k, v in per_kind.most_common()},
        "kind_share": {k: v / total for k, v in per_kind.most_common()},
        "top_kernels": [
            {"name": n[:160], "kind": kernel_kind(n), "s_per_step": v / 1e6 / steps}
            for n, v in per_name.most_common(top)
        ],
    }


DTYPE_BYTES = {"pred": 1, "s8": 1, "u8": 1, "bf16": 2, "f16": 2, "s16": 2, "u16": 2}
DTYPE_BYTES |= {"f32": 4, "s32": 4, "u32": 4, "f64": 8, "s64": 8, "u64": 8}
_COMPUTATION = re.compile(r"^(?:ENTRY\s+)?%?([\w.\-]+) \(.*\{$")
_INSTRUCTION = re.compile(
    r"^\s*(?:ROOT\s+)?%?(?P<name>[\w.\-]+) = \(?(?P<dtype>[a-z]+\d*)\[(?P<dims>[\d,]*)\]"
    r".*? (?P<op>copy|copy-start|fusion)\("
)
_OP_NAME = re.compile(r'op_name="([^"]*)"')


def hlo_copies(hlo_text: str, top: int = 20) -> dict:
    """The copies in a compiled module's HLO text: unfused `copy` / `copy-start` instructions
    and copy fusions (XLA's `wrapped_copy*` / `copy*` kernels), outside fusion bodies, with
    their size and the JAX op they came from (metadata op_name). Sizes are per execution of
    their computation: one inside the layer scan's while body runs once per layer.
    Returns {"copies", "bytes", "top": [...], "by_source": [...]}, largest first."""
    rows, computation = [], ""
    for line in hlo_text.splitlines():
        if m := _COMPUTATION.match(line):
            computation = m.group(1)
            continue
        if computation.startswith(("fused_computation", "wrapped_")):
            continue  # a fusion's body: runs inside its fusion kernel, not as a copy of its own
        m = _INSTRUCTION.match(line)
        if not m or m.group("dtype") not in DTYPE_BYTES:
            continue
        name, op = m.group("name"), m.group("op")
        if op == "fusion" and not name.startswith(("wrapped_copy", "copy")):
            continue
        dims = [int(d) for d in m.group("dims").split(",") if d]
        source = _OP_NAME.search(line)
        rows.append(
            {
                "name": name,
                "shape": f"{m.group('dtype')}{dims}",
                "bytes": int(np.prod(dims, dtype=np.int64)) * DTYPE_BYTES[m.group("dtype")],
                "computation": computation,
                "op_name": source.group(1) if source else "",
            }
        )
    rows.sort(key=lambda r: -r["bytes"])
    by_source = collections.defaultdict(lambda: {"bytes": 0, "count": 0})
    for r in rows:  # XLA's own copies (loop carries, layouts) have no op_name: their computation
        source = r["op_name"] or f"(XLA, in {r['computation']})"
        by_source[source]["bytes"] += r["bytes"]
        by_source[source]["count"] += 1
    sources = sorted(by_source.items(), key=lambda kv: -kv[1]["bytes"])
    return {
        "copies": len(rows),
        "bytes": int(sum(r["bytes"] for r in rows)),
        "top": rows[:top],
        "by_source": [{"op_name": k, **v} for k, v in sources[:top]],
    }


def read_perfetto(trace_dir: Path) -> dict:
    files = sorted(trace_dir.rglob("*.trace.json.gz"))
    if not files:
        return {}
    with gzip.open(files[-1], "rt") as f:
        return json.load(f)


def profile(preset: str, batch: int, remat: str, mode: str, steps: int) -> dict:
    dtype = "bfloat16" if jax.default_backend() == "gpu" else "float32"
    attention = "cudnn" if jax.default_backend() == "gpu" else "xla"
    cfg = preset_config(preset, dtype, attention, remat)
    params, state, step, data = train_setup(cfg, mode, batch)
    compiled = step.lower(state, data).compile()
    mem = compiled.memory_analysis()
    memory = {
        k: getattr(mem, f"{k}_size_in_bytes", 0) / 1e9
        for k in ("argument", "output", "temp", "alias", "generated_code")
    }
    copies = hlo_copies(compiled.as_text())
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    dt, state, m = timed_train_steps(compiled, state, data, steps, warmup=2)
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            for _ in range(steps):
                state, m = compiled(state, data)
            jax.block_until_ready(m)
        kernels = summarize_trace(read_perfetto(Path(tmp)), steps)
    seq = make_layout(cfg, finetune=mode == "finetune").length
    return {
        "device": device_name(),
        "jax": jax.__version__,
        "preset": preset,
        "batch": batch,
        "remat": remat,
        "mode": mode,
        "seq_len": seq,
        "step_s": dt,
        "model_tflops_per_s": train_flops(cfg, params, batch, seq) / dt / 1e12,
        "xla_flops_per_step": float((cost or {}).get("flops", 0.0)),
        "memory_gb": memory,
        "trace": kernels,
        "hlo_copies": copies,
    }


def main(argv):
    opts = dict(a.split("=", 1) for a in argv)
    r = profile(
        opts.get("preset", "B"),
        int(opts.get("batch", 16)),
        opts.get("remat", "none"),
        opts.get("mode", "pretrain"),
        int(opts.get("steps", 5)),
    )
    out = Path(opts.get("out", "benchmarks/results/profile.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1))
    print(json.dumps({k: r[k] for k in ("step_s", "memory_gb")}))
    t = r["trace"]
    for k, v in t.get("kind_s_per_step", {}).items():
        print(f"{k:10s} {v * 1e3:8.2f} ms/step")
    for k in t.get("top_kernels", [])[:12]:
        print(f"{k['s_per_step'] * 1e3:8.2f} ms  {k['kind']:9s} {k['name'][:90]}")
    c = r["hlo_copies"]
    print(f"HLO copies: {c['copies']} instructions, {c['bytes'] / 1e9:.2f} GB per pass")
    for k in c["by_source"][:8]:
        print(f"{k['bytes'] / 1e6:10.1f} MB  x{k['count']:<4d} {k['op_name'][-100:]}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
