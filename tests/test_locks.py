"""One writer per directory (gr2jax/locks.py): a second writer is refused at once in one line,
a lock whose owner died is taken over with a note, and the training loop, dataset generation
and tokenisation each hold theirs."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from gr2jax import locks
from gr2jax.errors import InputError


def test_a_second_writer_is_refused_naming_the_owner(tmp_path):
    run = tmp_path / "run"
    with locks.exclusive(run, "training run", option="run_dir") as lock:
        owner = json.loads(lock.read_text())
        assert owner["pid"] == os.getpid() and lock == tmp_path / "run.lock"
        with pytest.raises(InputError, match=rf"another training run \(pid {os.getpid()} on "):
            with locks.exclusive(run, "training run", option="run_dir"):
                pass
    assert lock.read_text() == ""  # a clean end leaves nothing to take over
    with locks.exclusive(run, "training run", option="run_dir"):
        pass  # free again


def test_the_lock_sits_beside_the_folder_and_creates_none(tmp_path):
    data = tmp_path / "demos_default"
    with locks.exclusive(data, "dataset generation", option="out") as lock:
        assert lock == tmp_path / "demos_default.lock" and not data.exists()


def test_another_process_is_refused_and_a_killed_owners_lock_is_taken_over(tmp_path, capsys):
    run = tmp_path / "run"
    holder = textwrap.dedent(
        f"""
        import sys, time
        from gr2jax import locks
        with locks.exclusive({str(run)!r}, "training run", option="run_dir"):
            print("held", flush=True)
            time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", holder], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(InputError, match=rf"pid {proc.pid} on .*name another run_dir="):
            with locks.exclusive(run, "training run", option="run_dir"):
                pass
    finally:
        proc.kill()
        proc.wait()
    with locks.exclusive(run, "training run", option="run_dir"):  # the kernel freed it
        pass
    assert f"taking over the lock left by pid {proc.pid}" in capsys.readouterr().err


def test_the_next_writer_removes_what_a_killed_write_left_and_nothing_else(tmp_path, capsys):
    run = tmp_path / "run"
    (run / ".tmp_step_00000010_ab12").mkdir(parents=True)  # a checkpoint never renamed
    (run / ".tmp_step_00000010_ab12" / "arrays.safetensors").write_bytes(b"half")
    (run / ".metrics.jsonl.x1y2.tmp").write_text("{")  # an atomic file never renamed
    (run / "step_00000008").mkdir()  # a finished checkpoint
    (tmp_path / ".tmp_run_q9").mkdir()  # a token store's staging of this path
    (tmp_path / ".tmp_other_q9").mkdir()  # another path's: not ours to touch
    episodes = tmp_path / "run.partial" / "episodes"
    (episodes / ".tmp-000003-zz").mkdir(parents=True)  # a dataset episode never renamed
    (episodes / "000002").mkdir()
    with locks.exclusive(run, "training run", option="run_dir"):
        pass
    assert sorted(p.name for p in run.iterdir()) == ["step_00000008"]
    assert (tmp_path / ".tmp_other_q9").is_dir() and not (tmp_path / ".tmp_run_q9").exists()
    assert [p.name for p in episodes.iterdir()] == ["000002"]
    assert "removed 4 unfinished temporary file(s)" in capsys.readouterr().err
    with locks.exclusive(run, "training run", option="run_dir"):
        pass  # nothing left: no note
    assert "removed" not in capsys.readouterr().err


def test_the_writers_hold_their_locks(tmp_path):
    """Each entry point's writer is refused while another holds its folder, before any work."""
    from gr2jax.data import generate as gen
    from gr2jax.tokenizer.store import tokenize_dataset
    from gr2jax.train import loop

    run = tmp_path / "run"
    with locks.exclusive(run, "training run", option="run_dir"):
        with pytest.raises(InputError, match="being written by another training run"):
            loop.train(
                run_dir=run, init_state={}, train_step=None, batch_fn=None, loop=None, config={}
            )
    data = tmp_path / "demos"
    with locks.exclusive(data, "dataset generation", option="out"):
        with pytest.raises(InputError, match="being written by another dataset generation"):
            gen.generate_demos(gen.get_data_config("default"), data, rollouts=[], progress=False)
    store = tmp_path / "codes"
    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "tokenizer_default"
    with locks.exclusive(store, "tokenisation", option="out"):
        with pytest.raises(InputError, match="being written by another tokenisation"):
            tokenize_dataset("synthetic:4", shipped, store, progress=False)


