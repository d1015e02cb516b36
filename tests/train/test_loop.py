"""The loop: exact resume, NaN stop keeping the last good checkpoint, config mismatch refused."""

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny_gr2 import CFG, window_batch

from gr2jax import checkpoint, optim
from gr2jax.model import finetune_loss, init_params, pretrain_loss
from gr2jax.parallel import DATA_AXIS
from gr2jax.train import (
    LoopConfig,
    TrainingDiverged,
    init_train_state,
    make_eval_step,
    make_train_step,
    train,
)

OPT = optim.adamw(optim.warmup_cosine(3e-3, 2, 12))


@functools.cache
def _steps(loss_fn):
    """One (train, eval) step pair per loss: the loop's compiled steps are shared by every run
    of this module (as a resume in one process shares them)."""
    return (
        make_train_step(loss_fn, CFG, OPT, seed=1, axis_name=DATA_AXIS),
        make_eval_step(loss_fn, CFG, axis_name=DATA_AXIS),
    )


def _run(
    run_dir,
    total,
    loss_fn=finetune_loss,
    batch_fn=window_batch,
    model=None,
    max_seconds=None,
    model_defaults=None,
):
    params = init_params(jax.random.key(0), CFG, finetune=loss_fn is finetune_loss)
    step, evaluate = _steps(loss_fn)
    return train(
        run_dir=run_dir,
        init_state=init_train_state(params, OPT),
        train_step=step,
        batch_fn=batch_fn,
        loop=LoopConfig(
            total_steps=total,
            log_every=2,
            ckpt_every=4,
            val_every=4,
            val_batches=1,
            num_devices=1,
            max_seconds=max_seconds,
        ),
        config={"model": model or "tiny-test"},
        eval_step=evaluate,
        val_batch_fn=lambda i: window_batch(10_000 + i),
        model_defaults=model_defaults,
    )


