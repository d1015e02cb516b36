"""Import other people's data into the episode store: a text-video corpus, CALVIN's dataset.

CALVIN (`import_calvin`): a split folder of CALVIN's release (one episode_XXXXXXX.npz per frame,
lang_annotations/auto_lang_ann.npy, scene_info.npy), each language-annotated window one
demonstration; CALVIN's arrays are our store's (robot_obs [15], scene_obs [24], its
rel_actions as our actions [7]), its cameras resized to the store's resolution.

    report = import_calvin("task_ABC_D", "data/calvin_abc", split="training")

LeRobot v2.1 datasets are read (and ours written) by gr2jax/data/lerobot.py.

A text-video corpus (Something-Something style, `import_video_corpus`):

Input: a folder of video files and an index, CSV (with a header) or JSONL (one object a line),
giving each video's path (relative to the index's folder, or `video_root`) and caption. Each
video is decoded with PyAV, resampled to the target fps, center-cropped to the store's aspect
ratio, area-resized in NumPy, and written as one "video" episode (frames + caption).

    report = import_video_corpus("ssv2/train.csv", "data/ssv2", resolution=(64, 64), fps=10)

PyAV is optional: it is imported only here, on first use.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gr2jax.data.store import DatasetError
from gr2jax.data.writer import DatasetWriter
from gr2jax.locks import exclusive

AV_VERSION = "18.1.1"  # the PyAV release this importer is tested with
_TIME_EPS = 1e-6  # frame timestamps are rounded to the stream's time base


def require_av():
    """Import PyAV, or explain how to install it."""
    try:
        import av
    except ImportError as e:
        raise ImportError(
            f"importing videos needs PyAV, which is not installed: pip install av=={AV_VERSION}"
        ) from e
    return av


# --- the index


@dataclasses.dataclass(frozen=True)
class VideoEntry:
    path: Path  # resolved video file
    caption: str
    line: int  # where it came from in the index (1-based; the CSV header is line 1)


def _rows(index: Path) -> Iterator[tuple[int, dict]]:
    if index.suffix.lower() == ".csv":
        with index.open(newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None:
                raise DatasetError(index, None, "empty file", "a CSV header line")
            yield 1, {k: None for k in reader.fieldnames}  # the header, for the column check
            for i, row in enumerate(reader, start=2):
                yield i, row
    elif index.suffix.lower() in (".jsonl", ".ndjson"):
        with index.open() as f:
            for i, text in enumerate(f, start=1):
                if not text.strip():
                    continue
                try:
                    row = json.loads(text)
                except json.JSONDecodeError as e:
                    raise DatasetError(index, f"line {i}", f"invalid JSON: {e}", "an object") from e
                if not isinstance(row, dict):
                    raise DatasetError(index, f"line {i}", f"got {row!r}", "a JSON object")
                yield i, row
    else:
        raise DatasetError(index, None, f"unknown index type {index.suffix!r}", ".csv or .jsonl")


def read_index(
    index: str | Path,
    *,
    video_root: str | Path | None = None,
    path_column: str = "path",
    caption_column: str = "caption",
) -> list[VideoEntry]:
    """Parse and validate a CSV/JSONL index: both columns on every row, every video present.

    All missing files are reported at once (so a user fixes them in one go), before anything is
    decoded or written.
    """
    index = Path(index)
    if not index.is_file():
        raise DatasetError(index, None, "missing index file", "a .csv or .jsonl file")
    root = Path(video_root) if video_root is not None else index.parent
    entries, missing = [], []
    for line, row in _rows(index):
        for col in (path_column, caption_column):
            if col not in row:
                where = "header" if index.suffix.lower() == ".csv" else f"line {line}"
                raise DatasetError(
                    index, col, f"missing column in the {where}", f"columns {sorted(row)}"
                )
        if line == 1 and index.suffix.lower() == ".csv":
            continue
        rel, caption = row[path_column], row[caption_column]
        for col, v in ((path_column, rel), (caption_column, caption)):
            if not isinstance(v, str) or not v.strip():
                raise DatasetError(index, col, f"line {line}: got {v!r}", "a non-empty string")
        path = root / rel
        if not path.is_file():
            missing.append(f"{rel} (line {line})")
        entries.append(VideoEntry(path, caption.strip(), line))
    if missing:
        shown = ", ".join(missing[:10]) + (
            f" and {len(missing) - 10} more" if len(missing) > 10 else ""
        )
        raise DatasetError(
            index, path_column, f"{len(missing)} video file(s) missing: {shown}", f"files in {root}"
        )
    if not entries:
        raise DatasetError(index, None, "no videos listed", ">= 1 row")
    return entries


# --- resizing


@functools.lru_cache(maxsize=64)
def _area_weights(n_in: int, n_out: int) -> np.ndarray:
    """[n_out, n_in] weights: output i averages input interval [i, i+1) * n_in / n_out."""
    edges = np.arange(n_out + 1) * (n_in / n_out)
    lo, hi = edges[:-1, None], edges[1:, None]
    j = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0, None)
    return (overlap / overlap.sum(1, keepdims=True)).astype(np.float32)


def center_crop_box(h: int, w: int, out_h: int, out_w: int) -> tuple[int, int, int, int]:
    """(top, left, height, width) of the largest centred box with the aspect of out_h x out_w."""
    if w * out_h > h * out_w:  # too wide: crop width
        cw = max(1, round(h * out_w / out_h))
        return 0, (w - cw) // 2, h, cw
    ch = max(1, round(w * out_h / out_w))
    return (h - ch) // 2, 0, ch, w


def resize_frames(frames: np.ndarray, resolution: tuple[int, int]) -> np.ndarray:
    """Center crop to the aspect of `resolution`, then area resize: uint8 [..., H, W, 3] ->
    uint8 [..., out_h, out_w, 3]. Area averaging (box filter) avoids the aliasing of
    nearest/bilinear downscaling, which a VQ tokenizer would otherwise learn."""
    out_h, out_w = resolution
    h, w = frames.shape[-3:-1]
    top, left, ch, cw = center_crop_box(h, w, out_h, out_w)
    x = frames[..., top : top + ch, left : left + cw, :].astype(np.float32)
    x = np.einsum("oh,...hwc->...owc", _area_weights(ch, out_h), x)
    x = np.einsum("pw,...owc->...opc", _area_weights(cw, out_w), x)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


# --- decoding


def _frame_time(frame, i: int, rate: float) -> float:
    return float(frame.time) if frame.time is not None else i / rate


def decode_video(
    path: str | Path,
    *,
    fps: float,
    resolution: tuple[int, int],
    max_frames: int | None = None,
) -> np.ndarray:
    """Decode a video to uint8 [T, H, W, 3] at `fps`, resized to `resolution` = (H, W).

    Resampling holds the latest source frame at each target time t0 + n / fps (t0: the first
    frame's timestamp), so it both drops frames (source faster) and repeats them (slower).
    Frames are resized as they are kept, so memory holds only small frames.
    """
    av = require_av()
    dt = 1.0 / fps
    kept: list[np.ndarray] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        rate = float(stream.average_rate or fps)
        t0, prev, prev_small = None, None, None

        def emit():
            nonlocal prev_small
            if prev_small is None:  # convert lazily: most decoded frames are never kept
                rgb = prev.to_ndarray(format="rgb24")
                prev_small = resize_frames(rgb, resolution)
            kept.append(prev_small)

        for i, frame in enumerate(container.decode(stream)):
            t = _frame_time(frame, i, rate)
            t0 = t if t0 is None else t0
            while prev is not None and t0 + len(kept) * dt < t - _TIME_EPS:
                if max_frames is not None and len(kept) >= max_frames:
                    break
                emit()
            if max_frames is not None and len(kept) >= max_frames:
                break
            prev, prev_small, t_prev = frame, None, t
        if prev is not None:
            while t0 + len(kept) * dt <= t_prev + _TIME_EPS:
                if max_frames is not None and len(kept) >= max_frames:
                    break
                emit()
    if not kept:
        raise ValueError(f"{path}: no video frames decoded")
    return np.stack(kept)


# --- the import


@dataclasses.dataclass
class ImportReport:
    path: Path  # the dataset written
    episodes: int
    frames: int
    skipped: list[str]  # "video: reason" for every video that could not be used


def import_video_corpus(
    index: str | Path,
    out: str | Path,
    *,
    resolution: tuple[int, int] = (64, 64),
    fps: float = 10.0,
    camera: str = "static",
    video_root: str | Path | None = None,
    path_column: str = "path",
    caption_column: str = "caption",
    min_frames: int = 2,
    max_frames: int | None = None,
    overwrite: bool = False,
    on_error: str = "skip",
    progress: bool = True,
) -> ImportReport:
    """Import every video listed in `index` into a new "video" dataset at `out`.

    A video that cannot be decoded, or has fewer than `min_frames` frames at `fps`, is skipped
    and listed in the report and in meta.json's info (on_error="raise" stops instead; the
    episodes already written stay in `<out>.partial` and can be resumed with the writer).
    """
    if on_error not in ("skip", "raise"):
        raise ValueError(f"on_error must be 'skip' or 'raise', got {on_error!r}")
    av = require_av()
    with exclusive(out, "video import", option="out"):  # one writer per dataset folder
        entries = read_index(
            index, video_root=video_root, path_column=path_column, caption_column=caption_column
        )
        template = {
            "kind": "video",
            "cameras": {camera: list(resolution)},
            "control_rate_hz": float(fps),
            "info": {
                "importer": "gr2jax.data.importers",
                "index": str(index),
                "pyav": av.__version__,
            },
        }
        writer = DatasetWriter(out, template, overwrite=overwrite)
        skipped, frames_total = [], 0
        for entry in progress_bar(entries, progress, "importing videos"):
            try:
                frames = decode_video(
                    entry.path, fps=fps, resolution=resolution, max_frames=max_frames
                )
                if frames.shape[0] < min_frames:
                    raise ValueError(f"{frames.shape[0]} frames at {fps} fps, need {min_frames}")
            except (av.error.FFmpegError, ValueError, IndexError) as e:  # IndexError: no stream
                if on_error == "raise":
                    raise DatasetError(
                        entry.path, None, f"cannot import: {e}", "a decodable video"
                    ) from e
                skipped.append(f"{entry.path}: {e}")
                continue
            writer.add_episode(
                frames={camera: frames}, caption=entry.caption, source=str(entry.path)
            )
            frames_total += frames.shape[0]
        if writer.num_episodes == 0:
            raise DatasetError(
                index, None, f"no video could be imported: {skipped[:3]}", ">= 1 video"
            )
        ds = writer.finalize(info={"skipped": skipped})
        return ImportReport(ds.path, len(ds), frames_total, skipped)


def progress_bar(items, enabled: bool, desc: str, total: int | None = None):
    """`items`, shown as a tqdm bar of episodes where `enabled` (`total` for a generator)."""
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="episode", total=total)


# --- CALVIN's dataset (mees/calvin: a split folder of one episode_XXXXXXX.npz per frame)

# Our store's cameras <- CALVIN's image keys; the arrays a demonstration needs <- CALVIN's keys
# (our actions are CALVIN's rel_actions: scaled relative tcp motion and the gripper, -1 / 1).
CALVIN_CAMERAS = {"static": "rgb_static", "wrist": "rgb_gripper"}
CALVIN_VECTORS = {"actions": ("rel_actions", 7), "robot_obs": ("robot_obs", 15)}
CALVIN_VECTORS["scene_obs"] = ("scene_obs", 24)
CALVIN_ANNOTATIONS = Path("lang_annotations") / "auto_lang_ann.npy"


@dataclasses.dataclass(frozen=True)
class CalvinWindow:
    """One language-annotated window: frames start..end (inclusive ids), its text and task."""

    start: int
    end: int
    instruction: str
    task: str


def calvin_split_dir(src: str | Path, split: str = "training") -> Path:
    """The split folder of a CALVIN dataset: `src` itself when it holds the annotations, else
    `src/split` (a dataset root such as task_ABC_D/)."""
    src = Path(src)
    if not src.is_dir():
        raise DatasetError(src, None, "missing folder", "a CALVIN dataset root or split folder")
    if (src / CALVIN_ANNOTATIONS).is_file() or not (src / split).is_dir():
        return src
    return src / split


def read_calvin_windows(split_dir: Path) -> list[CalvinWindow]:
    """The language-annotated windows of a split (lang_annotations/auto_lang_ann.npy: a
    pickled dict, CALVIN's own format, so it is loaded with allow_pickle: import only data you
    trust)."""
    path = split_dir / CALVIN_ANNOTATIONS
    if not path.is_file():
        raise DatasetError(
            path, None, "missing file", "CALVIN's language annotations (a language-free split "
            "has no instruction to train a language-conditioned policy on)"
        )  # fmt: skip
    try:
        ann = np.load(path, allow_pickle=True).item()
        texts, tasks = ann["language"]["ann"], ann["language"]["task"]
        spans = ann["info"]["indx"]
    except (KeyError, TypeError, ValueError, AttributeError, OSError) as e:
        raise DatasetError(
            path, "language.ann / language.task / info.indx", f"unreadable: {e}",
            "a dict with language.ann, language.task and info.indx, as CALVIN writes it"
        ) from None  # fmt: skip
    if not len(texts) == len(tasks) == len(spans):
        raise DatasetError(
            path, "info.indx", f"{len(spans)} windows for {len(texts)} texts, {len(tasks)} tasks",
            "one (start, end) per annotation"
        )  # fmt: skip
    windows = []
    for i, (span, text, task) in enumerate(zip(spans, texts, tasks, strict=True)):
        start, end = (int(x) for x in span)
        if end < start:
            raise DatasetError(path, f"info.indx[{i}]", f"({start}, {end})", "start <= end")
        windows.append(CalvinWindow(start, end, str(text).strip(), str(task)))
    return windows


def calvin_variants(split_dir: Path) -> dict[int, str]:
    """Frame id range start -> desk variant letter, from scene_info.npy ({"calvin_scene_A":
    [first, last], ...}); {} when the split has none (the variant is then unrecorded)."""
    path = split_dir / "scene_info.npy"
    if not path.is_file():
        return {}
    info = np.load(path, allow_pickle=True).item()
    return {int(v[0]): str(k)[-1] for k, v in info.items() if str(k).startswith("calvin_scene_")}


def _variant_of(frame_id: int, scenes: dict[int, str]) -> str | None:
    starts = [s for s in sorted(scenes) if s <= frame_id]
    return scenes[starts[-1]] if starts else None


def read_calvin_frame(path: Path) -> dict[str, np.ndarray]:
    """One frame's arrays, checked: the vectors' sizes, the images uint8 [H, W, 3]."""
    if not path.is_file():
        raise DatasetError(path, None, "missing frame file", "an episode_XXXXXXX.npz per frame id")
    try:
        with np.load(path) as f:
            out = {key: f[key] for key in f.files}
    except (OSError, ValueError) as e:
        raise DatasetError(path, None, f"unreadable: {e}", "a CALVIN frame .npz") from None
    for key, size in CALVIN_VECTORS.values():
        if key not in out:
            raise DatasetError(path, key, "missing", f"float [{size}] (CALVIN's {key})")
        if out[key].shape != (size,) or not np.isfinite(out[key]).all():
            raise DatasetError(path, key, f"shape {out[key].shape}", f"{size} finite numbers")
    for key in CALVIN_CAMERAS.values():
        img = out.get(key)
        if img is None or img.dtype != np.uint8 or img.ndim != 3 or img.shape[-1] != 3:
            got = "missing" if img is None else f"{img.dtype} {img.shape}"
            raise DatasetError(path, key, got, "uint8 [H, W, 3]")
    return out


def import_calvin(
    src: str | Path,
    out: str | Path,
    *,
    split: str = "training",
    resolution: tuple[int, int] = (64, 64),
    max_episodes: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> ImportReport:
    """Import a CALVIN split's language-annotated windows as demonstrations at `out`: each
    window (CALVIN trains on these, ~64 frames each) becomes one episode whose instruction is
    its annotation and task its task name, with both cameras resized to `resolution`, CALVIN's
    rel_actions as actions, robot_obs and scene_obs, and the desk variant from scene_info.npy.
    The annotations and every window's first frame are checked before anything is written; a
    frame found damaged later removes the partial write; the dataset is written atomically."""
    split_dir = calvin_split_dir(src, split)
    windows = read_calvin_windows(split_dir)[:max_episodes]
    if not windows:
        raise DatasetError(split_dir / CALVIN_ANNOTATIONS, None, "no windows", ">= 1 annotation")
    missing = [w.start for w in windows if not (split_dir / f"episode_{w.start:07d}.npz").is_file()]
    if missing:
        raise DatasetError(
            split_dir / f"episode_{missing[0]:07d}.npz", None,
            f"missing ({len(missing)} windows start at a frame without its file)",
            "the frames of every annotated window",
        )  # fmt: skip
    scenes = calvin_variants(split_dir)
    template = {
        "kind": "demonstrations",
        "cameras": {cam: list(resolution) for cam in CALVIN_CAMERAS},
        "control_rate_hz": 30.0,  # CALVIN's released data
        "info": {"importer": "gr2jax.data.importers.import_calvin", "source": str(split_dir)},
    }
    with exclusive(out, "CALVIN import", option="out"):
        writer = DatasetWriter(out, template, overwrite=overwrite)
        try:
            _write_calvin(writer, split_dir, windows, scenes, resolution, progress)
        except DatasetError:  # a damaged frame: the episodes before it are of no use alone
            shutil.rmtree(writer.staging, ignore_errors=True)
            raise
        ds = writer.finalize(info={"windows": len(windows)})
    frames_total = int(sum(w.end - w.start + 1 for w in windows))
    return ImportReport(ds.path, len(ds), frames_total, [])


def _write_calvin(writer, split_dir: Path, windows, scenes, resolution, progress) -> None:
    for w in progress_bar(windows, progress, "importing CALVIN windows"):
        steps = [
            read_calvin_frame(split_dir / f"episode_{i:07d}.npz") for i in range(w.start, w.end + 1)
        ]
        writer.add_episode(
            frames={
                cam: resize_frames(np.stack([s[key] for s in steps]), resolution)
                for cam, key in CALVIN_CAMERAS.items()
            },
            **{
                ours: np.stack([s[key] for s in steps]).astype(np.float32)
                for ours, (key, _) in CALVIN_VECTORS.items()
            },
            instruction=w.instruction,
            task=w.task,
            success=True,  # an annotated window is one where its task was done
            variant=_variant_of(w.start, scenes),
            source=f"{split_dir.name}:{w.start}-{w.end}",
        )
