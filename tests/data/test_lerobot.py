"""LeRobot v2.1 out and in (gr2jax/data/lerobot.py), on datasets the tests write: ours ->
LeRobot -> ours keeps every vector, text and layout and the frames up to video compression; a
foreign robot's dataset (other state and action sizes, one camera, no scene state, an episode
without language) imports; damaged inputs are one error naming the file, nothing written."""

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gr2jax.data import open_dataset
from gr2jax.data.lerobot import (
    DATA_PATH,
    VIDEO_PATH,
    export_lerobot,
    import_lerobot,
    read_mp4,
    write_mp4,
)
from gr2jax.data.store import DatasetError
from gr2jax.data.writer import DatasetWriter

CAMS = {"static": [16, 16], "wrist": [8, 8]}


def _smooth(length, h, w, i):
    """Frames a video codec keeps: gradients that move with the step (episode i's offset)."""
    y, x = np.mgrid[0:h, 0:w]
    t = np.arange(length)[:, None, None]
    shape = (length, h, w)
    r, g = (
        np.broadcast_to((x * 8 + t * 4) % 256, shape),
        np.broadcast_to((y * 8 + i * 40) % 256, shape),
    )
    return np.stack([r, g, np.full(shape, 128)], -1).astype(np.uint8)


@pytest.fixture
def ours(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "ours"
    with DatasetWriter(
        path, {"kind": "demonstrations", "cameras": CAMS, "control_rate_hz": 30}
    ) as w:
        for i, n in enumerate((9, 14)):
            w.add_episode(
                frames={c: _smooth(n, h, wd, i) for c, (h, wd) in CAMS.items()},
                robot_obs=rng.normal(size=(n, 15)).astype(np.float32),
                scene_obs=rng.normal(size=(n, 24)).astype(np.float32),
                actions=rng.uniform(-1, 1, size=(n, 7)).astype(np.float32),
                instruction=f"open the drawer {i}", task="open_drawer", success=True,
            )  # fmt: skip
    return path


def test_ours_to_lerobot_and_back_keeps_the_episodes(ours, tmp_path):
    le = export_lerobot(ours, tmp_path / "le", progress=False)
    info = json.loads((le / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["total_episodes"] == 2
    assert info["total_frames"] == 23 and info["total_videos"] == 4 and info["fps"] == 30.0
    assert info["features"]["observation.state"]["shape"] == [15]
    assert info["features"]["observation.images.static"]["info"]["video.codec"] == "h264"
    lines = (le / "meta/episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["length"] for x in lines] == [9, 14]
    stats = json.loads((le / "meta/episodes_stats.jsonl").read_text().splitlines()[1])
    assert np.shape(stats["stats"]["observation.images.wrist"]["mean"]) == (3, 1, 1)
    rows = pq.read_table(le / "data/chunk-000/episode_000001.parquet")
    assert rows.column("index").to_pylist()[0] == 9  # global frame index
    back = tmp_path / "back"
    assert import_lerobot(le, back, resolution=(16, 16), progress=False) == 2
    a, b = open_dataset(ours), open_dataset(back)
    assert b.meta["robot_obs_layout"] == a.meta["robot_obs_layout"]
    for i in range(2):
        x, y = a.episode(i), b.episode(i)
        for k in ("robot_obs", "scene_obs", "actions"):
            np.testing.assert_array_equal(x[k], y[k])
        assert y["instruction"] == x["instruction"]
        err = np.abs(x["frames"]["static"].astype(int) - y["frames"]["static"].astype(int))
        assert err.mean() < 3.0  # h264 at crf 0 in yuv420p: chroma subsampling only


def _foreign(root: Path, tasks=({"task_index": 0, "task": "fold the towel"},), n=6, frames=None,
             state=15, action=7):  # fmt: skip
    """A LeRobot v2.1 dataset written by another tool: state and action with named motors (or
    none), one camera (observation.images.top), no environment state, fps 15."""
    motors = {"motors": [f"m{j}" for j in range(state)]}
    info = {
        "codebase_version": "v2.1", "robot_type": "gen3", "fps": 15, "chunks_size": 1000,
        "data_path": DATA_PATH, "video_path": VIDEO_PATH,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [state], "names": motors},
            "action": {"dtype": "float32", "shape": [action], "names": None},
            "observation.images.top": {"dtype": "video", "shape": [16, 16, 3]},
        },
    }  # fmt: skip
    (root / "meta").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps(info))
    (root / "meta/tasks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in tasks))
    (root / "meta/episodes.jsonl").write_text(json.dumps({"episode_index": 0, "length": n}) + "\n")
    rows = {
        "observation.state": pa.FixedSizeListArray.from_arrays(
            pa.array(np.arange(n * state, dtype=np.float32)), state
        ),
        "action": pa.FixedSizeListArray.from_arrays(
            pa.array(-np.arange(n * action, dtype=np.float32)), action
        ),
        "task_index": pa.array(np.zeros(n, np.int64)),
    }
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(rows), root / "data/chunk-000/episode_000000.parquet")
    video = root / "videos/chunk-000/observation.images.top/episode_000000.mp4"
    write_mp4(video, _smooth(n if frames is None else frames, 16, 16, 0), 15.0)
    return root


def test_a_dataset_from_another_tool_imports_with_one_camera_and_no_scene_state(tmp_path):
    src = _foreign(tmp_path / "gen3")
    assert import_lerobot(src, tmp_path / "ours", resolution=(8, 8), progress=False) == 1
    ds = open_dataset(tmp_path / "ours")
    assert ds.cameras == {"static": (8, 8)} and ds.meta["control_rate_hz"] == 15.0
    assert ds.meta["robot_obs_layout"] == [f"m{j}" for j in range(15)]
    assert ds.meta["action_layout"] == [f"dim_{j}" for j in range(7)]
    assert "zeros" in ds.meta["info"]["scene_obs"]  # said, not hidden
    ep = ds.episode(0)
    assert ep["robot_obs"].shape == (6, 15) and not ep["scene_obs"].any()
    np.testing.assert_array_equal(ep["actions"][1], -np.arange(7, 14, dtype=np.float32))
    assert ep["instruction"] == "fold the towel" and ep["frames"]["static"].shape == (6, 8, 8, 3)


def test_another_robots_sizes_are_refused_naming_the_feature(tmp_path):
    src = _foreign(tmp_path / "so100", state=6, action=6)
    with pytest.raises(DatasetError, match="6 dimensions.*15 .robot_obs") as e:
        import_lerobot(src, tmp_path / "ours", progress=False)
    assert e.value.field == "features.observation.state" and not (tmp_path / "ours").exists()


def test_no_language_needs_a_default_instruction(tmp_path):
    src = _foreign(tmp_path / "silent", tasks=())
    with pytest.raises(DatasetError, match="no task text") as e:
        import_lerobot(src, tmp_path / "ours", progress=False)
    assert e.value.field == "task_index" and not (tmp_path / "ours").exists()
    assert not (tmp_path / "ours.partial").exists()
    import_lerobot(src, tmp_path / "ours", default_instruction="do the task", progress=False)
    assert open_dataset(tmp_path / "ours").episode(0)["instruction"] == "do the task"


def _edit_info(root: Path, **changes) -> None:
    path = root / "meta" / "info.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


@pytest.mark.parametrize(
    "damage, file, text",
    [
        (lambda r: (r / "videos/chunk-000/observation.images.top/episode_000000.mp4").unlink(),
         "episode_000000.mp4", "missing video"),
        (lambda r: write_mp4(r / "videos/chunk-000/observation.images.top/episode_000000.mp4",
                             _smooth(4, 16, 16, 0), 15.0), "episode_000000.mp4", "4 frames"),
        (lambda r: _edit_info(r, codebase_version="v4.0"), "info.json", "'v4.0'"),
        (lambda r: (r / "data/chunk-000/episode_000000.parquet").unlink(),
         "episode_000000.parquet", "missing file"),
        (lambda r: (r / "meta/tasks.jsonl").write_text("{bad\n"), "tasks.jsonl", "invalid JSON"),
    ],
)  # fmt: skip
def test_a_damaged_lerobot_dataset_is_one_error_naming_the_file(tmp_path, damage, file, text):
    src = _foreign(tmp_path / "gen3")
    damage(src)
    with pytest.raises(DatasetError, match=text) as e:
        import_lerobot(src, tmp_path / "ours", progress=False)
    assert str(e.value.file).endswith(file)
    assert not (tmp_path / "ours").exists() and not (tmp_path / "ours.partial").exists()


def test_a_dataset_without_frames_cannot_be_exported(tmp_path):
    path = tmp_path / "frameless"
    with DatasetWriter(
        path, {"kind": "demonstrations", "cameras": CAMS, "control_rate_hz": 30}
    ) as w:
        w.add_episode(frames=None, robot_obs=np.zeros((3, 15), np.float32),
                      scene_obs=np.zeros((3, 24), np.float32), actions=np.zeros((3, 7), np.float32),
                      instruction="a", task="b", success=True, length=3)  # fmt: skip
    with pytest.raises(DatasetError, match="frames=sample"):
        export_lerobot(path, tmp_path / "le", progress=False)
    assert not (tmp_path / "le").exists()
    assert read_mp4 is not None


def _program(name):
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_programs_export_and_import_as_a_user_runs_them(ours, tmp_path, capsys):
    export, imp = _program("export_data"), _program("import_data")
    le, back = tmp_path / "le", tmp_path / "back"
    assert export.main([f"src={ours}", f"out={le}", "progress=false"]) == 0
    assert export.main([f"src={ours}", f"out={le}", "progress=false"]) == 2  # exists
    assert "overwrite=true" in capsys.readouterr().err
    argv = ["format=lerobot", f"src={le}", f"out={back}", "resolution=16", "progress=false"]
    assert imp.main([*argv, "static_camera=observation.images.side"]) == 2
    assert "no video feature 'observation.images.side'" in capsys.readouterr().err
    assert imp.main(argv) == 0
    assert open_dataset(back).cameras == {"static": (16, 16), "wrist": (16, 16)}
    out = capsys.readouterr().out  # the shipped tokenizer checked on a sample of the frames
    assert "tokenizer_default reconstructs a sample of these frames at static " in out
    from gr2jax.tokenizer.report import psnr_on_dataset

    scores = psnr_on_dataset(str(back), imp.SHIPPED_TOKENIZER, max_frames=8)
    assert set(scores) == {"static", "wrist"} and all(10 < db < 60 for db in scores.values())


def test_a_camera_the_tokenizer_codes_poorly_gets_a_note(monkeypatch, capsys):
    from gr2jax.tokenizer import report

    imp = _program("import_data")
    monkeypatch.setattr(report, "psnr_on_dataset", lambda data, tok: {"top": 21.5, "hand": 31.0})
    assert imp._check_tokenizer(imp.Options(src="x", out="data/mine")) == 0
    got = capsys.readouterr()
    assert "top 21.5 dB, hand 31.0 dB" in got.out
    assert "below 26 dB on top" in got.err and "TOKENIZER_DATA=data/mine" in got.err


V3_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def _to_v3(v21: Path, root: Path) -> Path:
    """LeRobot v2.1 -> v3.0 as LeRobot's converter lays it out: the episodes' rows in one data
    file, each camera's episodes one after the other in one mp4, the spans in meta/episodes,
    the tasks as a parquet whose strings are pandas' index."""
    info = json.loads((v21 / "meta/info.json").read_text())
    eps = [json.loads(x) for x in (v21 / "meta/episodes.jsonl").read_text().splitlines()]
    tasks = [json.loads(x) for x in (v21 / "meta/tasks.jsonl").read_text().splitlines()]
    cams = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    tables, videos, rows, start = [], {k: [] for k in cams}, [], 0
    for ep in eps:
        i, n = ep["episode_index"], ep["length"]
        tables.append(pq.read_table(v21 / DATA_PATH.format(episode_chunk=0, episode_index=i)))
        row = {
            "episode_index": i, "tasks": ep["tasks"], "length": n, "data/chunk_index": 0,
            "data/file_index": 0, "dataset_from_index": start, "dataset_to_index": start + n,
        }  # fmt: skip
        for k in cams:
            path = v21 / VIDEO_PATH.format(episode_chunk=0, video_key=k, episode_index=i)
            t0 = sum(len(v) for v in videos[k]) / info["fps"]
            videos[k].append(read_mp4(path))
            row.update({f"videos/{k}/chunk_index": 0, f"videos/{k}/file_index": 0,
                        f"videos/{k}/from_timestamp": t0,
                        f"videos/{k}/to_timestamp": t0 + n / info["fps"]})  # fmt: skip
        rows.append(row)
        start += n
    info.update(codebase_version="v3.0", data_path=V3_DATA, video_path=V3_VIDEO)
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps(info))
    pq.write_table(pa.Table.from_pylist(rows), root / "meta/episodes/chunk-000/file-000.parquet")
    pq.write_table(
        pa.table({"task_index": [t["task_index"] for t in tasks],
                  "__index_level_0__": [t["task"] for t in tasks]}),
        root / "meta/tasks.parquet",
    )  # fmt: skip
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.concat_tables(tables), root / V3_DATA.format(chunk_index=0, file_index=0))
    for k in cams:
        write_mp4(root / V3_VIDEO.format(video_key=k, chunk_index=0, file_index=0),
                  np.concatenate(videos[k]), info["fps"])  # fmt: skip
    return root


