"""The claims table (issue 40): the rows of finished claims roots -> table.json, table.md and a
labelled bar chart beside GR-1's published ablation and GR-2's figure.

    python experiments/recipes/claims.py table=ROOT,ROOT,... out=benchmarks/results/claims_h100
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from PIL import Image, ImageDraw

from gr2jax.errors import InputError
from gr2jax.fileio import atomic_write_text

# Published CALVIN average lengths (GR-1 and GR-2 papers): PyBullet CALVIN with a Franka arm.
PUBLISHED = {
    "GR-1 scratch, ABCD -> D": 3.33,
    "GR-1 video pre-trained, ABCD -> D": 4.21,
    "GR-1 scratch, ABC -> D": 2.4,
    "GR-1 video pre-trained, ABC -> D": 3.06,
    "GR-2, ABCD -> D": 4.64,
}
# Pre-trained minus scratch, mean of the seeds (issue 40's targets): the pairs and the margin.
TARGETS = {("a", "b"): None, ("c", "d"): 0.5, ("e", "f"): 0.3}
LABELS = {
    "a": "pre-trained, 100% ABCD",
    "b": "scratch, 100% ABCD",
    "c": "pre-trained, 10% ABCD",
    "d": "scratch, 10% ABCD",
    "e": "pre-trained, ABC -> D",
    "f": "scratch, ABC -> D",
}


def read_roots(roots: list[Path]) -> tuple[list[dict], list[dict]]:
    """(rows of every root, sorted by arm and seed; each pre-trained root's corpus and loss)."""
    rows, corpora = [], []
    for root in roots:
        arms = root / "arms.json"
        if not arms.is_file():
            raise InputError(f"{arms}: missing; expected a claims root with evaluated arms")
        try:
            got = json.loads(arms.read_text())
            rows += got["rows"]
            pre = got.get("pretraining") or {}
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
            raise InputError(f"{arms}: not the arms.json a claims run writes") from None
        if pre.get("steps"):
            corpora.append({"root": str(root), **pre})
    return sorted(rows, key=lambda r: (r["arm"], r["seed"])), corpora


def arm_means(rows: list[dict]) -> dict[str, dict]:
    out = {}
    for arm in sorted({r["arm"] for r in rows}):
        lens = [r["avg_len"] for r in rows if r["arm"] == arm]
        out[arm] = {"avg_len": statistics.fmean(lens), "seeds": len(lens), "runs": lens}
    return out


def pair_gaps(means: dict[str, dict]) -> list[dict]:
    """Pre-trained minus scratch per pair whose two arms were run, against its target."""
    gaps = []
    for (pre, scratch), target in TARGETS.items():
        if pre in means and scratch in means:
            gap = means[pre]["avg_len"] - means[scratch]["avg_len"]
            met = None if target is None else gap >= target
            gaps.append({"pair": f"{pre}-{scratch}", "gap": gap, "target": target, "met": met})
    return gaps


def write_table(roots: list[Path], out: Path) -> dict:
    rows, corpora = read_roots(roots)
    means = arm_means(rows)
    table = {
        "rows": rows,
        "pretraining": corpora,
        "means": means,
        "gaps": pair_gaps(means),
        "leases": len(roots),
        "published": PUBLISHED,
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "table.json", json.dumps(table, indent=1) + "\n")
    atomic_write_text(out / "table.md", table_markdown(table))
    chart_png(means, out / "chart.png")
    return table


def table_markdown(table: dict) -> str:
    lines = [
        "# GR-2's claims in our world: video pre-training against scratch",
        "",
        f"CALVIN's protocol on D, {len(table['rows'])} runs from {table['leases']} roots "
        "(a root: one lease, its arms sharing their data and pre-training).",
        "",
        "| arm | pre-trained | data | seed | subset sha256 | n | 1 / 2 / 3 / 4 / 5 | avg len "
        "| stats / video / tokenizer from | device s (own + shared) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        rates = " / ".join(f"{x:.3f}" for x in r["success"])
        sha = (r["subset_sha"] or "-")[:12]
        sources = (
            f"{r['stats_variants']} / {r['video_variants'] or '-'} / {r['tokenizer_variants']}"
        )
        lines.append(
            f"| {r['arm']} | {'yes' if r['pretrained'] else 'no'} "
            f"| {r['data_fraction']:.0%} of {r['train_variants']} | {r['seed']} | {sha} "
            f"| {r['n']} | {rates} | {r['avg_len']:.2f} | {sources} "
            f"| {r['device_seconds']:.0f} + {r['shared_device_seconds']:.0f} |"
        )
    lines += ["", "| pair | pre-trained minus scratch (mean of seeds) | target | met |"]
    lines += ["|---|---|---|---|"]
    for g in table["gaps"]:
        target = "-" if g["target"] is None else f">= {g['target']}"
        met = "-" if g["met"] is None else ("yes" if g["met"] else "no")
        lines.append(f"| {g['pair']} | {g['gap']:+.2f} | {target} | {met} |")
    if table["pretraining"]:
        lines += ["", "| pre-training of root | clips | frames | scenes | steps | held-out loss |"]
        lines += ["|---|---|---|---|---|---|"]
        for p in table["pretraining"]:
            loss = p.get("held_out_video_loss")
            loss = "-" if loss is None else f"{loss:.3f}"
            lines.append(
                f"| {Path(p['root']).name} | {p.get('clips')} | {p.get('frames')} "
                f"| {p.get('scenes')} | {p['steps']} | {loss} |"
            )
    lines += [
        "",
        "Published (PyBullet CALVIN, a Franka arm: the same protocol, another world):",
        "",
    ]
    lines += ["| model | avg len |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in table["published"].items()]
    return "\n".join(lines) + "\n"


def chart_png(means: dict[str, dict], path: Path) -> Path:
    """Bars of avg len: our arms (mean of seeds, each seed a dot), then the published figures
    (hatched grey, labelled PyBullet CALVIN), on one 0-5 axis."""
    bars = [(LABELS[a], m["avg_len"], m["runs"], "ours") for a, m in means.items()]
    bars += [(k, v, [], "published") for k, v in PUBLISHED.items()]
    w, h, left, bottom, top = 980, 420, 60, 150, 40
    img = Image.new("RGB", (w, h), "white")
    draw = ImageDraw.Draw(img)
    y_of = lambda v: h - bottom - (h - bottom - top) * v / 5.0  # noqa: E731
    for tick in range(6):
        y = y_of(tick)
        draw.line([(left, y), (w - 10, y)], fill=(225, 225, 225))
        draw.text((left - 30, y - 6), str(tick), fill="black")
    draw.text((left, 10), "CALVIN avg len (5 = every subtask of every sequence)", fill="black")
    slot = (w - left - 20) / max(len(bars), 1)
    for i, (label, value, runs, kind) in enumerate(bars):
        x0 = left + i * slot + slot * 0.15
        x1 = x0 + slot * 0.7
        colour = (70, 120, 200) if kind == "ours" else (170, 170, 170)
        if "scratch" in label and kind == "ours":
            colour = (230, 150, 60)
        draw.rectangle([x0, y_of(value), x1, y_of(0)], fill=colour)
        for r in runs:
            cx, cy = (x0 + x1) / 2, y_of(r)
            draw.ellipse([cx - 3, cy - 3, cx + 3, cy + 3], outline="black")
        draw.text((x0, y_of(value) - 14), f"{value:.2f}", fill="black")
        for j, part in enumerate(_wrap(label, 14)):
            draw.text((x0, h - bottom + 6 + 12 * j), part, fill="black")
        if kind == "published":
            draw.text((x0, h - bottom + 6 + 12 * 4), "(PyBullet)", fill=(90, 90, 90))
    img.save(path)
    return path


def _wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return [*lines, line] if line else lines
