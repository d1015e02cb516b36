"""The TCP euler angles of a demonstration store, and what normalising them does to the state.

    python benchmarks/state_angles.py [data=data/demos_default] \
        [out=benchmarks/results/state_angles_cpu]

Per angle (robot_obs 3-5): sign flips across +-pi inside episodes, the linear mean / std (the
plain z-score) and the circular mean / wrapped std (`store.circular_stats`, what datasets'
stats now hold), and how far a 0.02 rad turn across +-pi moves the z-scored input under each.
Writes <out>.json and <out>.md.
"""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path

import numpy as np

from gr2jax.angles import wrap_pi
from gr2jax.data.store import WRAPPED_DIMS, circular_stats, open_dataset

NAMES = ("roll", "pitch", "yaw")


def main(argv: list[str]) -> dict:
    opts = {"data": "data/demos_default", "out": "benchmarks/results/state_angles_cpu"}
    for a in argv:
        key, _, value = a.partition("=")
        if key not in opts:
            raise SystemExit(f"unknown argument {a!r}; expected data=... out=...")
        opts[key] = value
    ds = open_dataset(opts["data"])
    episodes = [ds.episode(i)["robot_obs"].astype(np.float64) for i in range(len(ds))]
    dims = list(WRAPPED_DIMS["robot_obs"])
    circ = circular_stats(lambda: iter(episodes), dims)
    x = np.concatenate(episodes)
    rows = {}
    for i, (d, name) in enumerate(zip(dims, NAMES, strict=True)):
        flips = sum(int(np.sum(np.abs(np.diff(e[:, d])) > np.pi)) for e in episodes)
        lin_std = float(x[:, d].std())
        rows[name] = {
            "flips_across_pi": flips,
            "positive_fraction": float(np.mean(x[:, d] > 0)),
            "linear_mean": float(x[:, d].mean()),
            "linear_std": lin_std,
            "circular_mean": float(circ["mean"][i]),
            "wrapped_std": float(circ["std"][i]),
            # How far a 0.02 rad turn moves the z-scored input (std units): with the plain
            # z-score it depends on where the turn is (across +-pi: a 2 pi - 0.02 jump); with
            # the wrapped deviation it is the same everywhere.
            "turn_std_plain_across_pi": float((2 * np.pi - 0.02) / lin_std),
            "turn_std_plain_elsewhere": float(0.02 / lin_std),
            "turn_std_wrapped": float(
                abs(wrap_pi(-np.pi + 0.01 - (np.pi - 0.01))) / circ["std"][i]
            ),
        }
    res = {
        "device": f"cpu ({platform.machine()}); numpy only",
        "data": opts["data"],
        "episodes": len(episodes),
        "steps": int(len(x)),
        "angles": rows,
    }
    out = Path(opts["out"])
    out.with_suffix(".json").write_text(json.dumps(res, indent=1) + "\n")
    lines = [
        "# TCP euler angles in the state input (cpu, numpy)",
        "",
        f"`{opts['data']}`: {len(episodes)} episodes, {len(x)} steps. Produced by "
        "`python benchmarks/state_angles.py`.",
        "",
        "| angle | flips across +-pi | > 0 | linear mean / std | circular mean / wrapped std "
        "| a 0.02 rad turn in the input (std): plain across +-pi / plain elsewhere / wrapped |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['flips_across_pi']} | {100 * r['positive_fraction']:.1f}% "
            f"| {r['linear_mean']:.3f} / {r['linear_std']:.3f} "
            f"| {r['circular_mean']:.3f} / {r['wrapped_std']:.4f} "
            f"| {r['turn_std_plain_across_pi']:.2f} / {r['turn_std_plain_elsewhere']:.4f} "
            f"/ {r['turn_std_wrapped']:.2f} |"
        )
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
