"""Checkpoint round trips, atomicity, keep-last-N, resume and shape-mismatch errors."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gr2jax import checkpoint, optim


def _state(width=4):
    params = {
        "dense": {"w": jnp.arange(3.0 * width).reshape(3, width), "b": jnp.zeros(width)},
        "norm": {"scale": jnp.ones(width)},
    }
    opt = optim.adamw(1e-3, trainable=optim.mask_by_prefix(params, ("norm",)))
    return {
        "params": params,
        "opt": opt.init(params),
        "step": 7,
        "layers": [jnp.ones(2), (jnp.zeros(1), 3)],
    }


def test_round_trip_preserves_values_structure_none_and_metadata(tmp_path):
    state = _state()
    checkpoint.save(
        tmp_path, 10, state, config={"width": 4}, metadata={"stats": {"mean": [0.1, 0.2]}}
    )
    restored, meta = checkpoint.restore(tmp_path)
    assert meta["step"] == 10 and meta["config"] == {"width": 4}
    assert meta["metadata"]["stats"]["mean"] == [0.1, 0.2]
    assert restored["opt"]["mu"]["norm"]["scale"] is None
    assert restored["step"] == 7 and isinstance(restored["layers"][1], tuple)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_restore_into_target_keeps_treedef_and_dtype(tmp_path):
    state = _state()
    checkpoint.save(tmp_path, 1, state)
    restored, _ = checkpoint.restore(tmp_path, target=state)
    assert jax.tree.structure(restored) == jax.tree.structure(state)
    assert restored["opt"]["count"].dtype == np.int32


def test_shape_mismatch_names_first_parameter_and_both_shapes(tmp_path):
    checkpoint.save(tmp_path, 1, _state(width=4)["params"])
    with pytest.raises(checkpoint.CheckpointError, match=r"'dense/b' has shape \(4,\).*but \(6,\)"):
        checkpoint.restore(tmp_path, target=_state(width=6)["params"])


def test_missing_parameter_is_named(tmp_path):
    small = {"a": jnp.ones(2)}
    checkpoint.save(tmp_path, 1, small)
    with pytest.raises(checkpoint.CheckpointError, match="'b' is missing"):
        checkpoint.restore(tmp_path, target={"a": jnp.ones(2), "b": jnp.ones(1)})


def test_keep_last_n_and_latest_step(tmp_path):
    for step in (1, 5, 9, 12):
        checkpoint.save(tmp_path, step, {"x": jnp.full(2, step)}, keep=2)
    assert checkpoint.list_steps(tmp_path) == [9, 12]
    restored, meta = checkpoint.restore(tmp_path)
    assert meta["step"] == 12 and float(restored["x"][0]) == 12


def test_failed_write_leaves_previous_checkpoint_and_no_partial_dir(tmp_path, monkeypatch):
    checkpoint.save(tmp_path, 1, {"x": jnp.ones(2)})

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint, "save_file", boom)
    with pytest.raises(OSError, match="disk full"):
        checkpoint.save(tmp_path, 2, {"x": jnp.ones(2)})
    assert checkpoint.list_steps(tmp_path) == [1]
    assert [p.name for p in tmp_path.iterdir()] == ["step_00000001"]


def test_resaving_a_step_replaces_it(tmp_path):
    checkpoint.save(tmp_path, 3, {"x": jnp.zeros(1)})
    checkpoint.save(tmp_path, 3, {"x": jnp.ones(1)})
    restored, _ = checkpoint.restore(checkpoint.step_dir(tmp_path, 3))
    assert float(restored["x"][0]) == 1.0


def test_bad_paths_and_malformed_meta_give_clear_errors(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="does not exist"):
        checkpoint.restore(tmp_path / "nope")
    with pytest.raises(checkpoint.CheckpointError, match="holds no checkpoint"):
        checkpoint.restore(tmp_path)
    path = checkpoint.save(tmp_path, 1, {"x": jnp.ones(1)})
    meta = json.loads((path / "meta.json").read_text())
    meta["format_version"] = 99
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="format_version 99"):
        checkpoint.restore(path)


def test_a_truncated_arrays_file_is_named(tmp_path):
    path = checkpoint.save(tmp_path, 1, {"x": jnp.ones(64)})
    arrays = path / "arrays.safetensors"
    arrays.write_bytes(arrays.read_bytes()[:40])  # an interrupted copy
    with pytest.raises(checkpoint.CheckpointError, match="arrays.safetensors: its bytes differ"):
        checkpoint.restore(tmp_path)  # caught by its checksum
    meta = json.loads((path / "meta.json").read_text())
    del meta["arrays_sha256"]  # saved before checksums: safetensors' own check names it
    meta["format_version"] = 1
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="arrays.safetensors: not a readable"):
        checkpoint.restore(tmp_path)


def test_shards_keep_each_file_under_the_limit_and_restore_whole(tmp_path):
    """max_shard_bytes: files a size-limited transfer or repository holds; restore, the digest
    and same_checkpoint read all shards; a missing one is named."""
    import shutil

    state = {f"w{i}": np.full((64, 1024), i, np.float32) for i in range(6)}  # 256 KiB each
    limit = 600 << 10
    path = checkpoint.save(tmp_path / "run", 3, state, max_shard_bytes=limit)
    files = checkpoint.array_files(path)
    assert [f.name for f in files] == [f"arrays-{i:05d}-of-00003.safetensors" for i in (1, 2, 3)]
    assert all(f.stat().st_size <= limit for f in files)
    restored, _ = checkpoint.restore(tmp_path / "run")
    for k, v in state.items():
        np.testing.assert_array_equal(restored[k], v)
    copy = tmp_path / "copy" / path.name
    shutil.copytree(path, copy)
    assert checkpoint.same_checkpoint(path, copy)
    assert checkpoint.arrays_digest(path) == checkpoint.arrays_digest(copy)
    one = checkpoint.save(tmp_path / "one", 3, state)  # unsharded: the same arrays, one file
    assert [f.name for f in checkpoint.array_files(one)] == ["arrays.safetensors"]
    assert not checkpoint.same_checkpoint(path, one)  # other bytes: compared by their files
    (copy / "arrays-00002-of-00003.safetensors").unlink()
    with pytest.raises(checkpoint.CheckpointError, match="shard 2 of 3 is missing"):
        checkpoint.restore(copy)
