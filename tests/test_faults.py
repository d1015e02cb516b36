"""Fault injection (issue 43 item 7): a training run killed with SIGKILL at random steps, each
time resumed by the same command, ends where an uninterrupted run ends; its log holds every
step once. The tokenizer's command is the cheapest real job on the shared training loop
(gr2jax/train/loop.py), so it stands for GR-2's too; and `make_data` killed mid-write resumes to
the uninterrupted dataset. The other probes have their own tests:
flipped and truncated checkpoints (test_checkpoint_integrity.py), a crash in the middle of a
generation (tests/data/test_generate.py), two writers on one folder (test_locks.py)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from gr2jax import checkpoint

REPO = Path(__file__).resolve().parents[1]
STEPS = 12
ARGS = [
    "preset=tiny",
    "data=synthetic:64",
    f"steps={STEPS}",
    "warmup_steps=2",
    "batch_size=4",
    "log_every=1",
    "checkpoint_every=1",  # a save every step: kills land around writes too
    "holdout_frames=4",
    "eval_batch=4",
    "grid_frames=4",
]


def _command(run_dir: Path) -> list[str]:
    return [sys.executable, str(REPO / "experiments" / "train_tokenizer.py"), *ARGS,
            f"run_dir={run_dir}"]  # fmt: skip


def _env(tmp_path: Path) -> dict:
    # A private compilation cache: restarts load their programs, the user's cache is untouched.
    return {**os.environ, "GR2JAX_COMPILATION_CACHE": str(tmp_path / "xla_cache")}


def _logged_step(run_dir: Path) -> int:
    try:
        lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    except FileNotFoundError:
        return 0
    steps = []
    for line in lines:
        try:
            steps.append(json.loads(line)["step"])
        except (ValueError, KeyError):  # a line the kill cut short
            pass
    return max(steps, default=0)


def _kill_at(run_dir: Path, step: int, env: dict, timeout: float = 240.0) -> bool:
    """Start the run and SIGKILL it once it has logged `step`; True if it was still running."""
    proc = subprocess.Popen(
        _command(run_dir), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    t0 = time.monotonic()
    try:
        while proc.poll() is None and _logged_step(run_dir) < step:
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"no step {step} logged in {timeout:.0f} s")
            time.sleep(0.05)
        running = proc.poll() is None
        if running:
            os.kill(proc.pid, signal.SIGKILL)
        return running
    finally:
        proc.wait()


@pytest.mark.slow
def test_a_run_killed_at_random_steps_resumes_to_the_uninterrupted_result(tmp_path):
    env = _env(tmp_path)
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    subprocess.run(_command(whole), env=env, check=True, capture_output=True)
    rng = np.random.default_rng(int(time.time()))  # other steps on every run of the suite
    targets = sorted(rng.choice(np.arange(1, STEPS - 1), size=3, replace=False).tolist())
    delivered = [_kill_at(killed, int(s), env) for s in targets]
    assert any(delivered), f"every run had finished before its kill ({targets})"
    assert checkpoint.latest_step(killed) is None or checkpoint.latest_step(killed) < STEPS
    done = subprocess.run(_command(killed), env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert checkpoint.latest_step(killed) == STEPS

    def records(run):
        rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        return [(r["step"], r["split"]) for r in rows]

    assert records(killed) == records(whole), f"killed at steps {targets}"  # each step once
    from gr2jax.tokenizer.checkpoints import load_tokenizer

    a, b = load_tokenizer(killed).params, load_tokenizer(whole).params
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


DATA_ARGS = [
    "preset=default",
    "what=demos",
    "variants=A",
    "batch=1",  # one world: the episodes end one after another
    "chunk=16",
    "demos.singles_per_variant=3",
    "demos.chains_per_variant=0",
    "progress=false",
]


def _written(out: Path) -> int:
    folder = out / "demos_default.partial" / "episodes"
    try:
        return sum(1 for p in folder.iterdir() if not p.name.startswith("."))
    except FileNotFoundError:
        return 0


@pytest.mark.slow
def test_a_generation_killed_mid_write_resumes_to_the_uninterrupted_dataset(tmp_path):
    """make_data SIGKILLed once an episode is on disk (not at a Python exception, as
    tests/data/test_generate.py crashes it): the same command resumes and the dataset equals an
    uninterrupted one's, episode for episode (sources in order, the content fingerprint)."""
    from gr2jax.data import open_dataset

    env = _env(tmp_path)
    cmd = [sys.executable, str(REPO / "experiments" / "make_data.py"), *DATA_ARGS]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    subprocess.run([*cmd, f"out={whole}"], env=env, check=True, capture_output=True)
    proc = subprocess.Popen(
        [*cmd, f"out={killed}"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    t0 = time.monotonic()
    try:
        while proc.poll() is None and _written(killed) < 1:
            assert time.monotonic() - t0 < 300, "no episode written in 300 s"
            time.sleep(0.05)
        assert proc.poll() is None, "the generation had finished before its kill"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert not (killed / "demos_default").exists()  # still the partial write
    done = subprocess.run([*cmd, f"out={killed}"], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    a, b = open_dataset(killed / "demos_default"), open_dataset(whole / "demos_default")
    assert len(a) == len(b) == 3
    assert [a.record(i)["source"] for i in range(3)] == [b.record(i)["source"] for i in range(3)]
    assert a.meta["fingerprint"] == b.meta["fingerprint"]


@pytest.mark.slow
def test_two_generations_into_one_folder_race_and_the_second_is_refused(tmp_path):
    """Two `make_data` processes on one out=: the second, started while the first holds the
    dataset's lock, exits 2 at once naming the first one's pid (it used to race the first and
    report `[Errno 39]` as an input error); the first finishes a whole dataset, untouched."""
    from gr2jax.data import open_dataset
    from gr2jax.locks import lock_file_of

    env = _env(tmp_path)
    out = tmp_path / "data"
    cmd = [sys.executable, str(REPO / "experiments" / "make_data.py"), *DATA_ARGS, f"out={out}"]
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    lock = lock_file_of(out / "demos_default")
    t0 = time.monotonic()
    try:
        while f'"pid": {first.pid}' not in (lock.read_text() if lock.is_file() else ""):
            assert first.poll() is None, "the first generation ended before taking its lock"
            assert time.monotonic() - t0 < 120, "no lock taken in 120 s"
            time.sleep(0.05)
        second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        assert first.poll() is None, "the first generation ended before the second was refused"
        assert second.returncode == 2, second.stderr[-2000:]
        assert "being written by another dataset generation" in second.stderr
        assert f"pid {first.pid}" in second.stderr
        assert first.wait(timeout=600) == 0, first.stderr.read()[-2000:]
    finally:
        first.kill()
        first.wait()
    ds = open_dataset(out / "demos_default")
    assert len(ds) == 3
    ds.validate(contents=True)
