"""The episode store: a documented on-disk format for demonstrations and captioned video.

Layout of a dataset folder (full reference: docs/data_format.md):

    dataset/
      meta.json                  format version, kind, cameras, layouts, tasks, instructions,
                                 normalisation statistics, one record per episode
      episodes/
        000000/
          episode.json           {"length": T, "instruction": ..., "task": ..., "success": ...,
                                  "variant": ..., "seed": ...}   (video: "caption", "source")
          frames_<camera>.npy    uint8   [T, H, W, 3]  one file per camera in meta.json
          robot_obs.npy          float32 [T, 15]       (demonstrations only)
          scene_obs.npy          float32 [T, 24]       (demonstrations only)
          actions.npy            float32 [T, 7]        (demonstrations only)

An episode is a folder of plain .npy files (not an .npz) so readers can memory-map them: window
sampling then touches only the rows it gathers, never whole episodes.

Writes never lose data: `gr2jax.data.writer.DatasetWriter` builds a dataset in a staging folder
and swaps it into place only once it is complete.

Every read validates: a missing or malformed field raises `DatasetError` naming the file, the
field and what was expected.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Iterator, Mapping
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from gr2jax.data.stats import (  # noqa: F401  (re-exported: the store's statistics)
    QUANTILE_BINS,
    STAT_KEYS,
    STATS_OF,
    STD_FLOOR,
    WRAPPED_DIMS,
    circular_stats,
    compute_stats,
    denormalize,
    normalize,
    stats_arrays,
    with_wrapped_angles,
    wrap_angle_stats,
    wrapped_deviation,
)
from gr2jax.errors import InputError

FORMAT_VERSION = 1
KINDS = ("demonstrations", "video")
META = "meta.json"
EPISODES = "episodes"
EPISODE_INFO = "episode.json"
TEMPLATE = "template.json"  # kept in the staging folder, so a resumed write can check its meta

ROBOT_OBS_LAYOUT: tuple[str, ...] = (
    ("tcp_x", "tcp_y", "tcp_z", "tcp_euler_x", "tcp_euler_y", "tcp_euler_z", "gripper_width")
    + tuple(f"joint_{i}" for i in range(1, 8))
    + ("gripper_action",)
)
SCENE_OBS_LAYOUT: tuple[str, ...] = (
    "slider",
    "drawer",
    "button",
    "switch",
    "lightbulb",
    "led",
) + tuple(
    f"{c}_block_{q}"
    for c in ("red", "blue", "pink")
    for q in ("x", "y", "z", "euler_x", "euler_y", "euler_z")
)
ACTION_LAYOUT: tuple[str, ...] = (
    "dx",
    "dy",
    "dz",
    "d_euler_x",
    "d_euler_y",
    "d_euler_z",
    "gripper",
)
# The low-dimensional arrays of a demonstration: name -> (layout key in meta.json, default layout).
VECTORS: dict[str, tuple[str, tuple[str, ...]]] = {
    "robot_obs": ("robot_obs_layout", ROBOT_OBS_LAYOUT),
    "scene_obs": ("scene_obs_layout", SCENE_OBS_LAYOUT),
    "actions": ("action_layout", ACTION_LAYOUT),
}
_CAMERA_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")
_EPISODE_DIR = re.compile(r"^\d{6,}$")
_TEMPLATE_KEYS = ("kind", "cameras", "control_rate_hz", "tasks", "instructions", "info") + tuple(
    key for key, _ in VECTORS.values()
)


class DatasetError(InputError):
    """A dataset file is missing or malformed. Carries the file, the field and the expectation."""

    def __init__(self, file: str | Path, field: str | None, problem: str, expected: str = ""):
        self.file, self.field, self.problem, self.expected = str(file), field, problem, expected
        where = f"{file}: field {field!r}" if field else f"{file}"
        super().__init__(f"{where}: {problem}" + (f"; expected {expected}" if expected else ""))


# --- small helpers


def read_json_object(path: Path, what: str) -> dict:
    """A JSON object file of the store (or beside it); a DatasetError names a missing,
    unreadable or non-object one."""
    if not path.is_file():
        raise DatasetError(path, None, f"missing {what}", f"a JSON file at {path}")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(path, None, f"unreadable {what}: {e}", "valid JSON") from e
    if not isinstance(data, dict):
        raise DatasetError(path, None, f"{what} is a {type(data).__name__}", "a JSON object")
    return data


def _write_array(path: Path, array: np.ndarray) -> None:
    # One function for every array write, so tests can inject a failure mid-episode.
    np.save(path, array, allow_pickle=False)


def _staging_path(path: Path) -> Path:
    return path.with_name(path.name + ".partial")


def _episode_name(index: int) -> str:
    return f"{index:06d}"


def _list_episode_dirs(folder: Path) -> list[Path]:
    """Finished episode folders, in index order; hidden temp folders of a crashed write skipped."""
    if not folder.is_dir():
        return []
    dirs = [p for p in folder.iterdir() if p.is_dir() and _EPISODE_DIR.match(p.name)]
    return sorted(dirs, key=lambda p: int(p.name))


# --- meta validation


def _expect(cond: bool, file: Path, field: str, problem: str, expected: str) -> None:
    if not cond:
        raise DatasetError(file, field, problem, expected)


def _is_str_list(x: Any) -> bool:
    return isinstance(x, list | tuple) and all(isinstance(s, str) for s in x)


def _check_cameras(cameras: Any, file: Path) -> dict[str, tuple[int, int]]:
    _expect(
        isinstance(cameras, Mapping) and len(cameras) > 0,
        file,
        "cameras",
        f"got {cameras!r}",
        'a non-empty object {name: [H, W]}, e.g. {"static": [200, 200]}',
    )
    out = {}
    for name, hw in cameras.items():
        _expect(
            isinstance(name, str) and bool(_CAMERA_NAME.match(name)),
            file,
            "cameras",
            f"bad camera name {name!r}",
            "letters, digits, '_' or '-'",
        )
        ok = (
            isinstance(hw, list | tuple)
            and len(hw) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in hw)
        )
        _expect(ok, file, f"cameras.{name}", f"got {hw!r}", "[H, W] with positive integers")
        out[name] = (int(hw[0]), int(hw[1]))
    return out


def _check_common(meta: Mapping, file: Path) -> None:
    """Fields shared by a writer's template and a finished meta.json."""
    _expect(meta.get("kind") in KINDS, file, "kind", f"got {meta.get('kind')!r}", f"one of {KINDS}")
    _check_cameras(meta.get("cameras"), file)
    rate = meta.get("control_rate_hz")
    _expect(
        isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0,
        file,
        "control_rate_hz",
        f"got {rate!r}",
        "a positive number (Hz)",
    )
    for key in ("tasks", "instructions"):
        _expect(_is_str_list(meta.get(key, [])), file, key, "not a list of strings", "[str, ...]")
    for i, text in enumerate(meta.get("instructions", [])):
        _check_text(text, file, f"instructions[{i}]")
    if meta["kind"] == "demonstrations":
        for name, (key, default) in VECTORS.items():
            layout = meta.get(key, default)
            _expect(
                _is_str_list(layout) and len(layout) == len(default),
                file,
                key,
                f"got {layout!r}",
                f"{len(default)} dimension names for {name}",
            )


