"""The generalisation table (issue 41): evaluation results in each setting -> table.json,
table.md and a labelled bar chart, one row per (setting, policy).

    python experiments/generalisation_table.py runs=runs/eval/a,runs/eval/b \
        out=benchmarks/results/generalisation_h200

runs= are eval_sim.py out= folders (each with results.json). A row's `success` is the rate of
the first subtask (a single task from CALVIN's initial states, GR-2's multi-task figure);
`avg_len` is CALVIN's. Each unseen setting is also given as a fraction of the same policy's
`simple` row (issue 41's target: >= 0.7).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from PIL import Image, ImageDraw

from gr2jax import cli
from gr2jax.errors import InputError
from gr2jax.fileio import atomic_write_text

POLICY_ORDER = ("expert", "gr2", "gr2_augmented", "random")
COLOURS = {
    "expert": (120, 120, 120),
    "gr2": (70, 120, 200),
    "gr2_augmented": (60, 170, 110),
    "random": (230, 150, 60),
}


@dataclasses.dataclass(frozen=True)
class Options:
    runs: tuple[str, ...] = ()  # eval_sim.py out= folders
    out: str = ""  # the table's folder


def read_row(run: Path) -> dict:
    path = run / "results.json"
    try:
        got = json.loads(path.read_text())
        config, m = got["config"], got["metrics"]
        rates = [m["success_rates"][str(k)] for k in range(1, 6)]  # keys "1".."5"
        row = {
            "setting": config.get("setting", "simple"),
            "policy": config["policy"],
            "n": int(m["n"]),
            "success": float(rates[0]),
            "success_rates": [float(x) for x in rates],
            "avg_len": float(m["avg_len"]),
            "device": config.get("device"),
            "source": str(run),
        }
    except FileNotFoundError:
        raise InputError(f"{path}: missing; expected an eval_sim.py out= folder") from None
    except (json.JSONDecodeError, KeyError, TypeError, IndexError):
        raise InputError(f"{path}: not the results.json eval_sim.py writes") from None
    return row


def with_ratios(rows: list[dict]) -> list[dict]:
    """Each row's success as a fraction of its policy's simple row (None without one)."""
    simple = {r["policy"]: r["success"] for r in rows if r["setting"] == "simple"}
    for r in rows:
        base = simple.get(r["policy"])
        r["of_simple"] = None if not base else r["success"] / base
    return rows


def write_table(runs: list[Path], out: Path) -> dict:
    from gr2jax.sim.settings import SETTINGS

    rows = [read_row(r) for r in runs]
    order = list(SETTINGS)
    rows.sort(
        key=lambda r: (
            order.index(r["setting"]) if r["setting"] in order else len(order),
            POLICY_ORDER.index(r["policy"]) if r["policy"] in POLICY_ORDER else 9,
        )
    )
    table = {"rows": with_ratios(rows)}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "table.json", json.dumps(table, indent=1) + "\n")
    atomic_write_text(out / "table.md", table_markdown(table))
    chart_png(table["rows"], out / "chart.png")
    return table


def table_markdown(table: dict) -> str:
    lines = [
        "# Generalisation: each setting's CALVIN sequences on D",
        "",
        "success: the first subtask's rate (a single task); of simple: that rate over the same "
        "policy's in the world as trained (target >= 0.70).",
        "",
        "| setting | policy | n | success | of simple | 1 / 2 / 3 / 4 / 5 | avg len | device |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        ratio = "-" if r["of_simple"] is None else f"{r['of_simple']:.2f}"
        rates = " / ".join(f"{x:.3f}" for x in r["success_rates"])
        lines.append(
            f"| {r['setting']} | {r['policy']} | {r['n']} | {r['success']:.3f} | {ratio} "
            f"| {rates} | {r['avg_len']:.2f} | {r['device']} |"
        )
    return "\n".join(lines) + "\n"


def chart_png(rows: list[dict], path: Path) -> Path:
    """Grouped bars of single-task success per setting, one colour per policy."""
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    policies = [p for p in POLICY_ORDER if any(r["policy"] == p for r in rows)]
    w, h, left, bottom, top = 900, 380, 60, 70, 50
    img = Image.new("RGB", (w, h), "white")
    draw = ImageDraw.Draw(img)
    y_of = lambda v: h - bottom - (h - bottom - top) * v  # noqa: E731
    for tick in range(6):
        y = y_of(tick / 5)
        draw.line([(left, y), (w - 10, y)], fill=(225, 225, 225))
        draw.text((left - 34, y - 6), f"{tick / 5:.1f}", fill="black")
    draw.text((left, 10), "single-task success (first subtask of CALVIN's sequences, D)", "black")
    for k, p in enumerate(policies):
        draw.rectangle([left + 150 * k, 28, left + 150 * k + 10, 38], fill=COLOURS.get(p, "black"))
        draw.text((left + 150 * k + 14, 27), p, fill="black")
    group = (w - left - 20) / max(len(settings), 1)
    bar = group * 0.8 / max(len(policies), 1)
    for i, s in enumerate(settings):
        x = left + i * group + group * 0.1
        for k, p in enumerate(policies):
            got = [r for r in rows if r["setting"] == s and r["policy"] == p]
            if got:
                x0 = x + k * bar
                value = got[0]["success"]
                draw.rectangle([x0, y_of(value), x0 + bar * 0.9, y_of(0)], fill=COLOURS.get(p))
                draw.text((x0, y_of(value) - 12), f"{value:.2f}", fill="black")
        draw.text((x, h - bottom + 8), s.replace("_", " "), fill="black")
    img.save(path)
    return path


def run(o: Options) -> int:
    table = write_table([Path(r) for r in o.runs], Path(o.out))
    print(table_markdown(table))
    return 0


def main(argv: list[str]) -> int:
    return cli.main("generalisation_table", __doc__, Options(), run, argv, required=("runs", "out"))


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # as every entry point
    sys.exit(main(sys.argv[1:]))
