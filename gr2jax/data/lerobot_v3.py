"""LeRobot v3.0's layout in (codebase_version "v3.0", huggingface/lerobot src/lerobot/datasets/):
several episodes per data and video file, found through the episode table.

- meta/episodes/chunk-XXX/file-XXX.parquet: one row an episode: episode_index, tasks (a list of
  strings), length, data/chunk_index, data/file_index, dataset_from_index, dataset_to_index and,
  per camera key K, videos/K/chunk_index, videos/K/file_index, videos/K/from_timestamp,
  videos/K/to_timestamp (the episode's span in its concatenated mp4);
- meta/tasks.parquet: the task strings (pandas' index) with their task_index;
- data/chunk-XXX/file-XXX.parquet: the frames of several episodes, with an episode_index column;
- videos/K/chunk-XXX/file-XXX.mp4: the frames of several episodes, one after the other.
info.json's data_path and video_path format chunk_index and file_index (and video_key).

`episodes(root, info, cameras, read_mp4)` yields what lerobot.import_lerobot needs of each
episode; files are read once each, in episode order (one data file and one video per camera kept
at a time). It imports nothing of lerobot.py (which imports it): the decoder is passed in.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gr2jax.data.store import DatasetError

CODEBASE_VERSION = "v3.0"


def _read(path: Path, what: str):
    import pyarrow.parquet as pq

    if not path.is_file():
        raise DatasetError(path, None, "missing file", what)
    return pq.read_table(path)


def episode_rows(root: Path) -> list[dict]:
    """meta/episodes/**/*.parquet as one dict an episode, in episode order."""
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetError(
            root / "meta" / "episodes", None, "no chunk-XXX/file-XXX.parquet", "LeRobot v3.0's "
            "episode table",
        )  # fmt: skip
    rows = []
    for f in files:
        rows += _read(f, "an episode table").to_pylist()
    for key in ("episode_index", "length", "data/chunk_index", "data/file_index"):
        if any(key not in r for r in rows):
            raise DatasetError(files[0], key, "missing column", "LeRobot v3.0's episode table")
    return sorted(rows, key=lambda r: int(r["episode_index"]))


def tasks(root: Path) -> dict[int, str]:
    """task_index -> task string, from meta/tasks.parquet (the strings are pandas' index: a
    column named "task" or "__index_level_0__")."""
    path = root / "meta" / "tasks.parquet"
    table = _read(path, "LeRobot v3.0's meta/tasks.parquet")
    text = next((c for c in table.column_names if c != "task_index"), None)
    if "task_index" not in table.column_names or text is None:
        raise DatasetError(path, "task_index", "missing column", "task strings and task_index")
    index, strings = table.column("task_index").to_pylist(), table.column(text).to_pylist()
    return {int(i): str(t) for i, t in zip(index, strings, strict=True)}


def episodes(root: Path, info: dict, cameras: dict[str, str], read_mp4) -> Iterator[tuple]:
    """(episode row, data file, rows of this episode (a pyarrow table), {our camera: uint8
    [n, H, W, 3]}) per episode; read_mp4(path) -> uint8 [T, H, W, 3] decodes a video file. An
    episode whose rows or frames fall short is one error naming the file and the episode."""
    import pyarrow.compute as pc

    fps = float(info["fps"])
    data_file, table, videos = None, None, {}
    for ep in episode_rows(root):
        i, n = int(ep["episode_index"]), int(ep["length"])
        path = root / info["data_path"].format(
            chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"])
        )
        if path != data_file:
            data_file, table = path, _read(path, "the episode's data parquet")
            if "episode_index" not in table.column_names:
                raise DatasetError(path, "episode_index", "missing column", "one row a frame")
        rows = table.filter(pc.equal(table.column("episode_index"), i))
        if "frame_index" in rows.column_names:
            rows = rows.sort_by("frame_index")
        if rows.num_rows != n:
            raise DatasetError(
                path, "episode_index", f"{rows.num_rows} rows of episode {i}",
                f"{n} (its length in meta/episodes)",
            )  # fmt: skip
        frames = {}
        for name, key in cameras.items():
            where = f"videos/{key}/"
            if f"{where}chunk_index" not in ep or f"{where}from_timestamp" not in ep:
                raise DatasetError(
                    root / "meta" / "episodes", f"{where}chunk_index", "missing column",
                    f"the span of camera {key} in its video file",
                )  # fmt: skip
            video = root / info["video_path"].format(
                video_key=key,
                chunk_index=int(ep[f"{where}chunk_index"]),
                file_index=int(ep[f"{where}file_index"]),
            )
            if videos.get(key, (None,))[0] != video:
                if not video.is_file():
                    raise DatasetError(video, key, "missing video", "an mp4 per camera and file")
                videos[key] = (video, read_mp4(video))
            decoded = videos[key][1]
            start = int(round(float(ep[f"{where}from_timestamp"]) * fps))
            got = decoded[start : start + n]
            if len(got) != n:
                raise DatasetError(
                    video, key, f"{len(got)} frames of episode {i} from frame {start}",
                    f"{n} (its length)",
                )  # fmt: skip
            frames[name] = np.asarray(got)
        yield ep, path, rows, frames
