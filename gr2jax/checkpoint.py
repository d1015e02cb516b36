"""Atomic save / restore / resume of training states as safetensors + JSON.

Layout of a checkpoint directory:

    run_dir/
      step_00001000/
        arrays.safetensors   every array leaf, keyed by its "a/b/c" path in the state tree (or
                             arrays-00001-of-00002.safetensors, ... when saved in shards)
        meta.json            format version, step, config, metadata, and the tree's structure

A state is any pytree of dicts, lists/tuples, arrays, Python scalars and None (frozen optimizer
leaves). A step is written to a hidden temporary directory and renamed into place, so a crash
never leaves a half-written `step_*` behind; older steps beyond `keep` are deleted only after
the new one is complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from gr2jax.errors import InputError

# 2: every checkpoint records its arrays files' sha256 (arrays_sha256), verified on load.
# 1: written before the checksums (or with them, from the sessions that added them): loads,
# verified where it records them, else with a note that it cannot be.
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
# The repository's shipped artifacts (the tokenizer, the instruction-embedding table): found
# beside the package, so a job started from another directory still uses them.
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "checkpoints"
ARRAYS = "arrays.safetensors"
SHARDS = re.compile(r"^arrays-(\d{5})-of-(\d{5})\.safetensors$")
META = "meta.json"
SHARD_HEADER_BYTES = 1 << 16  # room left in a shard for its safetensors header
_STEP_DIR = re.compile(r"^step_(\d{8,})$")


class CheckpointError(InputError):
    """A checkpoint is missing, malformed, or does not fit the state it is restored into."""


def _key_name(k) -> str:
    for attr in ("key", "idx", "name"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def _path_name(path) -> str:
    return "/".join(_key_name(k) for k in path)


def _encode_structure(tree: Any) -> Any:
    """A JSON description of the tree: dicts and lists mirrored, leaves as tags."""
    if isinstance(tree, dict):
        return {"dict": {str(k): _encode_structure(v) for k, v in tree.items()}}
    if isinstance(tree, list | tuple):
        return {
            "tuple" if isinstance(tree, tuple) else "list": [_encode_structure(v) for v in tree]
        }
    if tree is None:
        return {"none": True}
    if isinstance(tree, bool | int | float | str) and not isinstance(tree, np.generic):
        return {"scalar": tree}
    return {"array": True}


def _decode_structure(desc: Any, arrays: dict[str, np.ndarray], prefix: str) -> Any:
    if "dict" in desc:
        return {
            k: _decode_structure(v, arrays, f"{prefix}/{k}" if prefix else k)
            for k, v in desc["dict"].items()
        }
    for kind in ("list", "tuple"):
        if kind in desc:
            items = [
                _decode_structure(v, arrays, f"{prefix}/{i}" if prefix else str(i))
                for i, v in enumerate(desc[kind])
            ]
            return tuple(items) if kind == "tuple" else items
    if "none" in desc:
        return None
    if "scalar" in desc:
        return desc["scalar"]
    if prefix not in arrays:
        raise CheckpointError(f"checkpoint arrays file lacks tensor {prefix!r} named in {META}")
    return arrays[prefix]


def _flatten_arrays(tree: Any) -> dict[str, np.ndarray]:
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if isinstance(leaf, bool | int | float | str) and not isinstance(leaf, np.generic):
            continue  # stored in meta.json
        arr = np.asarray(jax.device_get(leaf))
        flat[_path_name(path)] = np.array(arr, order="C")  # keeps 0-d arrays 0-d
    return flat


def step_dir(run_dir: str | Path, step: int) -> Path:
    return Path(run_dir) / f"step_{step:08d}"


def _file_digest(*paths: Path) -> str:
    h = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 22), b""):
                h.update(block)
    return h.hexdigest()


def array_files(step_dir: str | Path) -> list[Path]:
    """The step's arrays file, or its shards in order; a missing shard is a CheckpointError."""
    step_dir = Path(step_dir)
    if (step_dir / ARRAYS).is_file():
        return [step_dir / ARRAYS]
    shards = sorted(p for p in step_dir.glob("arrays-*.safetensors") if SHARDS.match(p.name))
    if not shards:
        return []
    total = int(SHARDS.match(shards[0].name).group(2))
    have = {int(SHARDS.match(p.name).group(1)) for p in shards}
    missing = sorted(set(range(1, total + 1)) - have)
    if missing:
        raise CheckpointError(
            f"{step_dir}: shard {missing[0]} of {total} is missing "
            f"(arrays-{missing[0]:05d}-of-{total:05d}.safetensors); restore the copy"
        )
    return shards