def test_the_video_importer_and_the_automatic_token_store_hold_their_locks(tmp_path):
    """A video import into a folder being written is refused before an index is read; the
    automatic token store (a GR-2 job's) is checked, removed and rebuilt under its lock, so a
    second job building it meanwhile is refused instead of finding it half removed."""
    from gr2jax.data import importers
    from gr2jax.tokenizer.store import ensure_token_store, token_store_path

    out = tmp_path / "corpus"
    with locks.exclusive(out, "video import", option="out"):
        with pytest.raises(InputError, match="being written by another video import"):
            importers.import_video_corpus(tmp_path / "no_index.csv", out, progress=False)
    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "tokenizer_default"
    step = sorted(shipped.glob("step_*"))[-1]
    store = token_store_path(str(tmp_path / "demos"), step)
    store.mkdir(parents=True)
    (store / "meta.json").write_text("{torn")  # a store the job would remove and rebuild
    with locks.exclusive(store, "tokenisation", option="out"):
        with pytest.raises(InputError, match="being written by another tokenisation"):
            ensure_token_store(str(tmp_path / "demos"), shipped, step, [4])
    assert (store / "meta.json").read_text() == "{torn"  # left to its writer


def test_a_gr2_job_is_refused_before_it_builds_anything(tmp_path):
    """A second pre-training on a run_dir is refused at once: before the dataset, a tokenizer,
    the token store or the run's text table is made for it (the lock used to come with the
    training loop, after all of those)."""
    from gr2jax.train.pipeline import PretrainConfig, run_pretrain

    run, data = tmp_path / "run", tmp_path / "video"
    cfg = PretrainConfig(run_dir=str(run), data=str(data), tokenizer=str(tmp_path / "tok"))
    with locks.exclusive(run, "training run", option="run_dir"):
        with pytest.raises(InputError, match="being written by another training run"):
            run_pretrain(cfg)
    assert not data.exists() and not (tmp_path / "tok").exists() and not run.exists()


def test_tokenizer_training_and_exports_hold_their_locks(tmp_path):
    from gr2jax.model.export import export_params
    from gr2jax.tokenizer.config import TokenizerTrainConfig
    from gr2jax.tokenizer.train import train as train_tokenizer

    run = tmp_path / "tok"
    with locks.exclusive(run, "tokenizer training run", option="run_dir"):
        with pytest.raises(InputError, match="being written by another tokenizer training run"):
            train_tokenizer(TokenizerTrainConfig(run_dir=str(run), data="synthetic:4"))
    assert not run.exists()
    src = tmp_path / "gr2"
    from gr2jax import checkpoint

    checkpoint.save(src, 3, {"params": {"w": np.ones(2, np.float32)}}, config={"model": {}})
    out = tmp_path / "export"
    with locks.exclusive(out, "export", option="out"):
        with pytest.raises(InputError, match="being written by another export"):
            export_params(src, out)
    assert not out.exists()


def test_an_export_into_its_own_run_is_refused_and_the_run_kept(tmp_path):
    """An export keeps parameters only and few steps: written into the run it reads (or a
    folder inside it) it would replace the run's training checkpoints."""
    from gr2jax import checkpoint
    from gr2jax.model.export import export_params

    src = tmp_path / "gr2"
    for step in (2, 3):
        checkpoint.save(src, step, {"params": {"w": np.ones(2, np.float32)}, "opt": {}})
    for out in (src, src / "export", tmp_path):
        with pytest.raises(InputError, match="would write into the run it reads"):
            export_params(src, out)
    assert checkpoint.list_steps(src) == [2, 3]
    state, _ = checkpoint.restore(src)
    assert "opt" in state  # still the training checkpoint, not a parameter-only copy
    assert export_params(src, tmp_path / "out").name == "step_00000003"
