"""What the fine-tune ablations share (ablate_gripper.py, ablate_state_wrap.py): their options,
one fine-tune per variant read back as its validation curve, and the curve as a Markdown table."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from gr2jax.train import pipeline

# Options every ablation takes (values as typed; each script adds its own).
FINETUNE_OPTIONS = {
    "data": "data/demos_default",
    "init": "runs/pretrain_tiny",
    "preset": "tiny",
    "val_episodes": "6",
    "batch_size": "4",
}


def parse_options(argv: Sequence[str], defaults: dict) -> dict:
    opts = dict(defaults)
    for a in argv:
        key, _, value = a.partition("=")
        if key not in opts:
            raise SystemExit(f"unknown argument {a!r}; expected one of {sorted(opts)}")
        opts[key] = value
    return opts


def finetune_job(opts: dict, run_dir: Path, seed: int, overrides: Sequence[str] = ()):
    """The FinetuneConfig of one variant: the options, one checkpoint at the end, no recording,
    then the variant's key=value overrides."""
    base = pipeline.FinetuneConfig(
        preset=opts["preset"],
        data=opts["data"],
        init=opts["init"],
        run_dir=str(run_dir),
        steps=int(opts["steps"]),
        batch_size=int(opts["batch_size"]),
        val_episodes=int(opts["val_episodes"]),
        val_every=int(opts["val_every"]),
        ckpt_every=int(opts["steps"]),
        seed=seed,
        record=False,
    )
    return pipeline.job_overrides(base, list(overrides))


def run_job(job) -> tuple[float, list[dict]]:
    """Fine-tune `job`; (wall seconds, its validation records in step order)."""
    t0 = time.perf_counter()
    pipeline.run_finetune(job)
    wall = time.perf_counter() - t0
    rows = [json.loads(x) for x in (Path(job.run_dir) / "metrics.jsonl").read_text().splitlines()]
    return wall, [r for r in rows if r.get("split") == "val"]


def curve_table(
    runs: list[dict], key: str, labels: dict[str, Callable[[dict], str]], fmt: str = ".4f"
) -> list[str]:
    """A Markdown table of each run's validation `key` per step (`fmt` each); `labels`:
    header -> the run's cell, for the columns before the steps."""
    steps = [c["step"] for c in runs[0]["val_curve"]]
    lines = [
        "| " + " | ".join([*labels, *(f"step {s}" for s in steps)]) + " |",
        "|" + "---|" * (len(labels) + len(steps)),
    ]
    for r in runs:
        cells = [fn(r) for fn in labels.values()] + [format(c[key], fmt) for c in r["val_curve"]]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def device_name() -> str:
    import jax

    return f"{jax.devices()[0].platform} ({platform.machine()}, {jax.device_count()} dev)"


def write_results(res: dict, out: str | Path, markdown: Callable[[dict], str]) -> dict:
    """<out>.json and <out>.md (also printed)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(res))
    print(markdown(res))
    return res
