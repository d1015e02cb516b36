"""The training loop of GR-2 and the tokenizer: data-parallel steps, validation, progress,
checkpoints, exact resume, time boxes and the NaN guard.

Data comes from `batch_fn(step) -> batch`, a deterministic function of the step number (the
samplers seed from it), so resuming at step s replays exactly the batches an uninterrupted run
would have seen; with the PRNG key also derived from the step (see steps.py), a resumed run ends
with the same parameters. Checkpoints are atomic (gr2jax.checkpoint) and written only from a
state whose loss was finite.

Outputs in `run_dir`: step_XXXXXXXX/ checkpoints, metrics.jsonl (one JSON object per log point,
train and validation), and whatever the caller writes from the returned history.

A job brings its steps (per-device functions, or DataParallel steps it built, keyed when it
switches between them: the tokenizer's adversarial term starts at a step), its restore (the
tokenizer checks its own config) and its validation (the tokenizer's held-out PSNR); the loop
keeps the rest.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from gr2jax import checkpoint
from gr2jax.config import config_differences, weight_config
from gr2jax.errors import PAUSED_EXIT_STATUS, JobFailed  # noqa: F401  (the jobs' paused status)
from gr2jax.fileio import atomic_write_text
from gr2jax.locks import exclusive
from gr2jax.parallel import cached_data_parallel, make_mesh


class TrainingDiverged(JobFailed):
    """The loss went NaN/inf; the last good checkpoint is kept."""


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    total_steps: int = 100
    log_every: int = 10
    ckpt_every: int = 50
    val_every: int = 50
    val_batches: int = 2
    keep_checkpoints: int = 3
    backend: str = "shard_map"  # or "pmap"
    num_devices: int | None = None  # None: all visible devices
    # Training-loop wall-clock budget (s, from the first step, compile included; None = none):
    # past it the loop saves a checkpoint and returns, and the next call resumes. Setup before
    # the loop (data, restore) and the one step + save that overshoot are not counted: leave a
    # margin when the slot is a hard limit.
    max_seconds: float | None = None
    # With max_seconds and a state whose optimizer keeps its schedule's horizon
    # (optim.adamw(horizon=...)): after the first step (the compile) and `fit_steps` more, the
    # loop divides the time left by the measured step time and ends the schedule there (never
    # past total_steps), so a time-boxed run decays its learning rate to the end instead of
    # stopping at a high one. 0 = off.
    fit_steps: int = 0


# Of the time left when the schedule is fitted, the share given to training steps: the rest
# covers validation passes and checkpoint writes.
FIT_SHARE = 0.95


def fitted_total(done: int, steps_per_s: float, elapsed: float, loop: LoopConfig) -> int:
    """The step at which a time-boxed run's schedule should end: `done` steps after `elapsed`
    seconds, `steps_per_s` from here on, `loop.max_seconds` in all, at most `loop.total_steps`."""
    left = max(loop.max_seconds - elapsed, 0.0) * FIT_SHARE
    return int(min(loop.total_steps, max(done + 1, done + math.floor(steps_per_s * left))))


def _horizon(state) -> int | None:
    opt = state.get("opt") if isinstance(state, dict) else None
    if isinstance(opt, dict) and "horizon" in opt:
        return int(np.asarray(opt["horizon"]))
    return None


def _jsonable(metrics: dict) -> dict:
    return {k: float(np.asarray(v)) for k, v in metrics.items()}


def _append_jsonl(path: Path, record: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")


def truncate_log(path: Path, from_step: int) -> None:
    """On resume, drop log lines past the checkpoint (a run killed between a log point and its
    next checkpoint wrote them, and will again), so the curve has no duplicate steps, and a
    line a kill cut short. Written to a temporary file and renamed, so a kill here loses no
    line."""
    if not path.exists():
        return

    def step_of(line: str) -> float:
        try:
            return json.loads(line)["step"]
        except (ValueError, KeyError, TypeError):  # torn by a kill mid-write
            return math.inf

    kept = [line for line in path.read_text().splitlines() if line and step_of(line) <= from_step]
    atomic_write_text(path, "".join(line + "\n" for line in kept))


def restore_or_init(
    run_dir: Path, init_state: dict, config: dict, model_defaults: dict | None = None
) -> tuple[dict, int]:
    """The latest checkpoint of `run_dir` (validated against `init_state` and `config`), or init.

    model_defaults: the model config's defaults as a dict, for checkpoints saved before a field
    existed (they had its default)."""
    step = checkpoint.latest_intact_step(run_dir)  # a damaged newest step: the one before
    if step is None:
        return init_state, 0
    meta = checkpoint.read_meta(checkpoint.step_dir(run_dir, step))
    saved_model = meta.get("config", {}).get("model")
    # Compare as JSON sees them (the saved config has lists where the live one has tuples), and
    # without the execution fields and loss weights: a run may resume under another dtype,
    # remat, unroll or loss weighting.
    saved = weight_config(saved_model, model_defaults)
    live = weight_config(config.get("model"), model_defaults)
    if saved != live:
        if isinstance(saved, dict) and isinstance(live, dict):
            diff = "; ".join(config_differences(saved, live))
        else:
            diff = f"{saved_model} -> {config.get('model')}"
        raise checkpoint.CheckpointError(
            f"{run_dir} holds a checkpoint of another model config ({diff}; saved -> this "
            "run). Use another run_dir or the same config."
        )
    state, _ = checkpoint.restore(
        checkpoint.step_dir(run_dir, step), target=init_state, verified=True
    )
    return state, step


@jax.jit
def all_finite(tree) -> jax.Array:
    """Whether every floating leaf of `tree` (parameters, optimizer moments) is finite: read
    before each checkpoint, so a diverged state never replaces a good one."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
    if not leaves:
        return jnp.bool_(True)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def _last_good(run_dir: Path) -> int | None:
    """The newest checkpoint verified against its checksums (what a rerun resumes from)."""
    return checkpoint.latest_intact_step(run_dir, say=lambda _: None)