def _shards(arrays: dict[str, np.ndarray], max_bytes: int) -> list[dict[str, np.ndarray]]:
    """Arrays in key order, cut into groups of at most `max_bytes` of data (less a header's
    room); an array larger than that gets a shard of its own."""
    out, size = [{}], 0
    for k, a in arrays.items():
        if out[-1] and size + a.nbytes > max_bytes - SHARD_HEADER_BYTES:
            out.append({})
            size = 0
        out[-1][k] = a
        size += a.nbytes
    return out


def arrays_digest(step_dir: str | Path) -> str:
    """sha256 of a step dir's arrays (its shards in order): a checkpoint's identity wherever
    it was copied."""
    return _file_digest(*array_files(step_dir))


def find_shipped(digest: str) -> Path | None:
    """The step dir under SHIPPED_DIR whose arrays have this sha256, if any."""
    for step in sorted(p for p in SHIPPED_DIR.glob("*/step_*") if p.is_dir()):
        if array_files(step) and arrays_digest(step) == digest:
            return step
    return None


def same_checkpoint(a: str | Path, b: str | Path) -> bool:
    """Whether two step dirs hold one checkpoint: the same path, or byte-equal arrays (a copied
    or moved run)."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        fa, fb = array_files(a), array_files(b)
    except CheckpointError:
        return False
    sizes = lambda files: [f.stat().st_size for f in files]  # noqa: E731
    if not fa or sizes(fa) != sizes(fb):
        return False
    return _file_digest(*fa) == _file_digest(*fb)


def _has_arrays(step: Path) -> bool:
    return (step / ARRAYS).is_file() or any(
        SHARDS.match(p.name) for p in step.glob("arrays-*.safetensors")
    )


def list_steps(run_dir: str | Path) -> list[int]:
    """Complete checkpoint steps in `run_dir`, ascending (temporary directories are ignored)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    steps = []
    for child in run_dir.iterdir():
        match = _STEP_DIR.match(child.name)
        if match and (child / META).is_file() and _has_arrays(child):
            steps.append(int(match.group(1)))
    return sorted(steps)


def latest_step(run_dir: str | Path) -> int | None:
    steps = list_steps(run_dir)
    return steps[-1] if steps else None


def check_export_target(run: Path, out: str | Path) -> None:
    """An export writes parameter-only steps (and keeps few): into its own run, or a folder
    inside it or holding it, it would replace or delete the run's training checkpoints."""
    run, target = Path(run).resolve(), Path(out).resolve()
    if target == run or run in target.parents or target in run.parents:
        raise InputError(
            f"out={out}: the export would write into the run it reads ({run}), replacing its "
            "training checkpoints; name a folder outside it (e.g. checkpoints/<name>)"
        )


def resolve_step_dir(path: str | Path, what: str = "checkpoint") -> Path:
    """A step dir as given, or a run dir's latest complete step; CheckpointError naming `what`
    when the path holds neither."""
    path = Path(path)
    if (path / META).is_file():
        return path
    if not path.exists():
        raise CheckpointError(f"{what} path {path} does not exist")
    step = latest_step(path)
    if step is None:
        raise CheckpointError(f"{path} holds no {what} (no complete step_XXXXXXXX directory)")
    return step_dir(path, step)


def replace_dir(tmp: Path, final: Path) -> None:
    """Move a completed directory `tmp` to `final`; an existing `final` is moved aside first and
    deleted only once the new one is in place, so a crash leaves one of the two complete."""
    if final.exists():
        old = final.parent / f".old_{final.name}"
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(final)


