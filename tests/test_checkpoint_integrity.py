"""Checkpoint integrity (issue 43 item 4): each arrays file's sha256 is saved in meta.json and
checked on load; a flipped byte is one CheckpointError naming the file; a resume falls back to
the newest intact step with a note; checkpoints saved before the checksums load unverified."""

import json

import numpy as np
import pytest

from gr2jax import checkpoint


def _state(x: float) -> dict:
    return {"params": {"w": np.full((4, 3), x, np.float32)}, "step": np.int32(x)}


def _flip_a_byte(step: "checkpoint.Path") -> None:
    f = checkpoint.array_files(step)[-1]
    data = bytearray(f.read_bytes())
    data[-3] ^= 0x01  # inside the last tensor's bytes
    f.write_bytes(bytes(data))


def test_checksums_are_saved_and_a_flipped_byte_is_named(tmp_path):
    step = checkpoint.save(tmp_path, 1, _state(1.0))
    meta = checkpoint.read_meta(step)
    assert meta["arrays_sha256"] == {checkpoint.ARRAYS: checkpoint.arrays_digest(step)}
    state, _ = checkpoint.restore(step)
    np.testing.assert_array_equal(state["params"]["w"], 1.0)
    _flip_a_byte(step)
    with pytest.raises(checkpoint.CheckpointError, match="sha256 mismatch"):
        checkpoint.restore(step)


def test_sharded_checkpoints_check_every_shard(tmp_path):
    state = {"a": np.zeros(64, np.float32), "b": np.ones(64, np.float32)}
    step = checkpoint.save(tmp_path, 3, state, max_shard_bytes=300)
    assert len(checkpoint.read_meta(step)["arrays_sha256"]) == 2
    _flip_a_byte(step)
    with pytest.raises(checkpoint.CheckpointError, match="arrays-00002-of-00002"):
        checkpoint.restore(step)


def test_a_resume_falls_back_to_the_newest_intact_step(tmp_path):
    for s in (1, 2, 3):
        checkpoint.save(tmp_path, s, _state(float(s)), keep=None)
    _flip_a_byte(checkpoint.step_dir(tmp_path, 3))
    said = []
    assert checkpoint.latest_intact_step(tmp_path, say=said.append) == 2
    assert len(said) == 1 and "step_00000003" in said[0] and "damaged" in said[0]
    from gr2jax.train.loop import restore_or_init

    state, start = restore_or_init(tmp_path, _state(0.0), config={})
    assert start == 2 and float(state["params"]["w"][0, 0]) == 2.0


def test_checkpoints_saved_before_the_checksums_still_load(tmp_path, capsys):
    step = checkpoint.save(tmp_path, 5, _state(5.0))
    meta = json.loads((step / checkpoint.META).read_text())
    assert meta["format_version"] == checkpoint.FORMAT_VERSION == 2
    del meta["arrays_sha256"]
    (step / checkpoint.META).write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="lacks its arrays' checksums"):
        checkpoint.restore(step)  # format 2 always records them: a missing record is damage
    meta["format_version"] = 1  # as written before the checksums
    (step / checkpoint.META).write_text(json.dumps(meta))
    _flip_a_byte(step)  # nothing recorded to compare with: loads (as before), with a note
    assert checkpoint.latest_intact_step(tmp_path) == 5
    checkpoint.restore(step)
    err = capsys.readouterr().err
    assert err.count("saved before checkpoints recorded checksums (format 1)") == 1


def test_a_save_fsyncs_its_arrays_its_meta_and_the_run_dir(tmp_path, monkeypatch):
    """What a power cut after save() returns cannot lose: every arrays file and meta.json are
    on disk before the step dir is renamed into place, and the rename itself (the run dir)."""
    synced, real_fsync = [], checkpoint._fsync
    monkeypatch.setattr(checkpoint, "_fsync", lambda p: (synced.append(p), real_fsync(p)))
    calls, real_os_fsync = [], checkpoint.os.fsync
    monkeypatch.setattr(checkpoint.os, "fsync", lambda fd: (calls.append(fd), real_os_fsync(fd)))
    state = {"params": {f"w{i}": np.full((300, 300), i, np.float32) for i in range(3)}}
    step = checkpoint.save(tmp_path, 7, state, max_shard_bytes=400_000)  # three shards
    shards = checkpoint.array_files(step)
    assert len(shards) == 3
    names = [p.name for p in synced]
    assert sorted(n for n in names if n.startswith("arrays")) == sorted(f.name for f in shards)
    assert synced[-1] == tmp_path  # the run dir, after the rename
    assert len(calls) >= len(shards) + 2  # the shards, meta.json and the run dir
