"""The text-video importer: index validation, crop + area resize, and (with PyAV) a real import."""

import json
import sys

import numpy as np
import pytest

from gr2jax.data import importers
from gr2jax.data.importers import read_index, resize_frames
from gr2jax.data.store import DatasetError, open_dataset

# --- resizing (NumPy only)


def test_center_crop_then_area_resize():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (4, 8, 3), dtype=np.uint8)
    out = resize_frames(img, (2, 2))  # crop the centred 4x4, then average 2x2 blocks
    centre = img[:, 2:6].astype(np.float64)
    want = centre.reshape(2, 2, 2, 2, 3).mean(axis=(1, 3))
    np.testing.assert_array_equal(out, np.rint(want).astype(np.uint8))
    tall = resize_frames(np.transpose(img, (1, 0, 2)), (2, 2))  # too tall: crop height instead
    np.testing.assert_array_equal(tall, np.transpose(out, (1, 0, 2)))


def test_area_resize_non_integer_factor_and_batch():
    frames = np.full((3, 7, 5, 3), 77, np.uint8)
    frames[1] = 200
    out = resize_frames(frames, (3, 3))
    assert out.shape == (3, 3, 3, 3) and out.dtype == np.uint8
    assert (out[0] == 77).all() and (out[1] == 200).all()
    w = importers._area_weights(7, 3)
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=1e-6)
    ramp = np.arange(7, dtype=np.float32)
    # Output 0 covers pixels 0, 1 and a third of 2: (0 + 1 + 2 / 3) / (7 / 3) = 5 / 7.
    np.testing.assert_allclose(w @ ramp, [5 / 7, 3.0, 37 / 7], rtol=1e-5)


# --- the index


def _touch(folder, *names):
    for n in names:
        (folder / n).write_bytes(b"x")


def test_csv_index(tmp_path):
    _touch(tmp_path, "a.mp4", "b.mp4")
    (tmp_path / "index.csv").write_text('path,caption\na.mp4,"pick up, the cup"\nb.mp4, drop it \n')
    entries = read_index(tmp_path / "index.csv")
    assert [(e.path.name, e.caption, e.line) for e in entries] == [
        ("a.mp4", "pick up, the cup", 2),
        ("b.mp4", "drop it", 3),
    ]


def test_jsonl_index_with_other_columns(tmp_path):
    (tmp_path / "vids").mkdir()
    _touch(tmp_path / "vids", "a.webm")
    (tmp_path / "i.jsonl").write_text(json.dumps({"video": "a.webm", "text": "wave"}) + "\n\n")
    entries = read_index(
        tmp_path / "i.jsonl",
        video_root=tmp_path / "vids",
        path_column="video",
        caption_column="text",
    )
    assert entries[0].caption == "wave" and entries[0].path == tmp_path / "vids" / "a.webm"


@pytest.mark.parametrize(
    "name, text, field, message",
    [
        ("i.csv", "path,label\na.mp4,x\n", "caption", "missing column in the header"),
        ("i.csv", "file,caption\na.mp4,x\n", "path", "missing column"),
        ("i.csv", "path,caption\na.mp4,\n", "caption", "line 2"),
        ("i.jsonl", '{"path": "a.mp4", "caption": "x"}\n{"path": "a.mp4"}\n', "caption", "line 2"),
        ("i.jsonl", '{"path": "a.mp4", "caption": "x"}\n{oops\n', "line 2", "invalid JSON"),
        ("i.jsonl", '["a.mp4", "x"]\n', "line 1", "JSON object"),
        ("i.txt", "a.mp4 x\n", None, ".csv or .jsonl"),
        ("i.csv", "", None, "empty file"),
    ],
)
def test_bad_index_names_field(tmp_path, name, text, field, message):
    _touch(tmp_path, "a.mp4")
    (tmp_path / name).write_text(text)
    with pytest.raises(DatasetError) as e:
        read_index(tmp_path / name)
    assert e.value.field == field and message in str(e.value)
    assert e.value.file.endswith(name)