def _check_stats(stats: Any, file: Path, meta: Mapping) -> None:
    _expect(isinstance(stats, Mapping), file, "stats", f"got {stats!r}", "an object")
    if meta["kind"] != "demonstrations":
        return
    for name in STATS_OF:
        dim = len(meta[VECTORS[name][0]])
        s = stats.get(name)
        _expect(isinstance(s, Mapping), file, f"stats.{name}", "missing", "an object of lists")
        for key in STAT_KEYS:
            v = s.get(key)
            ok = isinstance(v, list) and len(v) == dim
            ok = ok and all(isinstance(x, int | float) and math.isfinite(x) for x in v)
            _expect(ok, file, f"stats.{name}.{key}", f"got {v!r}", f"{dim} finite numbers")
        _expect(
            min(s["std"]) >= STD_FLOOR,
            file,
            f"stats.{name}.std",
            f"minimum {min(s['std'])}",
            f"every std >= {STD_FLOOR}",
        )


_RECORD_FIELDS = {
    "demonstrations": {
        "file": str,
        "length": int,
        "task": str,
        "instruction_index": int,
        "success": bool,
    },
    "video": {"file": str, "length": int, "instruction_index": int},
}


def _check_records(meta: Mapping, file: Path) -> None:
    recs = meta.get("episodes")
    _expect(isinstance(recs, list), file, "episodes", f"got {type(recs).__name__}", "a list")
    n_instr = len(meta.get("instructions", []))
    for i, rec in enumerate(recs):
        field = f"episodes[{i}]"
        _expect(isinstance(rec, Mapping), file, field, f"got {rec!r}", "an object")
        for key, typ in _RECORD_FIELDS[meta["kind"]].items():
            v = rec.get(key)
            ok = isinstance(v, typ) and (typ is bool or not isinstance(v, bool))
            _expect(ok, file, f"{field}.{key}", f"got {v!r}", typ.__name__)
        _expect(rec["length"] > 0, file, f"{field}.length", f"got {rec['length']}", "T > 0")
        parts = PurePosixPath(rec["file"]).parts
        _expect(  # inside the dataset: a hand-edited "../" must not read another folder
            len(parts) == 2 and parts[0] == EPISODES and parts[1] not in (".", ".."),
            file,
            f"{field}.file",
            f"got {rec['file']!r}",
            f"{EPISODES}/<episode folder>, inside the dataset",
        )
        _expect(
            0 <= rec["instruction_index"] < n_instr,
            file,
            f"{field}.instruction_index",
            f"got {rec['instruction_index']}",
            f"an index into the {n_instr} instructions",
        )


