"""Collect every results file under benchmarks/results/ into benchmarks/RESULTS.md.

    python benchmarks/results_table.py        # (also the last step of `make bench`)

One table per benchmark kind, one row per results file, each row naming the device the file
says it ran on. Where an H100 ceiling was measured for the same kind of work (CEILINGS), a
column gives our figure as a fraction of it. Files of unknown shape are listed, not fatal; so
is every other entry (reports, logs, figures), so RESULTS.md names all that results/ holds.
Superseded runs live in results/archive/ and get one section at the end (SUPERSEDED says what
replaced each), out of the tables.
"""

from __future__ import annotations

import datetime
import json
import platform
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
ARCHIVE = RESULTS / "archive"

# Ceilings measured on one H100 80 GB with jax 0.11.2 (and its datasheet peak)
CEILINGS = {
    "bf16_peak_tflops": 989.0,  # datasheet dense bf16, the MFU denominator
    "bf16_matmul_tflops": 768.0,  # 8192^3 through jax.jit
    "cudnn_causal_attention_tflops": 248.0,
    "mjx_world_steps_per_s": 375e3,  # 12 primitive geoms, 8192 worlds
    "render_frames_per_s": 486e3,  # 64x64, 13 geoms, 1024 worlds
}


def _fmt(x, digits: int = 0) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:,.{digits}f}"
    return f"{x:,}" if isinstance(x, int) else str(x)


def _ratio(x, ceiling) -> str:
    return "-" if x is None else f"{x / ceiling:.2f}"


def run_variant(r: dict) -> str:
    """remat, then what differs from the defaults: mask, step-attention schedule, scan unroll."""
    parts = [r.get("remat", "none")]
    if r.get("mask", "block") not in ("block", "step"):
        parts.append(f"mask={r['mask']}")
    if r.get("schedule", "loop") != "loop":
        parts.append(f"schedule={r['schedule']}")
    if r.get("unroll", 1) != 1:
        parts.append(f"unroll={r['unroll']}")
    return ", ".join(parts)


def model_rows(name: str, d: dict) -> list[list[str]]:
    rows = []
    for r in d.get("runs", []):
        if "error" in r:
            rows.append([name, d["device"], r.get("preset", "?"), "error", *["-"] * 7])
            continue
        rows.append(
            [
                name,
                d["device"],
                r["preset"],
                r["mode"],
                f"{r['batch']} x {r['seq_len']}",
                run_variant(r),
                _fmt(r["tokens_per_s"]),
                _fmt(r["tflops"], 1),
                "-" if r.get("mfu") is None else f"{100 * r['mfu']:.1f}%",
                _fmt(r.get("peak_mem_gb"), 1),
                _ratio(r["tflops"], CEILINGS["bf16_matmul_tflops"])
                if "gpu" in d["device"]
                else "-",
            ]
        )
    return rows


def profile_rows(name: str, d: dict) -> list[list[str]]:
    kinds = d["trace"].get("kind_s_per_step", {})
    ms = lambda s: "-" if s is None else f"{1e3 * s:.1f}"  # noqa: E731
    return [
        [
            name,
            d["device"],
            d["preset"],
            f"{d['batch']} x {d['seq_len']}",
            d["remat"],
            ms(d["step_s"]),
            ms(d["trace"].get("busy_s_per_step")),
            *[ms(kinds.get(k, 0.0)) for k in ("matmul", "attention", "fusion", "copy", "other")],
            _fmt(d["memory_gb"]["temp"], 1),
        ]
    ]


def memory_rows(name: str, d: dict) -> list[list[str]]:
    return [
        [
            name,
            d["device"],
            r["variant"],
            r["preset"],
            str(r["batch"]),
            run_variant(r),
            r["attention"],
            _fmt(r["temp_gb"], 2),
            _fmt(r.get("residual_mb_per_sample_outside_attention"), 0),
        ]
        for r in d["runs"]
    ]


def latency_rows(name: str, d: dict) -> list[list[str]]:
    return [
        [
            name,
            d["device"],
            r.get("preset", "?")
            + ("" if r.get("schedule", "loop") == "loop" else f", {r['schedule']}"),
            str(r.get("views", "-")),
            _fmt(r.get("latency_ms"), 2),
        ]
        for r in d.get("latency", [])
    ]


