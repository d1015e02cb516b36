"""Evaluation outputs: results.json, results.md, and an optional rerun recording (.rrd).

results.json: {"config", "metrics" (metrics.summarize: success rates for 1..5 in a row, average
length, score counts, per-task attempts / successes / rate / mean steps), "timing" (compile and
run seconds, world-steps/s), "sequences" (per sequence: initial state, tasks, score, steps per
subtask)}. results.md: the same as Markdown tables.

Recording (rerun-sdk): per recorded sequence `seq_XXXX/`: `static` and `wrist` (the frames the
policy saw), `imagined/<camera>` (GR-2's predicted frames, when the policy has them, logged at
the step they predict: beside the real frame of that step), `instruction` (a TextLog at each
subtask start), `events` (success / timeout marks), and the scalars `subtask` and
`subtask_step`. Timeline "step" = the rollout's control step.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from gr2jax.fileio import atomic_write_text
from gr2jax.sim.task_catalog import TASK_NAMES


def results_markdown(results: Mapping) -> str:
    m, cfg, timing = results["metrics"], results.get("config", {}), results.get("timing", {})
    rates = m["success_rates"]
    lines = [
        f"# CALVIN-protocol evaluation: {cfg.get('policy', '?')} policy",
        "",
        ", ".join(f"{k}={v}" for k, v in cfg.items() if v not in (None, "", ())),
        "",
        "| n | 1 | 2 | 3 | 4 | 5 | avg len |",
        "|---|---|---|---|---|---|---|",
        f"| {m['n']} | "
        + " | ".join(f"{rates[str(k)]:.3f}" for k in range(1, 6))
        + f" | {m['avg_len']:.2f} |",
        "",
        "Success rate of completing 1..5 tasks in a row; avg len = mean tasks completed (0..5).",
    ]
    if timing:
        lines += [
            "",
            "| compile s | run s | control steps | worlds | world-steps/s | active world-steps/s |",
            "|---|---|---|---|---|---|",
            f"| {timing['compile_s']:.1f} | {timing['run_s']:.1f} | {timing['control_steps']} "
            f"| {timing['worlds']} | {timing['world_steps_per_s']:,.0f} "
            f"| {timing['active_world_steps_per_s']:,.0f} |",
            "",
            f"A world-step is one physics step of one world ({timing['substeps']} per control "
            "step); 'active' counts only worlds whose sequence was not over yet.",
        ]
        if timing.get("parts", 1) > 1:
            lines.append(
                f"Run in {timing['parts']} parts of {timing['worlds']} worlds, one after "
                "another: times and steps are their sums."
            )
    per_task = m.get("per_task", {})
    if per_task:
        lines += [
            "",
            "| task | attempts | successes | rate | mean steps |",
            "|---|---|---|---|---|",
        ]
        for task in TASK_NAMES:
            if task in per_task:
                t = per_task[task]
                steps = f"{t['mean_steps']:.0f}" if "mean_steps" in t else "-"
                lines.append(
                    f"| {task} | {t['attempts']} | {t['successes']} | {t['rate']:.2f} | {steps} |"
                )
    return "\n".join(lines) + "\n"


def write_results(out_dir: str | Path, results: Mapping) -> tuple[Path, Path]:
    """results.json + results.md in `out_dir` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "results.json", out / "results.md"
    atomic_write_text(js, json.dumps(results, indent=1, default=_jsonable) + "\n")
    atomic_write_text(md, results_markdown(results))
    return js, md


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def steps_to_show(recording: dict, r: int) -> list[int]:
    """The recorded steps of world r while its sequence ran: up to its first inactive step,
    skipping the steps it waited between subtasks (exec=stride:M: frozen, nothing new)."""
    wait = recording.get("wait", np.zeros_like(recording["active"]))[:, r]
    shown = []
    for s in range(len(recording["t"])):
        if wait[s]:
            continue
        if not recording["active"][s, r]:
            break
        shown.append(s)
    return shown


