"""An evaluation in parts: the n sequences run `worlds` at a time, each part's per-sequence
results saved atomically as it finishes, so a stopped evaluation (a time-limited GPU slot, a
crash) resumes at its first missing part, and the finished parts merge into one result.

    out = evaluate_in_parts(policy, params, env, n=1000, variant="D", worlds=250,
                            out_dir="runs/eval/x", manifest={...options...}, max_seconds=540)
    out["metrics"]["avg_len"]         # or None: paused by max_seconds, run it again to go on

Its pieces: `plan_parts(n, worlds)` -> [(start, stop), ...]; `PartStore(out/"parts",
manifest)` (refuses another evaluation's parts; `done()`, `write(k, record)`); `merge_parts`.

Part k uses seed `part_seed(seed, k)` (part 0 the run's own), so one part of n is exactly the
evaluation in one batch; `worlds` is part of the manifest, as every part's seed depends on it.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from gr2jax.config import ConfigError
from gr2jax.eval import benchmark, metrics, report
from gr2jax.eval.sequences import evaluation_sequences
from gr2jax.fileio import atomic_write_text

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
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")  # a part whole or not at all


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


def evaluate_in_parts(
    policy,
    params,
    env,
    *,
    n: int,
    variant: str,
    worlds: int,
    out_dir: str | Path,
    manifest: Mapping,
    seed: int = 0,
    record: int = 0,
    max_seconds: float = 0.0,
    started: float | None = None,
    imagined_ahead: int = 0,
    stream: bool = False,
    **evaluate_kw,
) -> dict | None:
    """CALVIN's n sequences on desk `variant`, `worlds` at a time (0: all at once, nothing
    saved), resumable. `variant` has no default: the desk is the one option every caller must
    name (it once went missing here, and every evaluation silently ran on D).

    Returns {"metrics", "timing", "sequences"} of all n (timing["parts"] when more than one),
    or None when `max_seconds` (counted from `started`, default now) stopped it before a part
    the last one's time says would overrun. `manifest`: what besides the plan changes the
    results (saved in out_dir/parts/manifest.json with the plan; see PartStore). `record`: the
    first `record` sequences go to out_dir/recording.rrd (rerun), written with part 0 before it
    is saved; GR-2's predicted frames sit `imagined_ahead` steps on. `evaluate_kw`: the rest of
    `benchmark.evaluate`'s options (rule, max_steps, chunk_steps, progress, mesh, ...).
    `stream`: with 0 < worlds < n, the n sequences are streamed through `worlds` worlds in one
    pass instead (gr2jax/eval/stream.py: a finished world takes the next sequence; faster, not
    resumable, so `max_seconds` does not apply).
    """
    started = time.perf_counter() if started is None else started
    if stream and 0 < worlds < n:
        return _streamed(
            policy,
            params,
            env,
            n,
            variant,
            worlds,
            out_dir,
            seed,
            record,
            imagined_ahead,
            evaluate_kw,
        )
    plan = plan_parts(n, worlds)
    if record > plan[0][1]:
        raise ConfigError(f"record={record} must be <= worlds={worlds}: part 1 is recorded")
    store, records = None, {}
    if len(plan) > 1:
        store = PartStore(Path(out_dir) / "parts", dict(manifest, parts=plan))
        records = store.done()
        if records:
            print(f"resuming {out_dir}: {len(records)} of {len(plan)} parts done")
        rrd = Path(out_dir) / "recording.rrd"
        if record and 0 in records and not rrd.exists():
            print(
                f"warning: part 1 was run before and {rrd} is missing: no recording this time "
                "(use another out_dir to record)",
                file=sys.stderr,
            )
    sequences = evaluation_sequences(n)
    programs = {}  # the compiled rollout, shared by the parts (the recorded part has its own)
    last_part_s = 0.0
    for k, (start, stop) in enumerate(plan):
        if k in records:
            continue
        elapsed = time.perf_counter() - started
        if max_seconds and last_part_s and elapsed + last_part_s > max_seconds:
            print(
                f"evaluation paused before part {k + 1} of {len(plan)} (max_seconds="
                f"{max_seconds:g}; a part takes about {last_part_s:.0f} s): {out_dir}/parts; "
                "run the same command again to resume"
            )
            return None
        t_part = time.perf_counter()
        recorded = tuple(range(record)) if k == 0 else ()
        out = benchmark.evaluate(
            policy,
            params,
            env,
            sequences=sequences[start:stop],
            variant=variant,
            pad_to=plan[0][1],  # every part the same shape: one compiled rollout
            record=recorded,
            seed=part_seed(seed, k),
            programs=programs,
            **evaluate_kw,
        )
        for s in out["sequences"]:
            s["index"] += start
        if recorded:  # before the part is saved: a saved part 0 always has its recording
            rrd = report.write_recording(
                f"{out_dir}/recording.rrd",
                out["result"].recording,
                recorded,
                [s["tasks"] for s in out["sequences"]],
                benchmark.env_instructions(env),
                imagined_ahead=imagined_ahead,
            )
            print(f"recording: {rrd}")
        records[k] = {"sequences": out["sequences"], "timing": out["timing"]}
        if store is not None:
            store.write(k, records[k])
        last_part_s = time.perf_counter() - t_part
    summary, timing, per_seq = merge_parts([records[k] for k in range(len(plan))])
    if len(plan) == 1:
        timing.pop("parts")  # one batch, as before parts existed
    return {"metrics": summary, "timing": timing, "sequences": per_seq}


def _streamed(policy, params, env, n, variant, worlds, out_dir, seed, record, ahead, kw) -> dict:
    """The n sequences through `worlds` worlds in one pass (evaluate_in_parts' stream=true)."""
    recorded = tuple(range(record))
    out = benchmark.evaluate(
        policy,
        params,
        env,
        n=n,
        variant=variant,
        worlds=worlds,
        record=recorded,
        seed=seed,
        **kw,
    )
    if recorded:
        rrd = report.write_recording(
            f"{out_dir}/recording.rrd",
            out["result"].recording,
            recorded,
            [s["tasks"] for s in out["sequences"][:record]],
            benchmark.env_instructions(env),
            imagined_ahead=ahead,
        )
        print(f"recording: {rrd}")
    summary, timing, per_seq = merge_parts(
        [{"sequences": out["sequences"], "timing": out["timing"]}]
    )
    timing.pop("parts")
    return {"metrics": summary, "timing": dict(timing, streamed=True), "sequences": per_seq}