def sim_rows(name: str, d: dict) -> list[list[str]]:
    gpu = d.get("platform") == "gpu"
    return [
        [
            name,
            d["device"],
            _fmt(r["worlds"]),
            _fmt(r["world_steps_per_s"]),
            _ratio(r["world_steps_per_s"], CEILINGS["mjx_world_steps_per_s"]) if gpu else "-",
            _fmt(r["frames_per_s_per_camera"]),
            # benchmarks/bench_sim.py renders its 2 cameras (static, wrist) in each observe
            _fmt(r.get("frames_per_s_all_cameras", 2 * r["frames_per_s_per_camera"])),
            _ratio(r["frames_per_s_per_camera"], CEILINGS["render_frames_per_s"]) if gpu else "-",
            f"{d.get('resolution', '?')}",
        ]
        for r in d.get("runs", [])
    ]


def tokenizer_rows(name: str, d: dict) -> list[list[str]]:
    if "encode_frames_per_s" not in d:
        return []  # a training report (the quality table)
    return [
        [
            name,
            d["device"],
            d.get("preset", "?"),
            _fmt(d.get("batch")),
            _fmt(d.get("encode_frames_per_s")),
            _fmt(d.get("decode_frames_per_s")),
        ]
    ]


def eval_rows(name: str, d: dict) -> list[list[str]]:
    m, t, c = d["metrics"], d["timing"], d["config"]
    rates = " / ".join(f"{m['success_rates'][str(k)]:.3f}" for k in range(1, 6))
    return [
        [
            name,
            c.get("device", "?"),
            c["policy"],
            _fmt(m["n"]),
            rates,
            f"{m['avg_len']:.2f}",
            _fmt(t.get("compile_s"), 1),
            _fmt(t.get("run_s"), 1),
            _fmt(t.get("world_steps_per_s")),
        ]
    ]


def attention_check_rows(name: str, d: dict) -> list[list[str]]:
    return [
        [
            name,
            d["device"],
            case,
            f"{c['max_abs_err']:.4f}",
            f"{c['max_abs_ref']:.3f}",
            f"{100 * c['grad_max_rel_err']:.2f}%",
            "yes" if c["ok"] else "NO",
        ]
        for case, c in d.items()
        if isinstance(c, dict)
    ]


# Columns of the tokenizer ablations (ablate_tokenizer_split.py): a row per run and view.
TOKENIZER_RUN_HEADER = [
    "file",
    "device",
    "run",
    "training scenes",
    "view",
    "PSNR on own training frames",
    "held-out PSNR",
    "held-out codes used",
    "steps",
]


def tokenizer_split_rows(name: str, d: dict) -> list[list[str]]:
    return [
        [
            name,
            d["device"],
            run_name,
            str(run["train_scenes"]),
            view,
            f"{m['train_psnr_db']:.2f}",
            f"{m['holdout_psnr_db']:.2f}",
            f"{100 * m['holdout_usage']:.1f}%",
            str(run["step"]),
        ]
        for run_name, run in d["runs"].items()
        for view, m in run["views"].items()
    ]


def eval_timing_rows(name: str, d: dict) -> list[list[str]]:
    t = d["timing"]
    return [
        [
            name,
            d["device"],
            d["preset"],
            d.get("exec", "first"),
            _fmt(d["n"]),
            _fmt(t["compile_s"], 1),
            _fmt(t["control_steps"]),
            _fmt(t["wall_s"], 1),
            f"{1e3 * d['s_per_control_step']:.1f}",
            _fmt(d["projected_s_expert_steps"], 0),
            _fmt(d["projected_s_worst_case"], 0),
        ]
    ]


def experts_rows(name: str, d: dict) -> list[list[str]]:
    per = d.get("per_task", {})  # {task: {variant: {"n", "success", "rate", ...}}}
    rates = [cell["rate"] for task in per.values() for cell in task.values()]
    return [
        [
            name,
            d["device"],
            ",".join(d.get("variants", [])),
            _fmt(d.get("n_per_task_per_variant")),
            "-" if not rates else f"{min(rates):.2f}",
            "-" if not rates else f"{sum(rates) / len(rates):.3f}",
            _fmt(d.get("wall_s"), 0),
        ]
    ]


