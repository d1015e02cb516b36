"""What a code grid costs a GR-2 training step, analytically: tokens per sample, parameters and
model FLOPs per sample (fwd + bwd, `bench_model.train_flops`, the formula behind every MFU
figure) on parameter shapes from jax.eval_shape. No device work: runs anywhere in seconds.

    python benchmarks/grid_cost.py out=benchmarks/results/gr2_grid_cost_analytic.json

Rows: presets S and B, pre-training and fine-tuning, at 8x8 codes per view (the `f8`
tokenizer, downsample 8 on 64x64 frames), 16x16 codes (downsample 4, the `default` tokenizer)
with one token per code, and 16x16 codes in 2x2 blocks per token (`code_patch=2`: the 8x8 grid's
tokens, what the jobs pick on a 16x16 store).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_model import attention_flops, train_flops  # noqa: E402

from gr2jax.config import get_preset  # noqa: E402
from gr2jax.model import count_params, init_params  # noqa: E402
from gr2jax.model.gr2 import make_layout  # noqa: E402

CODE_GRIDS = ((8, 1), (16, 1), (16, 2))  # (grid, code_patch)


def cost_row(preset: str, grid: int, code_patch: int, mode: str) -> dict:
    cfg = dataclasses.replace(get_preset("gr2", preset), grid=grid, code_patch=code_patch)
    finetune = mode == "finetune"
    params = jax.eval_shape(lambda: init_params(jax.random.key(0), cfg, finetune=finetune))
    seq = make_layout(cfg, finetune=finetune).length
    flops = train_flops(cfg, params, 1, seq)
    attention = attention_flops(cfg, 1, seq)
    return {
        "preset": preset,
        "grid": grid,
        "code_patch": code_patch,
        "mode": mode,
        "tokens": seq,
        "params": count_params(params),
        "tflop_per_sample": round(flops / 1e12, 3),
        "attention_share": round(attention / flops, 2),
    }


def _finetune_params(cfg) -> int:
    return count_params(jax.eval_shape(lambda: init_params(jax.random.key(0), cfg)))


def summary(rows: list[dict]) -> str:
    def flop(p, g, cp):
        (r,) = [
            r
            for r in rows
            if (r["preset"], r["grid"], r["code_patch"], r["mode"]) == (p, g, cp, "pretrain")
        ]
        return r["tflop_per_sample"]

    parts = []
    for p in ("S", "B"):
        base = flop(p, 8, 1)
        parts.append(
            f"{p}: 16x16 codes cost {flop(p, 16, 1) / base:.1f}x the FLOPs of 8x8 with a token "
            f"per code, {flop(p, 16, 2) / base:.2f}x in 2x2 blocks (code_patch=2)"
        )
    return "; ".join(parts) + " (pre-training, per sample)"


def main(argv: list[str]) -> None:
    opts = dict(a.split("=", 1) for a in argv)
    rows = [
        cost_row(p, g, cp, mode)
        for p in ("S", "B")
        for g, cp in CODE_GRIDS
        for mode in ("pretrain", "finetune")
    ]
    result = {
        "device": "none: analytic model FLOPs (benchmarks/bench_model.py train_flops) on "
        "parameter shapes from jax.eval_shape, computed on the 2-core CPU "
        "(python benchmarks/grid_cost.py)",
        "what": "what the code grid costs a GR-2 training step: tokens, parameters and model "
        "FLOPs per sample (fwd + bwd, attention counted dense as in MFU; StepCausal computes "
        "about half of that attention) at 8x8 codes per view, 16x16 codes with a token per "
        "code, and 16x16 codes in 2x2 blocks per token (code_patch=2)",
        "summary": summary(rows),
        "rows": rows,
        "per_view_codes_parameters": {
            "what": "fine-tuning parameters of preset B (count_params on jax.eval_shape), one "
            "shared code table and video head vs one per view (2 views)",
            "shared": _finetune_params(get_preset("gr2", "B")),
            "per_view_codes": _finetune_params(
                dataclasses.replace(get_preset("gr2", "B"), per_view_codes=True)
            ),
        },
    }
    text = json.dumps(result, indent=1)
    print(text)
    if "out" in opts:
        Path(opts["out"]).write_text(text + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