def write_strip(
    path: str | Path, recording: Mapping, r: int, imagined_ahead: int, rows: int = 6
) -> Path | None:
    """A labelled PNG of world r's recording: `rows` steps spread over its sequence, per camera
    the real frame and, where the policy imagines frames (GR-2), the frame it predicted for
    that step (made `imagined_ahead` steps earlier). None when nothing was recorded."""
    from gr2jax.train.plots import labelled_strip

    shown = steps_to_show(recording, r)
    imagined = recording.get("imagined", {})
    # A prediction made at step s is of step s + ahead: pair it with that step's real frame.
    by_t = {int(recording["t"][s]): s for s in shown}
    pairs = [(s, by_t.get(int(recording["t"][s]) + imagined_ahead)) for s in shown]
    pairs = [(s, real) for s, real in pairs if real is not None or not imagined]
    if not pairs:
        return None
    pick = [pairs[int(i)] for i in np.linspace(0, len(pairs) - 1, min(rows, len(pairs)))]
    cams = list(recording["rgb"])
    labels, frames, names = [], [], []
    for cam in cams:
        labels += [f"{cam} real"] + ([f"{cam} predicted"] if cam in imagined else [])
    for made, real in pick:
        row = []
        for cam in cams:
            if cam in imagined:
                row += [recording["rgb"][cam][real, r], np.asarray(imagined[cam][made, r])]
            else:
                row.append(recording["rgb"][cam][made, r])
        frames.append(row)
        at = int(recording["t"][real if imagined else made])
        names.append(f"step {at}")
    from PIL import Image

    path = Path(path)
    Image.fromarray(labelled_strip(frames, labels, names)).save(path)
    return path


def write_recording(
    path: str | Path,
    recording: Mapping,
    record: Sequence[int],
    sequences: Sequence[Sequence[str]],
    instructions: Mapping[str, str],
    app_id: str = "gr2jax_eval",
    imagined_ahead: int = 0,
) -> Path:
    """Write the rollout's per-step recording (RolloutResult.recording) as an .rrd file.

    recording: leaves [steps, R, ...] (rgb {camera: uint8 [steps, R, H, W, 3]}, task, subtask,
    begin, active, wait, ok, steps, done_after, t, optionally imagined {camera: ...}).
    imagined_ahead: how many control steps ahead of its step an imagined frame is (GR-2's
    delta_t): it is logged at step t + imagined_ahead, so the viewer shows a prediction beside
    the real frame it predicts rather than beside the frame it was predicted from.
    """
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(app_id)
    rec.save(str(path))
    for r, seq in enumerate(record):
        root = f"seq_{seq:04d}"
        rec.log(f"{root}/tasks", rr.TextDocument("\n".join(sequences[seq])), static=True)
        for s in steps_to_show(recording, r):
            rec.set_time("step", sequence=int(recording["t"][s]))
            task = TASK_NAMES[int(recording["task"][s, r])]
            sub = int(recording["subtask"][s, r])
            if recording["begin"][s, r]:
                rec.log(
                    f"{root}/instruction",
                    rr.TextLog(f"subtask {sub + 1}: {task}: {instructions[task]}"),
                )
            for cam, frames in recording["rgb"].items():
                rec.log(f"{root}/{cam}", rr.Image(frames[s, r]))
            if imagined := recording.get("imagined", {}):
                rec.set_time("step", sequence=int(recording["t"][s]) + imagined_ahead)
                for cam, frames in imagined.items():
                    rec.log(f"{root}/imagined/{cam}", rr.Image(np.asarray(frames[s, r])))
                rec.set_time("step", sequence=int(recording["t"][s]))
            rec.log(f"{root}/subtask", rr.Scalars(float(sub)))
            rec.log(f"{root}/subtask_step", rr.Scalars(float(recording["steps"][s, r])))
            if recording["ok"][s, r]:
                rec.log(f"{root}/events", rr.TextLog(f"success: {task}"))
            elif recording["done_after"][s, r]:
                rec.log(
                    f"{root}/events",
                    rr.TextLog(f"failed: {task} (timeout)", level=rr.TextLogLevel.WARN),
                )
    rec.flush()
    write_strip(path.with_name("predicted_vs_real.png"), recording, 0, imagined_ahead)
    return path