def test_missing_videos_are_all_named(tmp_path):
    _touch(tmp_path, "here.mp4")
    rows = ["path,caption", "here.mp4,a", "gone1.mp4,b", "sub/gone2.mp4,c"]
    (tmp_path / "i.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(DatasetError, match="2 video file") as e:
        read_index(tmp_path / "i.csv")
    assert "gone1.mp4 (line 3)" in str(e.value) and "sub/gone2.mp4 (line 4)" in str(e.value)
    assert "here.mp4" not in str(e.value)


def test_missing_pyav_names_the_pip_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "av", None)  # makes `import av` fail
    with pytest.raises(ImportError, match=rf"pip install av=={importers.AV_VERSION}"):
        importers.require_av()


# --- a real import of videos the test writes itself


SRC_FPS, N_FRAMES, STEP = 20, 25, 10  # frame i is uniform grey 10 * i: 0 .. 240


def _write_video(av, path, n=N_FRAMES, size=(32, 48)):
    codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=SRC_FPS)
        s.height, s.width = size
        s.pix_fmt = "yuv420p"
        for i in range(n):
            frame = np.full((*size, 3), STEP * i, np.uint8)
            for p in s.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def _source_index(frames):
    """Which source frame each decoded frame is (from its grey level)."""
    return np.rint(frames.reshape(len(frames), -1).mean(1) / STEP).astype(int)


@pytest.mark.parametrize("fps", [10.0, 20.0, 40.0, 7.0])
def test_decode_resamples_to_fps(tmp_path, fps):
    av = pytest.importorskip("av")
    _write_video(av, tmp_path / "v.mp4")
    frames = importers.decode_video(tmp_path / "v.mp4", fps=fps, resolution=(8, 8))
    t_last = (N_FRAMES - 1) / SRC_FPS
    n = int(np.floor(t_last * fps + 1e-6)) + 1
    assert frames.shape == (n, 8, 8, 3) and frames.dtype == np.uint8
    want = np.floor(np.arange(n) * SRC_FPS / fps + 1e-6).astype(int)  # latest frame at n / fps
    np.testing.assert_array_equal(_source_index(frames), want)
    capped = importers.decode_video(tmp_path / "v.mp4", fps=fps, resolution=(8, 8), max_frames=3)
    assert len(capped) == 3


def test_import_video_corpus(tmp_path):
    av = pytest.importorskip("av")
    (tmp_path / "clips").mkdir()
    _write_video(av, tmp_path / "clips" / "one.mp4")
    _write_video(av, tmp_path / "clips" / "two.mp4", n=12)
    (tmp_path / "clips" / "broken.mp4").write_bytes(b"not a video at all")
    lines = [
        {"path": "clips/one.mp4", "caption": "push the cup left"},
        {"path": "clips/broken.mp4", "caption": "nothing"},
        {"path": "clips/two.mp4", "caption": "open the box"},
    ]
    (tmp_path / "index.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    report = importers.import_video_corpus(
        tmp_path / "index.jsonl", tmp_path / "ds", resolution=(16, 16), fps=10, progress=False
    )
    assert report.episodes == 2 and len(report.skipped) == 1 and "broken.mp4" in report.skipped[0]
    ds = open_dataset(tmp_path / "ds")
    assert ds.meta["kind"] == "video" and ds.meta["cameras"] == {"static": [16, 16]}
    assert ds.meta["control_rate_hz"] == 10 and ds.meta["info"]["skipped"] == report.skipped
    assert ds.instructions == ["push the cup left", "open the box"]
    one, two = ds.episode(0), ds.episode(1)
    assert one["caption"] == "push the cup left" and one["source"].endswith("one.mp4")
    assert one["frames"]["static"].shape == (13, 16, 16, 3)
    np.testing.assert_array_equal(_source_index(one["frames"]["static"]), 2 * np.arange(13))
    assert two["frames"]["static"].shape == (6, 16, 16, 3)
    assert report.frames == 19
    with pytest.raises(DatasetError, match="overwrite=True"):
        importers.import_video_corpus(tmp_path / "index.jsonl", tmp_path / "ds", progress=False)
    with pytest.raises(DatasetError, match="cannot import"):
        importers.import_video_corpus(
            tmp_path / "index.jsonl", tmp_path / "ds2", on_error="raise", progress=False
        )
