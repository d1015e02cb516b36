"""Import a real text-video corpus (Something-Something style) into the episode store.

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
        for entry in _progress(entries, progress):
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


def _progress(items: list, enabled: bool):
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc="importing videos", unit="video")