def validate_meta(meta: Any, file: Path) -> dict:
    """Check a parsed meta.json; raise DatasetError naming the first bad field."""
    version = meta.get("format_version")
    _expect(
        version == FORMAT_VERSION,
        file,
        "format_version",
        f"got {version!r}",
        f"{FORMAT_VERSION} (this gr2jax reads format {FORMAT_VERSION} only)",
    )
    _check_common(meta, file)
    for key in ("tasks", "instructions"):
        _expect(key in meta, file, key, "missing", "a list of strings")
    if meta["kind"] == "demonstrations":
        for key, _ in VECTORS.values():
            _expect(key in meta, file, key, "missing", "a list of dimension names")
    _check_stats(meta.get("stats"), file, meta)
    _check_records(meta, file)
    n = len(meta["episodes"])
    _expect(
        meta.get("num_episodes", n) == n,
        file,
        "num_episodes",
        f"got {meta.get('num_episodes')!r}",
        f"{n}, the number of episode records",
    )
    return dict(meta)


# --- content identity

FINGERPRINT_FRAME_STRIDE = 4  # frames enter the hash on every 4th row and column (1/16)


def episode_digest(arrays: Mapping[str, np.ndarray], info: Mapping) -> str:
    """sha256 of one episode as written: every array's name, dtype and shape, the vectors'
    bytes, its frames on a 4x4 grid of pixels (hashing all 12 KB of each of ~2M frames would
    cost ~20 s per 12k demonstrations; a regenerated or different episode differs in its
    states and actions as well) and its texts. Combined in order into meta.json's
    "fingerprint", the dataset's identity that token stores and runs record."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        if name.startswith("frames_"):
            step = FINGERPRINT_FRAME_STRIDE
            a = a[:, ::step, ::step]
        h.update(np.ascontiguousarray(a).tobytes())
    for key in ("instruction", "task", "success", "caption"):
        h.update(f"{key}={info.get(key)!r};".encode())
    return h.hexdigest()


# --- episode validation (shared by reader and writer)


def _array_specs(meta: Mapping) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Expected dtype and trailing shape (after T) of every array of an episode."""
    specs = {
        f"frames_{cam}": (np.dtype(np.uint8), (h, w, 3)) for cam, (h, w) in meta["cameras"].items()
    }
    if meta["kind"] == "demonstrations":
        for name, (key, default) in VECTORS.items():
            specs[name] = (np.dtype(np.float32), (len(meta.get(key, default)),))
    return specs


def _check_array(arr: np.ndarray, spec: tuple, file: Path, field: str, length: int | None) -> int:
    dtype, tail = spec
    _expect(arr.dtype == dtype, file, field, f"dtype {arr.dtype}", f"dtype {dtype}")
    want = ("T", *tail)
    ok = arr.ndim == 1 + len(tail) and tuple(arr.shape[1:]) == tail and arr.shape[0] > 0
    _expect(ok, file, field, f"shape {tuple(arr.shape)}", f"shape [{', '.join(map(str, want))}]")
    if length is not None:
        _expect(
            arr.shape[0] == length,
            file,
            field,
            f"{arr.shape[0]} steps",
            f"T = {length} like the episode's other arrays",
        )
    return arr.shape[0]


