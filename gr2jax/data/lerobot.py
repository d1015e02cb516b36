"""LeRobot's dataset format, v2.1 (huggingface/lerobot, codebase_version "v2.1"): our
demonstrations out, so LeRobot's tools read them, and LeRobot datasets (v2.1, and v3.0 through
gr2jax/data/lerobot_v3.py) back in.

    export_lerobot("data/demos_default", "exports/demos_lerobot")   # ours -> LeRobot v2.1
    import_lerobot("exports/demos_lerobot", "data/from_lerobot")     # LeRobot v2.1 -> ours

The layout (read from LeRobot's lerobot_dataset.py, utils.py, compute_stats.py, video_utils.py):
meta/info.json (fps, totals, chunks_size, the data_path / video_path templates, features),
meta/episodes.jsonl ({"episode_index", "tasks", "length"}), meta/tasks.jsonl ({"task_index",
"task"}), meta/episodes_stats.jsonl (per episode and feature: min, max, mean, std, count; images
per channel as [3, 1, 1] in [0, 1]), data/chunk-XXX/episode_XXXXXX.parquet (one row a frame:
each non-video feature, timestamp, frame_index, episode_index, index, task_index) and
videos/chunk-XXX/<camera key>/episode_XXXXXX.mp4 (frame i at timestamp i / fps). The export
writes into `<out>.partial` and renames it into place when every file is written.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from gr2jax.data.importers import progress_bar, resize_frames
from gr2jax.data.store import VECTORS, DatasetError, open_dataset
from gr2jax.data.writer import DatasetWriter
from gr2jax.locks import exclusive

CODEBASE_VERSION = "v2.1"  # what the export writes
READ_VERSIONS = ("v2.1", "v3.0")  # what the import reads (v3.0: gr2jax/data/lerobot_v3.py)
CHUNKS_SIZE = 1000  # episodes per chunk folder, as LeRobot writes them
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
# Our arrays <-> LeRobot feature names (LeRobot's conventions for state, privileged state and
# the action), and each camera under observation.images.<name>.
FEATURES = {
    "robot_obs": "observation.state",
    "scene_obs": "observation.environment_state",
    "actions": "action",
}
LAYOUT_KEYS = {name: key for name, (key, _) in VECTORS.items()}  # meta.json's layout keys
IMAGE_PREFIX = "observation.images."


def export_lerobot(
    src: str | Path,
    out: str | Path,
    *,
    codec: str = "libx264",
    robot_type: str = "kinova_gen3_gr2jax",
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write the demonstrations dataset `src` as a LeRobot v2.1 dataset at `out` (mp4 through
    PyAV in `codec`, yuv420p; parquet through pyarrow); returns out. An episode stored without
    frames (make_data frames=sample) cannot be exported and is refused by index."""
    ds = open_dataset(src)
    if ds.kind != "demonstrations":
        raise DatasetError(ds.path / "meta.json", "kind", ds.kind, "a demonstrations dataset")
    frameless = [i for i in range(len(ds)) if not ds.has_frames(i)]
    if frameless:
        raise DatasetError(
            ds.path, f"episodes[{frameless[0]}].frames", f"{len(frameless)} episodes have none "
            "(written with frames=sample: only their codes exist)", "frames in every episode "
            "(make_data frames=all)"
        )  # fmt: skip
    out = Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(out, None, "exists", "a new folder, or overwrite=true")
    with exclusive(out, "LeRobot export", option="out"):
        tmp = out.with_name(out.name + ".partial")
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            _write(ds, tmp, codec, robot_type, progress)
            if out.exists():
                shutil.rmtree(out)
            os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return out