def data_rows(name: str, d: dict) -> list[list[str]]:
    c = d["config"]
    return [
        [
            name,
            d["device"],
            f"run {i}",
            f"{c['singles']} singles + {c['chains']} chains per variant ({c['variants']})",
            _fmt(r["episodes"]),
            _fmt(r["seconds"], 1),
            _fmt(r["demos_per_s"], 2),
            _fmt(r["frames_per_s_all_cameras"], 0),
        ]
        for i, r in enumerate(d["runs"])
    ]


def datagen_rows(name: str, d: dict) -> list[list[str]]:
    return [
        [
            name,
            d["device"],
            str(d["batch"]),
            _fmt(d["demos"]),
            _fmt(d["demos_per_s"], 1),
            _fmt(d["demos_per_s_steady"], 1),
            _fmt(d["clips"]),
            _fmt(d["clips_per_s"], 1),
            _fmt(d["clips_per_s_steady"], 1),
            _fmt(d["compile_s"], 0),
        ]
    ]


def tokenizer_report_rows(name: str, d: dict) -> list[list[str]]:
    if "views" not in d:
        return []  # a throughput file
    return [
        [
            name,
            d.get("device") or d.get("throughput", {}).get("device", "-"),
            str(d["step"]),
            view,
            _fmt(v["frames"]),
            f"{v['psnr_db']:.2f}",
            f"{v['ssim']:.3f}",
            f"{100 * v['usage']:.1f}% of {v['codebook_size']}",
        ]
        for view, v in d["views"].items()
    ]


def _machine(d: dict) -> str:
    return f"{d['device']} x {d.get('device_count', '?')}"


def _efficiency(r: dict) -> str:
    return "-" if r.get("scaling_efficiency") is None else f"{r['scaling_efficiency']:.3f}"


def _error_row(lead: list[str], width: int, error: str) -> list[str]:
    """A failed measurement's row: its identifying cells, the error, dashes to the width."""
    return [*lead, f"error: {error[:120]}", *["-"] * (width - len(lead) - 1)]


def scaling_rows(name: str, d: dict) -> list[list[str]]:
    rows = []
    for r in d["runs"]:
        lead = [name, _machine(d), r["preset"], r["mode"], str(r["devices"])]
        if "error" in r:
            rows.append(_error_row(lead, 12, r["error"]))
            continue
        rows.append(
            [
                *lead,
                f"{r['global_batch']} x {r['seq_len']}",
                f"{1e3 * r['step_s']:.1f}",
                _fmt(r["tokens_per_s"]),
                _fmt(r["tokens_per_s_per_device"]),
                _efficiency(r),
                "-" if r.get("mfu") is None else f"{100 * r['mfu']:.1f}%",
                _fmt(r.get("compile_s"), 1),
            ]
        )
    return rows


def scaling_agreement_rows(name: str, d: dict) -> list[list[str]]:
    rows = []
    for a in d.get("agreement", []):
        lead = [name, _machine(d), a["preset"], a["mode"]]
        if "error" in a:
            rows.append(_error_row(lead, 11, a["error"]))
            continue
        rows.append(
            [
                *lead,
                f"1 vs {a['devices']}",
                str(a["global_batch"]),
                str(a["steps"]),
                f"{a['max_abs_loss_diff']:.2e}",
                f"{a['loss_tolerance']:.2e} ({d['dtype']})",
                f"{a['max_abs_param_diff']:.2e}",
                "yes" if a["pass"] else "NO",
            ]
        )
    return rows


def scaling_eval_rows(name: str, d: dict) -> list[list[str]]:
    rows = []
    for e in d.get("eval", []):
        if "error" in e:
            rows.append(_error_row([name, _machine(d)], 10, e["error"]))
            continue
        rows.append(
            [
                name,
                _machine(d),
                str(e["devices"]),
                _fmt(e["worlds"]),
                str(e["control_steps"]),
                _fmt(e["compile_s"], 1),
                f"{e['run_s']:.2f}",
                _fmt(e["world_steps_per_s"]),
                _efficiency(e),
                "yes" if e["same_as_1_device"] else "NO",
            ]
        )
    return rows