def _load_array(path: Path, field: str, mmap: bool) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(path, field, "missing file", f"{path.name} (a .npy array)")
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise DatasetError(path, field, f"unreadable array: {e}", "a .npy file") from e


def _check_text(text: str, file: Path, field: str) -> None:
    """An instruction or caption: non-empty and valid Unicode (a lone surrogate, e.g. from
    bytes decoded with errors="surrogateescape", cannot be encoded for the text encoder)."""
    _expect(text.strip() != "", file, field, "an empty text", "a non-empty instruction or caption")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as e:
        problem = f"{text!r} is not UTF-8 ({e.reason} at {e.start})"
        raise DatasetError(file, field, problem, "valid text") from None


def _check_info(info: Mapping, kind: str, file: Path) -> None:
    fields = {"length": int}
    fields.update(
        {"instruction": str, "task": str, "success": bool}
        if kind == "demonstrations"
        else {"caption": str}
    )
    for key, typ in fields.items():
        v = info.get(key)
        ok = isinstance(v, typ) and (typ is bool or not isinstance(v, bool))
        _expect(ok, file, key, f"got {v!r}", typ.__name__)
    flag = info.get("frames", True)
    _expect(isinstance(flag, bool), file, "frames", f"got {flag!r}", "bool (false: no frames)")
    key = "instruction" if kind == "demonstrations" else "caption"
    _check_text(info[key], file, key)


def load_episode_dir(
    folder: Path, meta: Mapping, *, mmap: bool = False, verify: bool = False
) -> dict:
    """Read and validate one episode folder against `meta` (cameras, kind, layouts).
    verify: also recompute the episode's sha256 (`episode_digest`) and refuse it where it
    differs from the one recorded when it was written (episodes written before the digest
    have none, and pass)."""
    info_file = folder / EPISODE_INFO
    info = read_json_object(info_file, "episode info")
    _check_info(info, meta["kind"], info_file)
    specs = _array_specs(meta)
    known = set(meta["cameras"])
    for p in folder.glob("frames_*.npy"):
        cam = p.stem[len("frames_") :]
        _expect(
            cam in known, p, "frames", f"unknown camera {cam!r}", f"one of {sorted(known)} (meta)"
        )
    length = info["length"]
    has_frames = info.get("frames", True)
    if not has_frames:
        specs = {k: v for k, v in specs.items() if not k.startswith("frames_")}
    arrays = {}
    for field, spec in specs.items():
        path = folder / f"{field}.npy"
        # Only frames are mapped: a map holds its file open, and the vectors of 20k episodes
        # (3 files each, a few KB) exhausted a GPU host's 65,536 descriptors.
        arrays[field] = _load_array(path, field, mmap and field.startswith("frames_"))
        _check_array(arrays[field], spec, path, field, length)
    if verify and "sha256" in info and episode_digest(arrays, info) != info["sha256"]:
        raise DatasetError(
            folder,
            "sha256",
            "its files differ from the sha256 recorded when it was written (changed on disk)",
            "the episode as written (restore the folder, or regenerate the dataset)",
        )
    ep = {k: v for k, v in info.items()}
    # None: written without frames (make_data frames=sample): its codes are in a token store.
    ep["frames"] = {cam: arrays[f"frames_{cam}"] for cam in meta["cameras"]} if has_frames else None
    if meta["kind"] == "demonstrations":
        for name in VECTORS:  # [T, <= 24] floats: cheap to scan even memory-mapped
            bad = ~np.isfinite(arrays[name])
            if bad.any():
                raise DatasetError(
                    folder / f"{name}.npy",
                    name,
                    f"NaN or Inf at step {int(np.argwhere(bad)[0][0])}",
                    "finite numbers (regenerate the episode, or leave it out of the dataset)",
                )
        ep.update({name: arrays[name] for name in VECTORS})
    return ep


# --- reader