def _write(ds, root: Path, codec: str, robot_type: str, progress: bool) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    fps = float(ds.meta["control_rate_hz"])
    cams = ds.cameras
    tasks: dict[str, int] = {}
    episodes, stats_lines, total = [], [], 0
    for i in progress_bar(range(len(ds)), progress, "exporting to LeRobot"):
        ep = ds.episode(i)
        n = int(ep["length"])
        task_index = tasks.setdefault(ep["instruction"], len(tasks))
        chunk = i // CHUNKS_SIZE
        columns = {FEATURES[k]: _fixed_list(pa, np.asarray(ep[k], np.float32)) for k in FEATURES}
        columns |= {
            "timestamp": pa.array(np.arange(n, dtype=np.float32) / np.float32(fps)),
            "frame_index": pa.array(np.arange(n, dtype=np.int64)),
            "episode_index": pa.array(np.full(n, i, np.int64)),
            "index": pa.array(np.arange(total, total + n, dtype=np.int64)),
            "task_index": pa.array(np.full(n, task_index, np.int64)),
        }
        path = root / DATA_PATH.format(episode_chunk=chunk, episode_index=i)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(columns), path)
        for cam, frames in ep["frames"].items():
            key = IMAGE_PREFIX + cam
            video = root / VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=i)
            write_mp4(video, frames, fps, codec)
        episodes.append({"episode_index": i, "tasks": [ep["instruction"]], "length": n})
        stats = {FEATURES[k]: _stats(np.asarray(ep[k], np.float64)) for k in FEATURES}
        stats |= {IMAGE_PREFIX + c: _image_stats(f) for c, f in ep["frames"].items()}
        stats_lines.append({"episode_index": i, "stats": stats})
        total += n
    meta = root / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    _jsonl(meta / "episodes.jsonl", episodes)
    _jsonl(meta / "tasks.jsonl", [{"task_index": t, "task": s} for s, t in tasks.items()])
    _jsonl(meta / "episodes_stats.jsonl", stats_lines)
    features = {
        FEATURES[k]: {
            "dtype": "float32",
            "shape": [len(ds.meta[LAYOUT_KEYS[k]])],
            "names": list(ds.meta[LAYOUT_KEYS[k]]),
        }
        for k in FEATURES
    }
    for cam, (h, w) in cams.items():
        features[IMAGE_PREFIX + cam] = {
            "dtype": "video",
            "shape": [h, w, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": h,
                "video.width": w,
                "video.codec": _codec_name(codec),
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        }
    for name, dtype in (("timestamp", "float32"), ("frame_index", "int64")):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    for name in ("episode_index", "index", "task_index"):
        features[name] = {"dtype": "int64", "shape": [1], "names": None}
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(ds),
        "total_frames": total,
        "total_tasks": len(tasks),
        "total_videos": len(ds) * len(cams),
        "total_chunks": -(-len(ds) // CHUNKS_SIZE),
        "chunks_size": CHUNKS_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{len(ds)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4))


def _fixed_list(pa, x: np.ndarray):
    return pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), x.shape[1])


def _stats(x: np.ndarray) -> dict:
    return {
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "count": [len(x)],
    }


def _image_stats(frames: np.ndarray) -> dict:
    """Per channel, as [3, 1, 1] lists in [0, 1] (LeRobot's compute_stats for images)."""
    x = np.asarray(frames, np.float64).reshape(-1, 3) / 255.0
    shaped = lambda v: [[[float(c)]] for c in v]  # noqa: E731
    return {
        "min": shaped(x.min(0)),
        "max": shaped(x.max(0)),
        "mean": shaped(x.mean(0)),
        "std": shaped(x.std(0)),
        "count": [len(frames)],
    }


def _codec_name(codec: str) -> str:
    return {"libx264": "h264", "libsvtav1": "av1", "libx265": "hevc"}.get(codec, codec)