# bench_scaling.py writes these same tables into the .md beside its JSON.
SCALING_TABLES: list[tuple[str, str, list[str], Callable]] = [
    (
        "Data-parallel training scaling (per-device batch fixed)",
        "scaling_",
        [
            "file",
            "device",
            "preset",
            "mode",
            "n",
            "global batch x L",
            "step ms",
            "tokens/s",
            "tokens/s per device",
            "efficiency vs 1",
            "MFU",
            "compile s",
        ],
        scaling_rows,
    ),
    (
        "Data-parallel loss agreement (same global batch and initial state)",
        "scaling_",
        [
            "file",
            "device",
            "preset",
            "mode",
            "devices compared",
            "global batch",
            "steps",
            "max loss diff",
            "tolerance",
            "max param diff",
            "pass",
        ],
        scaling_agreement_rows,
    ),
    (
        "Batched evaluation split across devices (expert policy)",
        "scaling_",
        [
            "file",
            "device",
            "n",
            "worlds",
            "control steps",
            "compile s",
            "run s",
            "world-steps/s",
            "efficiency vs 1",
            "same as 1 device",
        ],
        scaling_eval_rows,
    ),
]

TABLES: list[tuple[str, str, list[str], Callable]] = [
    (
        "Training throughput (GR-2)",
        "model_",
        [
            "file",
            "device",
            "preset",
            "mode",
            "batch x L",
            "remat",
            "tokens/s",
            "TFLOP/s",
            "MFU",
            "peak GB",
            "vs matmul ceiling",
        ],
        model_rows,
    ),
    (
        "Where a training step's time goes (profiler trace, kernel ms per step)",
        "profile_",
        [
            "file",
            "device",
            "preset",
            "batch x L",
            "remat",
            "step ms",
            "GPU busy ms",
            "matmul",
            "attention",
            "fusion",
            "copy",
            "other",
            "XLA temp GB",
        ],
        profile_rows,
    ),
    (
        "Training-step memory (XLA memory analysis of the compiled step)",
        "memory_",
        [
            "file",
            "device",
            "variant",
            "preset",
            "batch",
            "remat",
            "attention",
            "temp GB",
            "residual MB / sample outside attention",
        ],
        memory_rows,
    ),
    (
        "predict_actions latency (batch 1)",
        "model_",
        ["file", "device", "preset", "views", "ms"],
        latency_rows,
    ),
    (
        "cuDNN vs XLA attention (bf16, outputs and gradients)",
        "attention_check",
        [
            "file",
            "device",
            "case",
            "max abs error",
            "max abs output",
            "max gradient rel. error",
            "ok",
        ],
        attention_check_rows,
    ),
    *SCALING_TABLES,
    (
        "Simulation and rendering",
        "sim_",
        [
            "file",
            "device",
            "worlds",
            "world-steps/s",
            "vs MJX ceiling",
            "frames/s per camera",
            "images/s, both cameras",
            "vs render ceiling",
            "resolution",
        ],
        sim_rows,
    ),
    (
        "Tokenizer",
        "tokenizer_",
        ["file", "device", "preset", "batch", "encode frames/s", "decode frames/s"],
        tokenizer_rows,
    ),
    (
        "Tokenizer quality (held-out frames)",
        "tokenizer_",
        ["file", "device", "step", "view", "frames", "PSNR dB", "SSIM", "codes used"],
        tokenizer_report_rows,
    ),
    (
        "Tokenizer training frames: a corpus prefix vs spread over it (same held-out scenes)",
        "tokenizer_split",
        TOKENIZER_RUN_HEADER,
        tokenizer_split_rows,
    ),
    (
        "Tokenizer training-batch augmentation (same training frames, same held-out scenes)",
        "tokenizer_augment",
        TOKENIZER_RUN_HEADER,
        tokenizer_split_rows,
    ),
    (
        "Tokenizer levers: code grid, per-view tokenizers (same training frames, held-out scenes)",
        "tokenizer_levers",
        TOKENIZER_RUN_HEADER,
        tokenizer_split_rows,
    ),
    (
        "CALVIN-protocol evaluation",
        "eval_",
        [
            "file",
            "device",
            "policy",
            "n",
            "1/2/3/4/5 in a row",
            "avg len",
            "compile s",
            "run s",
            "world-steps/s",
        ],
        eval_rows,
    ),
    (
        "GR-2 evaluation wall-clock (random weights, timing only)",
        "eval_gr2_timing",
        [
            "file",
            "device",
            "preset",
            "exec",
            "n",
            "compile s",
            "control steps run",
            "wall s (compile + run)",
            "ms / control step",
            "s at expert's 900 steps",
            "s worst case (5 x 360 steps)",
        ],
        eval_timing_rows,
    ),
    (
        "Demonstration generation (experts, both cameras rendered, written to disk)",
        "data_",
        ["file", "device", "run", "asked", "episodes kept", "wall s", "demos/s", "frames/s"],
        data_rows,
    ),
    (
        "Data engine: demonstrations and video clips per second (bench_datagen.py)",
        "datagen_",
        [
            "file",
            "device",
            "worlds",
            "demos",
            "demos/s",
            "demos/s steady",
            "clips",
            "clips/s",
            "clips/s steady",
            "compile s",
        ],
        datagen_rows,
    ),
    (
        "Scripted experts, single-task starts",
        "experts_",
        ["file", "device", "variants", "starts per task", "worst task", "mean", "wall s"],
        experts_rows,
    ),
]