def test_lerobot_v3_imports_as_v2_1_does(ours, tmp_path):
    v21 = export_lerobot(ours, tmp_path / "le", progress=False)
    v3 = _to_v3(v21, tmp_path / "le_v3")
    assert import_lerobot(v3, tmp_path / "from_v3", resolution=(16, 16), progress=False) == 2
    import_lerobot(v21, tmp_path / "from_v21", resolution=(16, 16), progress=False)
    a, b = open_dataset(tmp_path / "from_v21"), open_dataset(tmp_path / "from_v3")
    assert b.meta["info"]["codebase_version"] == "v3.0"
    for i in range(2):
        x, y = a.episode(i), b.episode(i)
        for k in ("robot_obs", "scene_obs", "actions"):
            np.testing.assert_array_equal(x[k], y[k])
        assert y["instruction"] == x["instruction"] and y["length"] == x["length"]
        for c in CAMS:  # the second episode's frames come from the middle of one mp4
            err = np.abs(x["frames"][c].astype(int) - y["frames"][c].astype(int)).mean()
            assert err < 3.0, (i, c, err)


def test_a_v3_episode_short_of_frames_is_one_error(ours, tmp_path):
    v3 = _to_v3(export_lerobot(ours, tmp_path / "le", progress=False), tmp_path / "le_v3")
    table = pq.read_table(v3 / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    table[1]["videos/observation.images.wrist/from_timestamp"] = 20 / 30  # past the file's end
    pq.write_table(pa.Table.from_pylist(table), v3 / "meta/episodes/chunk-000/file-000.parquet")
    with pytest.raises(DatasetError, match="frames of episode 1 from frame 20") as e:
        import_lerobot(v3, tmp_path / "imported", progress=False)
    assert str(e.value.file).endswith("file-000.mp4")
    assert not (tmp_path / "imported").exists() and not (tmp_path / "imported.partial").exists()
