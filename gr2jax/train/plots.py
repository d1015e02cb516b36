"""Human-readable outputs of a training run: loss curve PNG, summary JSON/Markdown, labelled
image strips (the predicted-vs-real frames are gr2jax/train/predictions.py's)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

CURVE_SIZE = (640, 360)


def read_metrics(run_dir: Path) -> list[dict]:
    path = Path(run_dir) / "metrics.jsonl"
    return (
        [json.loads(line) for line in path.read_text().splitlines() if line]
        if path.exists()
        else []
    )


def loss_curve_png(records: list[dict], path: Path, *, key: str = "loss") -> Path:
    """Train (blue) and validation (orange) `key` against step, log-free linear axes."""
    w, h = CURVE_SIZE
    margin = 50
    img = Image.new("RGB", (w, h), "white")
    draw = ImageDraw.Draw(img)
    series = {
        split: [(r["step"], r[key]) for r in records if r.get("split") == split and key in r]
        for split in ("train", "val")
    }
    points = [p for s in series.values() for p in s]
    if points:
        xs, ys = zip(*points, strict=True)
        x0, x1 = min(xs), max(max(xs), min(xs) + 1)
        y0, y1 = min(ys), max(max(ys), min(ys) + 1e-6)

        def to_px(x, y):
            return (
                margin + (x - x0) / (x1 - x0) * (w - 2 * margin),
                h - margin - (y - y0) / (y1 - y0) * (h - 2 * margin),
            )

        draw.rectangle([margin, margin, w - margin, h - margin], outline="black")
        for split, colour in (("train", (31, 119, 180)), ("val", (255, 127, 14))):
            pts = [to_px(x, y) for x, y in series[split]]
            if len(pts) > 1:
                draw.line(pts, fill=colour, width=2)
            for p in pts if split == "val" else []:
                draw.ellipse([p[0] - 3, p[1] - 3, p[0] + 3, p[1] + 3], fill=colour)
        draw.text((margin, 10), f"{key}: train (blue), validation (orange)", fill="black")
        draw.text((margin, h - margin + 8), f"step {x0} .. {x1}", fill="black")
        draw.text((5, margin - 14), f"{y1:.3f}", fill="black")
        draw.text((5, h - margin), f"{y0:.3f}", fill="black")
    img.save(path)
    return path


def write_summary(run_dir: Path, config: dict) -> dict:
    run_dir = Path(run_dir)
    records = read_metrics(run_dir)
    train = [r for r in records if r["split"] == "train"]
    val = [r for r in records if r["split"] == "val"]
    summary = {
        "kind": config.get("kind"),
        "preset": config.get("job", {}).get("preset"),
        "steps": train[-1]["step"] if train else 0,
        "first_train_loss": train[0]["loss"] if train else None,
        "final_train_loss": train[-1]["loss"] if train else None,
        "final_val_loss": val[-1]["loss"] if val else None,
        "final_val_video_acc": val[-1].get("video_acc") if val else None,
        "tokens_per_s": train[-1].get("tokens_per_s") if train else None,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    rows = "\n".join(
        f"| {k} | {v if not isinstance(v, float) else f'{v:.4g}'} |" for k, v in summary.items()
    )
    (run_dir / "summary.md").write_text(
        f"# {summary['kind']} run\n\n| what | value |\n|---|---|\n{rows}\n\n"
        "![loss](loss_curve.png)\n"
    )
    loss_curve_png(records, run_dir / "loss_curve.png")
    return summary


def samples_to_show(target_mask, n: int = 4) -> np.ndarray:
    """Indices of up to n batch samples whose newest step has a real target frame.

    target_mask: bool [B, T]. A window whose newest step is within delta_t of its episode's end
    has no frame delta_t ahead (the window repeats the last frame there), so showing it as
    "real" would pair a prediction with the wrong frame; such samples are shown only when no
    other is left."""
    has_target = np.flatnonzero(np.asarray(target_mask)[:, -1])
    return has_target[:n] if len(has_target) else np.arange(min(n, len(target_mask)))


STRIP_SCALE = 2  # 64-pixel frames are shown at twice their size
LABEL_HEIGHT = 14


def labelled_strip(
    rows: list[list[np.ndarray]], labels: list[str], row_labels: list[str] | None = None
) -> np.ndarray:
    """uint8 [H, W, 3]: equally sized frames in rows (each column titled by `labels`, each row
    by `row_labels`), scaled by STRIP_SCALE, with a 2-pixel white gap between columns."""
    h, w = rows[0][0].shape[:2]
    th, tw = h * STRIP_SCALE, w * STRIP_SCALE
    left = 70 if row_labels else 0
    cols = len(labels)
    img = Image.new(
        "RGB", (left + cols * tw + (cols - 1) * 2, LABEL_HEIGHT + len(rows) * th), "white"
    )
    draw = ImageDraw.Draw(img)
    for c, label in enumerate(labels):
        draw.text((left + c * (tw + 2) + 3, 1), label, fill="black")
    for r, row in enumerate(rows):
        y = LABEL_HEIGHT + r * th
        if row_labels:
            draw.text((3, y + th // 2 - 5), row_labels[r], fill="black")
        for c, frame in enumerate(row):
            tile = Image.fromarray(np.asarray(frame, np.uint8)).resize((tw, th), Image.NEAREST)
            img.paste(tile, (left + c * (tw + 2), y))
    return np.asarray(img)