# Results whose layout is their own, each with a Markdown report beside it or described in the
# README: listed under the tables rather than tabulated.
OWN_REPORT = {
    "code_patch_cpu": "GR-2 tiny on 16x16 codes, a token per code vs 2x2 per token",
    "compile_cache_cpu": "entry points run twice with the persistent compilation cache",
    "control_cpu": "mink tracking timings and the deployment loop, in control_cpu.md",
    "state_angles_cpu": "TCP euler angles: flips at +-pi and their stats, state_angles_cpu.md",
    "state_wrap_cpu": "fine-tune with plain vs wrapped euler-angle stats, state_wrap_cpu.md",
    "gripper_cpu": "does a short fine-tune learn the gripper? loss weight, state in the head",
    "gripper_long_cpu": "the reference gripper run of gripper_cpu.md, five times as long",
    "gripper_long_hs_cpu": "state in the head + weight 1 for 1,500 steps, gripper_long_hs_cpu.md",
    "gripper_seed1_cpu": "gripper_cpu.md reference and head_state_w1, seed 1: gripper_seeds_cpu.md",
    "gripper_seed2_cpu": "the same at seed 2; the three seeds side by side in gripper_seeds_cpu.md",
    "eval_parts_cpu": "eval-sim in parts, paused and resumed, against one batch: eval_parts_cpu.md",
    "gr2_grid_cost_analytic": "GR-2 tokens and FLOPs per sample: 8x8, 16x16, 16x16 in 2x2 codes",
    "video_yield_cpu": "video corpus yield of the default preset, fixed vs achievement clips",
    "user_pass_cpu": "pretrain, finetune and eval-sim from a fresh clone, in user_pass_cpu.md",
    "text_encoder_cpu": "our MiniLM-L6 against sentence-transformers' stored vectors",
    "test_suite_cpu": "`make test` wall-clock by XLA optimization level, in test_suite_cpu.md",
    "learn_open_drawer_cpu": "does GR-2 learn a task? tiny on open_drawer, 20 starts: results.md",
    "profile_datagen_h200_1024": "data generation by phase, 1,024 worlds: data_h200_b4096.md",
    "profile_datagen_h200_4096": "the same at 4,096 worlds, in data_h200_b4096.md",
    "profile_datagen_h200_4096_codes": "the same with the encoder on the device (docs/status.md)",
    "profile_datagen_h200_2048_codes": "2,048 worlds, frames drawn after the chunk (reverted): "
    "the cost of a live step's physics, rendering and encoding",
    "one_lease_h100_20k": "the one-lease recipe's stages and the shipped policy, in report.md",
}