def _jsonl(path: Path, rows: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def write_mp4(path: Path, frames: np.ndarray, fps: float, codec: str = "libx264") -> None:
    """uint8 [T, H, W, 3] -> an mp4 of `codec`, yuv420p, frame i at i / fps (near-lossless:
    crf 0 where the codec takes it)."""
    from fractions import Fraction

    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        if codec == "libx264":
            stream.options = {"crf": "0", "preset": "veryfast"}
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def read_mp4(path: Path) -> np.ndarray:
    """Every frame of an mp4 as uint8 [T, H, W, 3]."""
    import av

    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


# --- LeRobot v2.1 in


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise DatasetError(path, None, "missing file", "LeRobot v2.1's meta/*.jsonl")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise DatasetError(path, f"line {n}", f"invalid JSON: {e}", "an object") from None
    return rows


def read_info(root: Path) -> dict:
    path = root / "meta" / "info.json"
    if not path.is_file():
        raise DatasetError(path, None, "missing file", "a LeRobot dataset's meta/info.json")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(path, None, f"invalid JSON: {e}", "LeRobot's info.json") from None
    version = info.get("codebase_version")
    if version not in READ_VERSIONS:
        raise DatasetError(path, "codebase_version", repr(version), " or ".join(READ_VERSIONS))
    for key in ("fps", "features", "data_path"):
        if key not in info:
            raise DatasetError(path, key, "missing", f"LeRobot {version}'s info.json field")
    return info


def _v21_episodes(root: Path, info: dict, cams: dict[str, str]):
    """(episode row, its parquet, its rows, {our camera: frames}) per episode of v2.1."""
    import pyarrow.parquet as pq

    for ep in _read_jsonl(root / "meta" / "episodes.jsonl"):
        i = int(ep["episode_index"])
        chunk = i // int(info.get("chunks_size", CHUNKS_SIZE))
        table = root / info["data_path"].format(episode_chunk=chunk, episode_index=i)
        if not table.is_file():
            raise DatasetError(table, None, "missing file", "the episode's parquet")
        rows = pq.read_table(table)
        if rows.num_rows != int(ep.get("length", rows.num_rows)):
            raise DatasetError(
                table, "length", f"{rows.num_rows} rows", f"{ep['length']} (episodes.jsonl)"
            )
        frames = {}
        for name, key in cams.items():
            video = root / info["video_path"].format(
                episode_chunk=chunk, video_key=key, episode_index=i
            )
            if not video.is_file():
                raise DatasetError(video, key, "missing video", "an mp4 per camera")
            frames[name] = read_mp4(video)
            if len(frames[name]) != rows.num_rows:
                raise DatasetError(
                    video, key, f"{len(frames[name])} frames", f"{rows.num_rows} (its parquet rows)"
                )
        yield ep, table, rows, frames


def camera_keys(info: dict, static: str = "", wrist: str = "", where="meta/info.json") -> dict:
    """Our camera name -> the dataset's video feature: the ones named, else a key with "wrist"
    or "hand" in it as the wrist camera and the first other as the static one (one is enough)."""
    videos = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
    for key in (static, wrist):
        if key and key not in videos:
            raise DatasetError(where, "features", f"no video feature {key!r}", f"one of {videos}")
    if not videos:
        raise DatasetError(where, "features", "no video feature", ">= 1 camera")
    if not wrist:
        wrist = next((k for k in videos if ("wrist" in k or "hand" in k) and k != static), "")
    if not static:
        static = next((k for k in videos if k != wrist), "")
    return {name: key for name, key in (("static", static), ("wrist", wrist)) if key}


def import_lerobot(
    src: str | Path,
    out: str | Path,
    *,
    static_camera: str = "",
    wrist_camera: str = "",
    resolution: tuple[int, int] = (64, 64),
    default_instruction: str = "",
    overwrite: bool = False,
    progress: bool = True,
) -> int:
    """Import a LeRobot v2.1 or v3.0 dataset as demonstrations at `out`; returns the episode
    count.

    observation.state -> robot_obs, action -> actions and observation.environment_state ->
    scene_obs (absent: zeros, noted in meta info), with their names from the features as the
    store's layouts (the sizes must be our robot's: `_layouts`); the episode's task string is
    its instruction (and its task), `default_instruction` where it has none; each camera
    decoded with PyAV and resized.
    """
    from gr2jax.data import lerobot_v3

    root = Path(src)
    info = read_info(root)
    v3 = info["codebase_version"] == lerobot_v3.CODEBASE_VERSION
    feats = info["features"]
    for key in (FEATURES["robot_obs"], FEATURES["actions"]):
        if key not in feats:
            raise DatasetError(root / "meta" / "info.json", f"features.{key}", "missing", "float")
    cams = camera_keys(info, static_camera, wrist_camera, root / "meta" / "info.json")
    if v3:
        tasks, source = lerobot_v3.tasks(root), lerobot_v3.episodes(root, info, cams, read_mp4)
        count = len(lerobot_v3.episode_rows(root))
    else:
        tasks = {r["task_index"]: r["task"] for r in _read_jsonl(root / "meta" / "tasks.jsonl")}
        count = len(_read_jsonl(root / "meta" / "episodes.jsonl"))
        source = _v21_episodes(root, info, cams)
    layouts = _layouts(feats, root / "meta" / "info.json")
    template = {
        "kind": "demonstrations",
        "cameras": {name: list(resolution) for name in cams},
        "control_rate_hz": float(info["fps"]),
        "info": {"importer": "gr2jax.data.lerobot", "source": str(root),
                 "codebase_version": info["codebase_version"],
                 "robot_type": info.get("robot_type"), "cameras": cams,
                 "scene_obs": "from the source" if FEATURES["scene_obs"] in feats
                 else "absent in the source: zeros (privileged state; no policy reads it)"},
        **layouts,
    }  # fmt: skip
    with exclusive(out, "LeRobot import", option="out"):
        writer = DatasetWriter(out, template, overwrite=overwrite)
        try:
            bar = progress_bar(source, progress, "importing LeRobot episodes", total=count)
            for ep, table, rows, decoded in bar:
                n = rows.num_rows
                arrays = {}
                for ours, key in FEATURES.items():
                    width = len(layouts[LAYOUT_KEYS[ours]])
                    if key in rows.column_names:
                        arrays[ours] = np.asarray(rows.column(key).to_pylist(), np.float32)
                    else:
                        arrays[ours] = np.zeros((n, width), np.float32)
                    arrays[ours] = arrays[ours].reshape(n, width)
                frames = {name: resize_frames(f, resolution) for name, f in decoded.items()}
                text = _episode_text(rows, tasks, ep, default_instruction, table)
                writer.add_episode(
                    frames=frames, **arrays, instruction=text, task=text, success=True,
                    source=f"{root.name}:{int(ep['episode_index'])}",
                )  # fmt: skip
        except DatasetError:
            shutil.rmtree(writer.staging, ignore_errors=True)
            raise
        ds = writer.finalize()
    return len(ds)


def _layouts(feats: dict, where: Path) -> dict[str, list[str]]:
    """The store's layouts from the features' names. The store holds our robot's sizes
    (robot_obs 15, actions 7, scene_obs 24, store.VECTORS): another robot's state or action
    size is refused naming the feature; an absent environment state keeps our layout."""
    out = {}
    for ours, key in FEATURES.items():
        default = VECTORS[ours][1]
        names = _names(feats.get(key)) or list(default)
        if len(names) != len(default):
            raise DatasetError(
                where, f"features.{key}", f"{len(names)} dimensions",
                f"{len(default)} ({ours}: the store holds our robot's sizes; other robots' "
                "state and action sizes are not supported yet)",
            )  # fmt: skip
        out[LAYOUT_KEYS[ours]] = names
    return out


def _names(feature: dict | None) -> list[str]:
    """A feature's dimension names (LeRobot's "names": a list, or {"motors": [...]}), else
    dim_0..dim_{d-1}; an absent feature has none."""
    if not feature:
        return []
    names = feature.get("names")
    if isinstance(names, dict):
        names = next(iter(names.values()), None)
    width = int(np.prod(feature.get("shape", [0])))
    return [str(x) for x in names] if isinstance(names, list) and len(names) == width else [
        f"dim_{j}" for j in range(width)
    ]  # fmt: skip


def _episode_text(rows, tasks: dict, ep: dict, default: str, table: Path) -> str:
    if "task_index" in rows.column_names and rows.num_rows:
        index = int(rows.column("task_index")[0].as_py())
        if index in tasks and str(tasks[index]).strip():
            return str(tasks[index]).strip()
    listed = [t for t in ep.get("tasks", []) if str(t).strip()]
    if listed:
        return str(listed[0]).strip()
    if default.strip():
        return default.strip()
    raise DatasetError(
        table, "task_index", "the episode has no task text",
        "a task in meta/tasks.jsonl, or default_instruction= for data without language",
    )  # fmt: skip