class Dataset:
    """A finalized dataset: `meta`, `len()`, `episode(i)` (loaded on demand), `episode_lengths`."""

    def __init__(self, path: Path, meta: dict):
        self.path = path
        self.meta = meta
        self._records = meta["episodes"]

    def __len__(self) -> int:
        return len(self._records)

    @property
    def kind(self) -> str:
        return self.meta["kind"]

    @property
    def cameras(self) -> dict[str, tuple[int, int]]:
        return {k: tuple(v) for k, v in self.meta["cameras"].items()}

    @property
    def instructions(self) -> list[str]:
        return self.meta["instructions"]

    @property
    def episode_lengths(self) -> np.ndarray:
        """[E] int64, from meta.json (no episode file is opened)."""
        return np.array([r["length"] for r in self._records], np.int64)

    def record(self, i: int) -> dict:
        """meta.json's record of episode i (length, task, instruction_index, variant, seed...)."""
        return self._records[i]

    def has_frames(self, i: int) -> bool:
        """Whether episode i stores its frames (False: written with make_data frames=sample
        or none, its pictures only as codes in the token store made in the same pass)."""
        return self._records[i].get("frames", True)

    def episode(self, i: int, *, mmap: bool = False, verify: bool = False) -> dict:
        """Episode i as a dict.

        Demonstrations: frames {camera: uint8 [T, H, W, 3]}, robot_obs float32 [T, 15], scene_obs
        float32 [T, 24], actions float32 [T, 7], instruction, task, success, variant, seed, length,
        instruction_index. Video: frames, caption, length, instruction_index (+ source, variant,
        seed when known). With mmap=True arrays are read-only memory maps (nothing is read until
        indexed); otherwise they are loaded. frames is None where `has_frames(i)` is False.
        verify=True recomputes the episode's sha256 and refuses it (DatasetError naming the
        folder) where its files no longer match what was written.
        """
        if not -len(self) <= i < len(self):
            raise IndexError(f"episode {i} out of range for {len(self)} episodes in {self.path}")
        rec = self._records[i]
        ep = load_episode_dir(self.path / rec["file"], self.meta, mmap=mmap, verify=verify)
        info = self.path / rec["file"] / EPISODE_INFO
        _expect(
            ep["length"] == rec["length"],
            info,
            "length",
            f"{ep['length']} steps",
            f"{rec['length']} as recorded in meta.json",
        )
        ep["instruction_index"] = rec["instruction_index"]
        return ep

    def __iter__(self) -> Iterator[dict]:
        return (self.episode(i) for i in range(len(self)))

    def normalization_stats(self) -> tuple[dict, list[str]]:
        """meta.json's stats, with the angle dims (WRAPPED_DIMS) given their circular stats
        where the stats predate them, computed now from the episodes (meta.json is left as it
        is). Returns (stats, names of the stats recomputed). A dataset written before the roll
        was wrapped would otherwise z-score a roll that flips sign at +-pi with a linear std
        of about 3 rad. Video datasets have no stats: ({}, [])."""

        def arrays(name):
            return (self.episode(i, mmap=True)[name] for i in range(len(self)))

        return wrap_angle_stats(dict(self.meta.get("stats") or {}), arrays)

    def validate(self, contents: bool = False) -> None:
        """Check every episode's files: their headers (arrays memory-mapped, not read), and
        with contents=True their bytes against each episode's recorded sha256 (which hashes
        the vectors and texts whole and the frames on a 4x4 pixel grid)."""
        for i in range(len(self)):
            self.episode(i, mmap=True, verify=contents)


def open_dataset(path: str | Path) -> Dataset:
    """Open a finalized dataset folder; validates meta.json and that every episode folder exists."""
    path = Path(path)
    meta_file = path / META
    if not meta_file.is_file() and _staging_path(path).is_dir():
        raise DatasetError(
            meta_file,
            None,
            f"missing meta.json; an unfinished write is in {_staging_path(path)}",
            "a finalized dataset (resume the writer with resume=True and call finalize())",
        )
    meta = validate_meta(read_json_object(meta_file, "dataset meta"), meta_file)
    present = {p.name for p in _list_episode_dirs(path / EPISODES)}
    for i, rec in enumerate(meta["episodes"]):
        _expect(
            Path(rec["file"]).name in present and (path / rec["file"]).is_dir(),
            path / rec["file"],
            f"episodes[{i}].file",
            "missing episode folder",
            f"a folder {rec['file']} inside {path}",
        )
    return Dataset(path, meta)