# Entries of results/ that are neither a results JSON nor a report beside one: described where
# known (an entry missing here is listed by name).
OTHER = {
    "code_patch_cpu_frames": "predicted vs real frames of the two code_patch_cpu runs",
    "datagen_h100_12k_longest_first": "the data stage of a 12,397-demonstration lease, its log",
    "engine_bench_h200_session32": "the data-engine benchmarks of an H200 lease, their log",
    "engine_bench_h200_session33": "the live-step packs against the engine before, one H200",
    "engine_bench_h200_session34": "longest-first singles; frames drawn after the chunk "
    "(reverted); 4,096 worlds; the profile, one H200",
    "finetune_tiny_cpu": "`make finetune`'s default run end to end (wallclock.json, summary.md)",
    "gripper_seeds_cpu": "gripper_cpu's reference and head_state_w1 at three seeds, side by side",
    "issue9_tiny_cpu": "the issue-9 recipe end to end at tiny scale (results.md)",
    "pretrain_tiny_cpu": "`make pretrain`'s default run end to end (wallclock.json, summary.md)",
}

# results/archive/: runs a later measurement of the same thing replaced, kept for the history
# the docs tell (they cite them as archive/<name>): what each was and what replaced it.
SUPERSEDED = {
    "data_h100_bench": "session 10's generator, 400 rollouts; data_h200_b4096, datagen_h200",
    "datagen_h200_session33": "the live-step packs, singles in plan order, 157/s; datagen_h200",
    "datagen_h200_before_live_packs": "every step's frames encoded, 136/s; datagen_h200",
    "eval_expert_cpu": "n = 8, experts before the chain fixes; eval_expert_cpu_n100",
    "eval_expert_cpu_n100_before_chain_fixes": "experts before the chain fixes; "
    "eval_expert_cpu_n100",
    "eval_expert_h100_session2_first": "1000 sequences, experts before the chain fixes; "
    "eval_expert_h200",
    "experts_cpu_D_n4_after_chain_fixes": "4 starts per task on D; experts_h100_D (100 starts)",
    "model_h100": "B before the layernorm + GELU VJPs; model_h100_norm_gelu_vjp, "
    "model_h100_b32_loop",
    "one_lease_h100": "12,397 demonstrations, avg len 0.74; one_lease_h100_20k",
    "sim_cpu_host_check_2026-12-16": "the host's speed on a slow day, for test_suite_cpu.md; "
    "the simulator's figures are sim_cpu's",
    "sim_cpu_host_check_2026-12-23": "the same on a slow day of session 25",
    "sim_cpu_host_check_2026-12-23_late": "the same, after that session's last test run",
    "tokenizer_default_h100_video_2048x120_by_variant": "f8 (8x8 codes), the last 8x8 default; "
    "tokenizer_f4_h100_video_2048x120_8000steps",
    "tokenizer_default_h100_video_large": "f8, 4,000 steps, judged on the corpus's last clips; "
    "tokenizer_f4_h100_video_2048x120_8000steps",
    "tokenizer_default_h200_video_2048x120_augmented_2452steps": "f8 + augmentation, 2,452 "
    "steps (time box); tokenizer_f4_h100_video_2048x120_8000steps",
    "tokenizer_default_h200_video_large_spread": "f8 on the 1,024-rollout corpus; "
    "tokenizer_f4_h100_video_2048x120_8000steps",
}


def table_prefix(name: str) -> str | None:
    """The longest table prefix the file name starts with: its tables (eval_gr2_timing_* go
    to the timing table, not to the "eval_" one; tokenizer_split_* likewise). A recipe's
    evaluation (`<recipe>/eval`) is an evaluation."""
    if name.endswith("/eval"):
        return "eval_"
    return max((p for _, p, _, _ in TABLES if name.startswith(p)), key=len, default=None)


