"""What do 2x2 code blocks per image token cost GR-2 in quality, and what do they save in time?

    python benchmarks/ablate_code_patch.py tokenizer=/tmp/cp/tok_f4 data=data/video_default \
        steps=300 batch_size=4 root=/tmp/cp/runs \
        ["runs=p1:grid=16 code_patch=1;p2:grid=16 code_patch=2"] \
        out=benchmarks/results/code_patch_cpu.json

Pre-trains the same GR-2 preset (tiny by default) several times on one tokenizer's token store,
each run a named set of `experiments/pretrain.py` overrides, with the same data, steps, batch,
seed and validation episodes, and tabulates per run: wall-clock, steps/s, transformer tokens
and image codes per second, the final train loss, and the validation video cross-entropy and
code accuracy. The cross-entropy is per code in every run, so runs on one tokenizer compare
directly. Writes the JSON and a Markdown table beside it (.md); each run keeps its run dir
(summary, loss curve, predicted-vs-real frames) under `root`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from gr2jax.train.plots import read_metrics

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RUNS = "p1:grid=16 code_patch=1;p2:grid=16 code_patch=2"


def parse_runs(text: str) -> dict[str, list[str]]:
    """ "name:k=v k=v;name:..." -> {name: [k=v, ...]} (in order; names must be unique)."""
    runs = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, sep, args = part.partition(":")
        if not sep or not name:
            raise SystemExit(f"runs entry {part!r}: expected name:key=value key=value")
        if name in runs:
            raise SystemExit(f"runs: {name!r} named twice")
        runs[name] = args.split()
    return runs


def run_one(name: str, overrides: list[str], common: list[str], root: Path) -> dict:
    run_dir = root / name
    argv = [*common, *overrides, f"run_dir={run_dir}"]
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(ROOT / "experiments/pretrain.py"), *argv])
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise SystemExit(f"run {name!r} failed (exit {proc.returncode}): pretrain.py {argv}")
    summary = json.loads((run_dir / "summary.json").read_text())
    metrics = read_metrics(run_dir)
    train = [m for m in metrics if m["split"] == "train"]
    val = [m for m in metrics if m["split"] == "val"]
    return {
        "name": name,
        "overrides": overrides,
        "wall_s": round(wall, 1),
        "steps_per_s": train[-1]["steps_per_s"],
        "tokens_per_s": train[-1]["tokens_per_s"],
        "first_train_loss": summary["first_train_loss"],
        "final_train_loss": summary["final_train_loss"],
        "val_curve": [(m["step"], m["video_ce"], m["video_acc"]) for m in val],
        "final_val_video_ce": val[-1]["video_ce"],
        "final_val_video_acc": val[-1]["video_acc"],
        "run_dir": str(run_dir),
    }


def markdown(result: dict) -> str:
    lines = [
        f"# {result['what']}",
        "",
        f"Device: {result['device']}. Common: `{' '.join(result['common'])}`.",
        "",
        "| run | overrides | wall s | steps/s | tokens/s | train loss first -> last "
        "| val video CE | val code acc |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result["runs"]:
        lines.append(
            f"| {r['name']} | `{' '.join(r['overrides'])}` | {r['wall_s']:.0f} "
            f"| {r['steps_per_s']:.2f} | {r['tokens_per_s']:.0f} "
            f"| {r['first_train_loss']:.2f} -> {r['final_train_loss']:.2f} "
            f"| {r['final_val_video_ce']:.3f} | {r['final_val_video_acc']:.3f} |"
        )
    if result.get("note"):
        lines += ["", result["note"]]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> None:
    opts = dict(a.split("=", 1) for a in argv)
    for key in ("tokenizer", "out"):
        if key not in opts:
            raise SystemExit(f"{key}= is required (see the module docstring)")
    runs = parse_runs(opts.get("runs", DEFAULT_RUNS))
    root = Path(opts.get("root", "/tmp/ablate_code_patch"))
    common = [
        f"tokenizer={opts['tokenizer']}",
        f"data={opts.get('data', 'data/video_default')}",
        f"preset={opts.get('preset', 'tiny')}",
        f"steps={opts.get('steps', 300)}",
        f"batch_size={opts.get('batch_size', 4)}",
        f"val_every={opts.get('val_every', 50)}",
        f"ckpt_every={opts.get('steps', 300)}",
        "record=true",
    ]
    import jax  # after the subprocess-free parts, so a bad argument fails fast

    result = {
        "device": f"{jax.devices()[0].device_kind} ({os.cpu_count()} host cores)",
        "what": "GR-2 pre-training on one tokenizer's codes, one run per set of overrides",
        "common": common,
        "runs": [],
        "note": opts.get("note", ""),
    }
    out = Path(opts["out"])
    for name, overrides in runs.items():
        result["runs"].append(run_one(name, overrides, common, root))
        out.write_text(json.dumps(result, indent=1) + "\n")  # each finished run is kept
        out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main(sys.argv[1:])