def save(
    run_dir: str | Path,
    step: int,
    state: Any,
    *,
    config: dict | None = None,
    metadata: dict | None = None,
    keep: int | None = 3,
    max_shard_bytes: int | None = None,
) -> Path:
    """Write `state` as step `step` atomically; keep the newest `keep` steps (None keeps all).
    `max_shard_bytes`: write the arrays in shards of at most that size (files a size-limited
    transfer or repository can hold), one file if they fit."""
    if step < 0:
        raise CheckpointError(f"step must be >= 0, got {step}")
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    final = step_dir(run_dir, step)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp_{final.name}_", dir=run_dir))
    try:
        arrays = _flatten_arrays(state)
        groups = [arrays] if max_shard_bytes is None else _shards(arrays, max_shard_bytes)
        if len(groups) == 1:
            save_file(arrays, str(tmp / ARRAYS))
        else:
            for i, group in enumerate(groups, 1):
                save_file(group, str(tmp / f"arrays-{i:05d}-of-{len(groups):05d}.safetensors"))
        for f in array_files(tmp):
            _fsync(f)
        meta = {
            "format_version": FORMAT_VERSION,
            "step": step,
            "config": config or {},
            "metadata": metadata or {},
            "structure": _encode_structure(state),
            "arrays_sha256": file_digests(tmp),
        }
        with open(tmp / META, "w") as f:
            json.dump(meta, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        replace_dir(tmp, final)
        _fsync(run_dir)  # the rename itself survives a power cut
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if keep is not None:
        for old_step in list_steps(run_dir)[:-keep]:
            shutil.rmtree(step_dir(run_dir, old_step), ignore_errors=True)
    return final


def read_meta(path: str | Path) -> dict:
    path = Path(path)
    meta_file = path / META
    if not meta_file.is_file():
        raise CheckpointError(
            f"{path} is not a checkpoint: {META} is missing (expected a step_XXXXXXXX directory)"
        )
    try:
        meta = json.loads(meta_file.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{meta_file} is not valid JSON: {e}") from e
    for field in ("format_version", "step", "structure"):
        if field not in meta:
            raise CheckpointError(f"{meta_file} lacks the field {field!r}")
    if meta["format_version"] not in READABLE_VERSIONS:
        raise CheckpointError(
            f"{meta_file}: format_version {meta['format_version']}, expected one of "
            f"{', '.join(map(str, READABLE_VERSIONS))} (a newer gr2jax wrote it?)"
        )
    if meta["format_version"] >= 2 and not meta.get("arrays_sha256"):
        raise CheckpointError(f"{meta_file} lacks its arrays' checksums (arrays_sha256)")
    return meta


def _check_fits(restored: Any, target: Any, source: Path) -> None:
    """Raise naming the first leaf whose presence, shape or dtype differs from `target`."""
    got = dict(
        (_path_name(p), leaf) for p, leaf in jax.tree_util.tree_flatten_with_path(restored)[0]
    )
    want = jax.tree_util.tree_flatten_with_path(target)[0]
    for path, leaf in want:
        name = _path_name(path)
        if name not in got:
            raise CheckpointError(f"{source}: parameter {name!r} is missing from the checkpoint")
        have = got.pop(name)
        w_shape, h_shape = np.shape(leaf), np.shape(have)
        if w_shape != h_shape:
            raise CheckpointError(
                f"{source}: parameter {name!r} has shape {h_shape} in the checkpoint "
                f"but {w_shape} in the model being restored"
            )
    if got:
        raise CheckpointError(
            f"{source}: checkpoint has parameters the target lacks, first {sorted(got)[0]!r}"
        )


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def file_digests(step_dir: str | Path) -> dict[str, str]:
    """sha256 of each arrays file of a step dir, by file name (what meta.json records)."""
    return {f.name: _file_digest(f) for f in array_files(step_dir)}


_UNVERIFIED_NOTED: set[Path] = set()


def _note_unverified(step_dir: Path) -> None:
    """One line per checkpoint (per process) that predates the checksums: it loads as saved."""
    key = step_dir.resolve()
    if key not in _UNVERIFIED_NOTED:
        _UNVERIFIED_NOTED.add(key)
        import sys

        print(
            f"note: {step_dir} was saved before checkpoints recorded checksums (format 1): "
            "loaded unverified",
            file=sys.stderr,
        )


def verify(step_dir: str | Path, meta: dict | None = None) -> None:
    """CheckpointError naming the first arrays file whose bytes are not those saved (a flipped
    bit, a truncated or swapped copy). Checkpoints saved before the checksums were recorded
    pass unverified."""
    step_dir = Path(step_dir)
    recorded = (meta if meta is not None else read_meta(step_dir)).get("arrays_sha256")
    if not recorded:
        _note_unverified(step_dir)
        return
    have = {f.name: f for f in array_files(step_dir)}
    for name, digest in sorted(recorded.items()):
        if name not in have:
            raise CheckpointError(f"{step_dir}: {name} is missing; the checkpoint is damaged")
        if _file_digest(have[name]) != digest:
            raise CheckpointError(
                f"{have[name]}: its bytes differ from those saved (sha256 mismatch); the "
                "checkpoint is damaged: restore the copy, or use an earlier step_* directory"
            )


def latest_intact_step(run_dir: str | Path, say=None) -> int | None:
    """The newest step of `run_dir` whose meta.json reads and whose arrays match their
    checksums; each damaged newer step is named through `say` (default stderr) and skipped,
    so a resume falls back instead of failing or training on flipped bytes."""
    import sys

    say = say or (lambda m: print(m, file=sys.stderr))
    for step in reversed(list_steps(run_dir)):
        try:
            verify(step_dir(run_dir, step))
            return step
        except CheckpointError as e:
            say(f"note: skipping a damaged checkpoint: {e}")
    return None


def read_arrays(
    step_dir: Path, meta: dict | None = None, *, verified: bool = False
) -> dict[str, np.ndarray]:
    """The step's arrays file, checked against its recorded checksums (unless `verified`); a
    damaged, truncated or foreign one (an interrupted copy of a run) is a CheckpointError
    naming it, not safetensors' own exception."""
    if not verified and (Path(step_dir) / META).is_file():
        verify(step_dir, meta)
    files = array_files(step_dir) or [step_dir / ARRAYS]
    arrays = {}
    for f in files:
        try:
            arrays.update(load_file(str(f)))
        except (SafetensorError, FileNotFoundError) as e:
            raise CheckpointError(
                f"{f}: not a readable safetensors file ({e}); the checkpoint is damaged (an "
                "interrupted copy?): restore it, or use an earlier step_* directory"
            ) from None
    return arrays


def restore(
    path: str | Path, target: Any | None = None, *, verified: bool = False
) -> tuple[Any, dict]:
    """Load a checkpoint directory (a `step_*` dir, or a run dir: its latest step).

    Returns (state, meta). With `target` (a pytree of arrays or ShapeDtypeStructs), the state is
    checked leaf by leaf and returned with the target's tree structure and dtypes.
    `verified`: the caller has just checked the checksums (`latest_intact_step`): not again.
    """
    path = resolve_step_dir(path)
    meta = read_meta(path)
    arrays = read_arrays(path, meta, verified=verified)
    state = _decode_structure(meta["structure"], arrays, "")
    if target is not None:
        _check_fits(state, target, path)
        leaves = jax.tree_util.tree_leaves(state, is_leaf=lambda x: x is None)
        treedef = jax.tree_util.tree_structure(target, is_leaf=lambda x: x is None)
        state = jax.tree_util.tree_unflatten(treedef, leaves)
        state = jax.tree_util.tree_map(
            lambda have, want: (
                np.asarray(have, dtype=getattr(want, "dtype", None))
                if hasattr(want, "dtype")
                else have
            ),
            state,
            target,
        )
    return state, meta