def train(*, run_dir: str | Path, **kw) -> dict:
    """Run (or resume) training in `run_dir`, its only writer (gr2jax/locks.py): see
    `run_training`."""
    with exclusive(run_dir, "training run", option="run_dir"):
        return run_training(run_dir=run_dir, **kw)


def run_training(
    *,
    run_dir: str | Path,
    init_state: dict | Callable[[], dict],
    train_step: Callable | None = None,
    batch_fn: Callable[[int], Any],
    loop: LoopConfig,
    config: dict,
    metadata: dict | None = None,
    eval_step: Callable | None = None,
    val_batch_fn: Callable[[int], Any] | None = None,
    tokens_per_batch: int | None = None,
    desc: str = "train",
    model_defaults: dict | None = None,
    parallel: Mapping[Any, Any] | None = None,
    step_key: Callable[[int], Any] | None = None,
    restore: Callable[[Path], dict] | None = None,
    validate: Callable[[Any, int], dict | None] | None = None,
    diverged_hint: str = "",
    progress: bool = True,
) -> dict:
    """Run (or resume) training to `loop.total_steps`, or until `loop.max_seconds` have passed.
    Returns {"state", "history", "resumed_from", "step", "complete"}.

    `train_step`/`eval_step` are per-device functions (see steps.py) built with the data axis;
    or `parallel`: DataParallel steps the caller built, {key: step}, `step_key(step)` naming
    the one that runs each step (default: the only one). `init_state`: the state (or a function
    that builds it) of a fresh run. `restore(step_dir) -> state`: the caller's own restore of
    the newest intact checkpoint (default: `restore_or_init`'s, with `model_defaults`).
    `validate(state, step) -> record or None`: called after every step with the device state;
    a record is logged as a "val" line. `diverged_hint`: what the NaN message suggests.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / "metrics.jsonl"
    if restore is None:
        fresh = init_state() if callable(init_state) else init_state
        state, start = restore_or_init(run_dir, fresh, config, model_defaults)
    else:
        start = checkpoint.latest_intact_step(run_dir) or 0  # a damaged newest: the one before
        if start:
            state = restore(checkpoint.step_dir(run_dir, start))
        else:
            state = init_state() if callable(init_state) else init_state
    horizon = _horizon(state)
    fit = bool(loop.fit_steps and loop.max_seconds and horizon is not None)
    if horizon is not None and start > 0 and horizon < loop.total_steps:
        loop = dataclasses.replace(loop, total_steps=horizon)  # fitted before: end there
        fit = False
    truncate_log(log_path, start)
    if parallel is None:
        mesh = make_mesh(loop.num_devices)
        parallel = {None: cached_data_parallel(train_step, mesh, loop.backend, donate_state=True)}
        dp_eval = cached_data_parallel(eval_step, mesh, loop.backend) if eval_step else None
    else:
        dp_eval = None
    keys = list(parallel)
    pick = step_key if step_key is not None else (lambda step: keys[0])
    dp = parallel[pick(start)]  # any of them places the state: they share the mesh
    state = dp.put_state(state)
    history = []

    def save(step):
        host = jax.device_get(dp.get_state(state))
        checkpoint.save(
            run_dir, step, host, config=config, metadata=metadata, keep=loop.keep_checkpoints
        )

    def check_finite(done, m, whole_state=False):
        bad = float(finite) < 1.0 or not math.isfinite(m["loss"])
        if bad or (whole_state and not bool(all_finite(state))):
            bar.close()
            raise TrainingDiverged(
                f"{desc}: the loss or the state became non-finite by step {done} (last metrics "
                f"{m}); last good checkpoint: step {_last_good(run_dir)} in "
                f"{run_dir}{'; ' + diverged_hint if diverged_hint else ''}"
            )

    bar = tqdm(
        total=loop.total_steps, initial=start, desc=desc, dynamic_ncols=True, disable=not progress
    )
    t_start = t_last = time.perf_counter()
    steps_since, done = 0, start
    finite = 1.0  # a device scalar, multiplied every step, read only at log/save points
    t_fit = None
    step = start
    while step < loop.total_steps:
        dp = parallel[pick(step)]
        state, metrics = dp.step(state, dp.put_batch(batch_fn(step)))
        finite = finite * metrics.get("finite", 1.0)
        steps_since += 1
        step = done = step + 1
        if fit and done == start + 1:
            jax.block_until_ready(metrics)
            t_fit = time.perf_counter()  # compiled: time the next fit_steps
        elif fit and done == start + 1 + loop.fit_steps:
            jax.block_until_ready(metrics)
            now = time.perf_counter()
            rate = loop.fit_steps / (now - t_fit)
            total = fitted_total(done, rate, now - t_start, loop)
            host = jax.device_get(dp.get_state(state))
            host["opt"]["horizon"] = np.asarray(total, np.int32)
            state = dp.put_state(host)
            print(
                f"{desc}: {rate:.2f} steps/s; the schedule ends at step {total} of "
                f"{loop.total_steps} (max_seconds={loop.max_seconds:g})",
                file=sys.stderr,
            )
            loop, fit = dataclasses.replace(loop, total_steps=total), False
            bar.total = total
        if done % loop.log_every == 0 or done == loop.total_steps:
            m = _jsonable(metrics)
            check_finite(done, m)
            elapsed = time.perf_counter() - t_last
            m["steps_per_s"] = steps_since / elapsed
            if tokens_per_batch:
                m["tokens_per_s"] = m["steps_per_s"] * tokens_per_batch
            t_last, steps_since = time.perf_counter(), 0
            record = {"step": done, "split": "train", **m}
            history.append(record)
            _append_jsonl(log_path, record)
            bar.set_postfix(loss=f"{m['loss']:.4f}", sps=f"{m['steps_per_s']:.2f}")
        if dp_eval and val_batch_fn and (done % loop.val_every == 0 or done == loop.total_steps):
            vals = [
                _jsonable(dp_eval.step(state, dp_eval.put_batch(val_batch_fn(i)))[1])
                for i in range(loop.val_batches)
            ]
            record = {
                "step": done,
                "split": "val",
                **{k: float(np.mean([v[k] for v in vals])) for k in vals[0]},
            }
            history.append(record)
            _append_jsonl(log_path, record)
        if validate is not None:
            held = validate(state, done)
            if held is not None:
                record = {"step": done, "split": "val", **held}
                history.append(record)
                _append_jsonl(log_path, record)
        out_of_time = (
            loop.max_seconds is not None and time.perf_counter() - t_start >= loop.max_seconds
        )
        if done % loop.ckpt_every == 0 or done == loop.total_steps or out_of_time:
            check_finite(done, _jsonable(metrics), whole_state=True)
            save(done)
        bar.update(1)
        if out_of_time:
            break
    bar.close()
    return {
        "state": jax.device_get(dp.get_state(state)),
        "history": history,
        "resumed_from": start,
        "step": done,
        "complete": done >= loop.total_steps,
    }
