"""An evaluation in parts: the n sequences run `worlds` at a time, each part's per-sequence
results saved atomically as it finishes, so a stopped evaluation (a time-limited GPU slot, a
crash) resumes at its first missing part, and the finished parts merge into one result.

    parts = plan_parts(n, worlds)                      # [(start, stop), ...]
    store = PartStore(out / "parts", manifest)         # refuses another evaluation's parts
    done = store.done()                                # {k: record} of the parts already run
    store.write(k, record)                             # after part k
    metrics, timing, sequences = merge_parts([records[k] for k in range(len(parts))])

Part k uses seed `part_seed(seed, k)` (part 0 the run's own), so one part of n is exactly the
evaluation in one batch; `worlds` is part of the manifest, as every part's seed depends on it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from gr2jax.config import ConfigError
from gr2jax.eval import metrics

PART_SEED_STRIDE = 1_000_003  # a prime: parts' seeds never meet for seeds below it
SUMMED_TIMING = (
    "compile_s",
    "run_s",
    "wall_s",
    "control_steps",
    "world_control_steps",
    "active_world_control_steps",
)


def plan_parts(n: int, worlds: int) -> list[tuple[int, int]]:
    """[(start, stop)] slices of the n sequences, `worlds` each (0: all n in one part); the
    last part may be shorter (it is padded to `worlds` finished worlds, one compiled shape)."""
    if n < 1:
        raise ConfigError(f"n={n}: an evaluation needs at least one sequence")
    if worlds < 0:
        raise ConfigError(f"worlds={worlds} must be >= 0 (0 = all n sequences at once)")
    size = worlds or n
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def part_seed(seed: int, k: int) -> int:
    return seed + PART_SEED_STRIDE * k


def _write_json(path: Path, record: Mapping) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(tmp, path)  # a part is there whole or not at all


class PartStore:
    """The parts directory: manifest.json (what is evaluated) and part_XXXX.json per part.
    Parts saved under another manifest are refused; a manifest without parts (a run that
    failed before its first part ended) is replaced."""

    def __init__(self, path: str | Path, manifest: Mapping):
        self.path = Path(path)
        self.manifest = json.loads(json.dumps(dict(manifest)))  # as saved: tuples -> lists
        where = self.path / "manifest.json"
        if where.exists():
            saved = json.loads(where.read_text())
            diff = [
                f"{k}: {saved.get(k)!r} -> {self.manifest.get(k)!r}"
                for k in sorted(set(saved) | set(self.manifest))
                if saved.get(k) != self.manifest.get(k)
            ]
            if diff and any(self.path.glob("part_*.json")):
                raise ConfigError(
                    f"{self.path} holds the parts of another evaluation ({'; '.join(diff)}; "
                    "saved -> this run): use another out= or the same options"
                )
        self.path.mkdir(parents=True, exist_ok=True)
        _write_json(where, self.manifest)

    def _part(self, k: int) -> Path:
        return self.path / f"part_{k:04d}.json"

    def done(self) -> dict[int, dict]:
        """{k: record} of the parts written so far."""
        out = {}
        for k in range(len(self.manifest["parts"])):
            if self._part(k).exists():
                out[k] = json.loads(self._part(k).read_text())
        return out

    def write(self, k: int, record: Mapping) -> None:
        _write_json(self._part(k), record)


def merge_timing(timings: Sequence[Mapping]) -> dict:
    """One timing dict for parts run one after another: times and step counts summed, rates
    over the summed run time; `worlds` is the worlds per part."""
    out = dict(timings[0])
    for key in SUMMED_TIMING:
        out[key] = sum(t[key] for t in timings)
    run = max(out["run_s"], 1e-9)
    substeps = out["substeps"]
    out["world_steps_per_s"] = out["world_control_steps"] * substeps / run
    out["active_world_steps_per_s"] = out["active_world_control_steps"] * substeps / run
    out["control_steps_per_s"] = out["world_control_steps"] / run
    out["compile_s"], out["run_s"], out["wall_s"] = (
        round(out[k], 3) for k in ("compile_s", "run_s", "wall_s")
    )
    out["parts"] = len(timings)
    return out


def merge_parts(records: Sequence[Mapping]) -> tuple[dict, dict, list[dict]]:
    """(metrics, timing, sequences) of the parts' records, in order; each record holds
    "sequences" (per-sequence dicts with a global "index") and "timing"."""
    sequences = [s for r in records for s in r["sequences"]]
    if [s["index"] for s in sequences] != list(range(len(sequences))):
        raise ValueError("merge_parts: the parts' sequences are not 0..n-1 in order")
    summary = metrics.summarize(
        [s["score"] for s in sequences],
        [s["tasks"] for s in sequences],
        [s["subtask_steps"] for s in sequences],
    )
    return summary, merge_timing([r["timing"] for r in records]), sequences