def load(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def result_files() -> list[tuple[str, dict]]:
    """(name, content) of every results JSON (eval runs are folders with results.json)."""
    out = []
    for p in sorted(RESULTS.iterdir()):
        if p == ARCHIVE:
            continue
        # eval runs, tokenizer reports, a recipe's evaluation (one_lease_<card>/eval/)
        for inner in ("results.json", "report.json", "eval/results.json"):
            if p.is_dir() and (p / inner).exists():
                out.append((str(Path(p.name, inner).parent), load(p / inner)))
        if p.suffix == ".json" and not p.name.startswith("SUMMARY"):
            out.append((p.stem, load(p)))
    return [(n, d) for n, d in out if isinstance(d, dict)]


def entry_name(p: Path) -> str:
    """A results/ entry's name: a folder's own, a file's stem (x.json and x.md are one entry)."""
    return p.name if p.is_dir() else p.stem


def other_entries(files: list[tuple[str, dict]]) -> list[str]:
    """results/ entries no table row or OWN_REPORT line names (a report beside its JSON is
    named by the JSON's row): folders of reports and figures, logs, lone reports."""
    named = {Path(n).parts[0] for n, _ in files} | set(OWN_REPORT)
    return sorted(
        {
            entry_name(p)
            for p in RESULTS.iterdir()
            if p != ARCHIVE and not p.name.startswith("SUMMARY") and entry_name(p) not in named
        }
    )


def _device_of(d) -> str | None:
    if not isinstance(d, dict):
        return None
    for where in (d, d.get("config"), d.get("throughput")):
        if isinstance(where, dict) and isinstance(where.get("device"), str):
            return where["device"]
    return None


def archive_rows() -> list[list[str]]:
    """One row per archived entry: its name and files, the device it names, what replaced it."""
    if not ARCHIVE.is_dir():
        return []
    entries: dict[str, list[Path]] = {}
    for p in sorted(ARCHIVE.iterdir()):
        entries.setdefault(entry_name(p), []).append(p)
    rows = []
    for name, paths in entries.items():
        device = None
        for p in paths:
            inner = ("report.json", "results.json", "eval/results.json") if p.is_dir() else ("",)
            for i in inner:
                q = p / i if i else p
                if q.suffix == ".json" and q.exists():
                    device = device or _device_of(load(q))
            if device is None and p.suffix == ".md":  # an eval report's line "..., device=X"
                text = p.read_text(errors="replace")
                if "device=" in text:
                    device = text.split("device=", 1)[1].split("\n", 1)[0].strip()
        kinds = ", ".join("folder" if p.is_dir() else p.suffix for p in paths)
        rows.append([f"archive/{name}", kinds, device or "-", SUPERSEDED.get(name, "-")])
    return rows


def table_lines(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table: the header, its rule, one line per row."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]


def markdown(files: list[tuple[str, dict]]) -> str:
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Benchmark results",
        "",
        f"Collected {now} by `benchmarks/results_table.py` on {platform.node()} (Python "
        f"{platform.python_version()}) from the files in `benchmarks/results/`; each row names "
        "the device and the file it comes from (the file holds the versions). Ceilings: "
        "one H100 80 GB with jax 0.11.2 (matmul 768 TFLOP/s, MJX 375k world-steps/s, render 486k "
        "frames/s, cuDNN causal attention 248 TFLOP/s; MFU is against the 989 TFLOP/s datasheet).",
        "",
    ]
    unknown = []
    for title, prefix, header, rows_of in TABLES:
        rows = []
        for name, d in files:
            if prefix != table_prefix(name) or name in OWN_REPORT:  # its own report, below
                continue
            try:
                rows += rows_of(name, d)
            except (KeyError, TypeError, ValueError):
                unknown.append(name)
        if not rows:
            continue
        lines += [f"## {title}", "", *table_lines(header, rows), ""]
    own = [f"`{n}`: {OWN_REPORT[n]}" for n, _ in files if n in OWN_REPORT]
    if own:
        lines += ["Files with a layout of their own: " + "; ".join(own) + ".", ""]
    if unknown:
        lines += ["Files not tabulated (other layout): " + ", ".join(sorted(set(unknown))), ""]
    other = [f"`{n}`" + (f": {OTHER[n]}" if n in OTHER else "") for n in other_entries(files)]
    if other:
        lines += ["Other entries (reports, logs, figures): " + "; ".join(other) + ".", ""]
    if archived := archive_rows():
        lines += [
            "## Archive: superseded runs",
            "",
            "Kept in `benchmarks/results/archive/` for the history the docs tell, out of the "
            "tables above: runs a later measurement of the same thing replaced, and one-off "
            "host checks.",
            "",
            *table_lines(["entry", "files", "device", "what it was; what replaced it"], archived),
            "",
        ]
    return "\n".join(lines)


def main() -> None:
    text = markdown(result_files())
    out = ROOT / "benchmarks" / "RESULTS.md"
    out.write_text(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