def test_resume_gives_the_same_parameters_as_an_uninterrupted_run(tmp_path):
    full = _run(tmp_path / "full", 12)
    _run(tmp_path / "split", 8)  # "interrupted" after the step-8 checkpoint
    resumed = _run(tmp_path / "split", 12)
    assert resumed["resumed_from"] == 8
    for a, b in zip(jax.tree.leaves(full["state"]), jax.tree.leaves(resumed["state"]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    log = (tmp_path / "split" / "metrics.jsonl").read_text().splitlines()
    steps = [(r["step"], r["split"]) for r in map(__import__("json").loads, log)]
    assert len(steps) == len(set(steps)), "resume must not duplicate log lines"


# The pipeline's test_max_seconds_pauses_pretraining_and_the_same_command_finishes covers the
# same pause through `make pretrain`; this one also compares parameters (slow: ~25 s).
@pytest.mark.slow
def test_time_budget_pauses_with_a_checkpoint_and_the_rerun_finishes_identically(tmp_path):
    full = _run(tmp_path / "full", 12)
    paused = _run(tmp_path / "sliced", 12, max_seconds=0.0)  # the budget is spent after step 1
    assert not paused["complete"] and paused["step"] == 1
    assert checkpoint.latest_step(tmp_path / "sliced") == 1  # saved off the ckpt_every grid
    done = _run(tmp_path / "sliced", 12)
    assert done["complete"] and done["step"] == 12 and done["resumed_from"] == 1
    for a, b in zip(jax.tree.leaves(full["state"]), jax.tree.leaves(done["state"]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_pretrain_loss_falls_in_the_loop(tmp_path):
    out = _run(tmp_path, 12, loss_fn=pretrain_loss, batch_fn=lambda s: window_batch(0))
    train_losses = [r["loss"] for r in out["history"] if r["split"] == "train"]
    # a steady fall at every log point (noise would not be monotone over six), not one dip
    assert all(b < a for a, b in zip(train_losses[:-1], train_losses[1:], strict=True)), (
        train_losses
    )
    assert train_losses[-1] < train_losses[0] - 0.05, train_losses


def test_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    def poisoned(step):
        batch = window_batch(step)
        if step >= 5:
            batch["text"] = batch["text"] * np.nan
        return batch

    with pytest.raises(TrainingDiverged, match="last good checkpoint: step 4"):
        _run(tmp_path, 12, batch_fn=poisoned)
    assert checkpoint.list_steps(tmp_path) == [4]
    restored, _ = checkpoint.restore(tmp_path)
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(restored["params"]))


def test_the_nan_message_names_a_verified_checkpoint(tmp_path):
    """The step the message names is one a rerun can resume from: a damaged newest checkpoint
    (a flipped byte) is passed over for the one before it."""

    def poisoned(step):
        batch = window_batch(step)
        if step == 9:  # step 8 is saved by now: damage it
            f = checkpoint.array_files(checkpoint.step_dir(tmp_path, 8))[-1]
            data = bytearray(f.read_bytes())
            data[-3] ^= 0x01
            f.write_bytes(bytes(data))
        if step >= 9:
            batch["text"] = batch["text"] * np.nan
        return batch

    with pytest.raises(TrainingDiverged, match="last good checkpoint: step 4 in"):
        _run(tmp_path, 12, batch_fn=poisoned)
    assert checkpoint.latest_intact_step(tmp_path) == 4


def test_checkpoint_of_another_model_is_refused(tmp_path):
    _run(tmp_path, 4, model="tiny-test")
    with pytest.raises(checkpoint.CheckpointError, match="another model config"):
        _run(tmp_path, 8, model="S")


def test_resume_accepts_another_execution_setting_but_not_another_shape(tmp_path):
    """A run resumes under another remat / unroll (how the weights are computed), and a
    checkpoint saved before a config gained an execution field still resumes."""
    saved = {"backbone": {"depth": 2, "width": 32, "remat": "none"}, "grid": 2}
    _run(tmp_path, 4, model=saved)
    now = {"backbone": {**saved["backbone"], "remat": "dots", "scan_unroll": 2}, "grid": 2}
    assert _run(tmp_path, 6, model=now)["resumed_from"] == 4
    wider = {"backbone": {**now["backbone"], "width": 64}, "grid": 2}
    with pytest.raises(checkpoint.CheckpointError, match=r"backbone\.width: 32 -> 64"):
        _run(tmp_path, 8, model=wider)


def test_resume_fills_fields_a_checkpoint_predates_from_the_defaults(tmp_path):
    """A checkpoint saved before the config gained a field resumes when the run keeps that
    field's default (what the checkpoint had), not when it sets another value; a loss weight
    may change on resume."""
    defaults = {"backbone": {"depth": 2}, "grid": 2, "new_flag": False, "gripper_weight": 0.01}
    saved = {"backbone": {"depth": 2}, "grid": 2, "gripper_weight": 0.01}  # before new_flag
    _run(tmp_path, 4, model=saved)
    same = dict(saved, new_flag=False, gripper_weight=1.0)
    with pytest.raises(checkpoint.CheckpointError, match="new_flag: '\\(absent\\)' -> False"):
        _run(tmp_path, 6, model=same)  # without the defaults the absent field differs
    with pytest.raises(checkpoint.CheckpointError, match="new_flag: False -> True"):
        _run(tmp_path, 6, model=dict(same, new_flag=True), model_defaults=defaults)
    assert _run(tmp_path, 6, model=same, model_defaults=defaults)["resumed_from"] == 4


def test_truncate_log_drops_steps_past_the_checkpoint_and_a_torn_line(tmp_path):
    from gr2jax.train.loop import truncate_log

    log = tmp_path / "metrics.jsonl"
    lines = [json.dumps({"step": s, "loss": 1.0}) for s in (10, 20, 30)]
    log.write_text("\n".join(lines) + '\n{"step": 40, "lo')  # a kill mid-write
    truncate_log(log, 20)
    assert log.read_text() == lines[0] + "\n" + lines[1] + "\n"
    assert not list(tmp_path.glob("*.tmp"))  # written whole, then renamed
    truncate_log(tmp_path / "absent.jsonl", 20)  # a fresh run has none
    assert not (tmp_path / "absent.jsonl").exists()


def _quadratic_loss(params, cfg, batch, keys, axis_name=None):
    loss = jnp.mean((params["w"] - batch["target"]) ** 2)
    return loss, {"loss": loss}


def test_a_time_budget_sets_the_schedule_and_the_run_ends_decayed(tmp_path):
    """fit_steps: the step time measured after the compile divides the time left, the
    optimizer's horizon moves there (no recompile), and the run ends complete with its learning
    rate decayed, not paused at a high one; run again, it stays finished."""
    import time

    schedule = optim.warmup_cosine_to(1e-2, 2)
    opt = optim.adamw(schedule, horizon=100_000)
    step = make_train_step(_quadratic_loss, None, opt, axis_name=DATA_AXIS)

    def batch_fn(i):
        time.sleep(0.01)  # a host-bound step: ~100 steps/s at most
        return {"target": np.ones((2, 3), np.float32)}

    def run():
        params = {"w": jnp.zeros((3,), jnp.float32)}
        loop = LoopConfig(
            total_steps=100_000,
            log_every=10,
            ckpt_every=10_000,
            val_every=10_000,
            num_devices=1,
            max_seconds=1.5,
            fit_steps=5,
        )
        return train(
            run_dir=tmp_path,
            init_state=init_train_state(params, opt),
            train_step=step,
            batch_fn=batch_fn,
            loop=loop,
            config={},
        )

    out = run()
    horizon = int(out["state"]["opt"]["horizon"])
    assert out["complete"] and out["step"] == horizon and 6 < horizon < 150
    assert int(out["state"]["opt"]["count"]) == horizon
    assert float(schedule(horizon - 1, horizon)) < 1e-2 * 0.02  # decayed to ~1% of the peak
    again = run()
    assert again["resumed_from"] == horizon and again["step"] == horizon and again["complete"]


def test_fitted_total_divides_the_time_left_and_never_passes_total_steps():
    from gr2jax.train.loop import FIT_SHARE, fitted_total

    loop = LoopConfig(total_steps=10_000, max_seconds=100.0, fit_steps=50)
    assert fitted_total(51, 20.0, 40.0, loop) == 51 + int(20.0 * 60.0 * FIT_SHARE)
    assert fitted_total(51, 1e6, 40.0, loop) == 10_000  # fast: the steps asked for, no more
    assert fitted_total(51, 20.0, 150.0, loop) == 52  # out of time already: one more step
    s = optim.warmup_cosine_to(1.0, 10)
    ref = optim.warmup_cosine(1.0, 10, 500)
    for t in (0, 5, 10, 200, 499, 600):
        np.testing.assert_allclose(float(s(t, 500)), float(ref(t)), rtol=1e-6)
