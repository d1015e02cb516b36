"""The episode store: round trip, atomic writes, overwrite protection, validation, statistics."""

import json

import numpy as np
import pytest

from gr2jax.data import store, writer
from gr2jax.data.store import (
    QUANTILE_BINS,
    STD_FLOOR,
    DatasetError,
    open_dataset,
)
from gr2jax.data.writer import DatasetWriter

VECTORS = ("robot_obs", "scene_obs", "actions")


def _same_episode(got: dict, want: dict) -> None:
    for cam, f in want["frames"].items():
        np.testing.assert_array_equal(got["frames"][cam], f)
        assert got["frames"][cam].dtype == np.uint8
    for name in VECTORS:
        np.testing.assert_array_equal(got[name], want[name])
        assert got[name].dtype == np.float32
    for key in ("instruction", "task", "success", "variant", "seed"):
        assert got[key] == want[key], key


def test_round_trip(written, episodes):
    ds = open_dataset(written)
    assert len(ds) == len(episodes)
    np.testing.assert_array_equal(ds.episode_lengths, [len(e["actions"]) for e in episodes])
    for i, want in enumerate(episodes):
        _same_episode(ds.episode(i), want)
        _same_episode(ds.episode(i, mmap=True), want)
        rec = ds.record(i)
        assert ds.instructions[rec["instruction_index"]] == want["instruction"]
        assert (rec["variant"], rec["seed"], rec["task"]) == (
            want["variant"],
            want["seed"],
            want["task"],
        )
    meta = ds.meta
    assert meta["format_version"] == store.FORMAT_VERSION and meta["kind"] == "demonstrations"
    assert meta["cameras"] == {"static": [12, 10], "gripper": [6, 6]}
    assert len(meta["robot_obs_layout"]) == 15 and len(meta["scene_obs_layout"]) == 24
    assert len(meta["action_layout"]) == 7
    assert meta["instructions"] == ["instruction 0", "instruction 1", "instruction 2"]
    assert meta["tasks"] == ["open_drawer", "close_drawer"]
    assert meta["num_steps"] == sum(ds.episode_lengths)
    ds.validate()
    # Nothing but the dataset is left behind: no staging folder, no temp files.
    assert sorted(p.name for p in written.parent.iterdir()) == ["demos"]
    assert sorted(p.name for p in written.iterdir()) == ["episodes", "meta.json"]


def test_template_lists_come_first(tmp_path, episodes, template):
    template.update(instructions=["instruction 2", "unused"], tasks=["close_drawer"])
    with DatasetWriter(tmp_path / "d", template) as w:
        w.add_episode(**episodes[0])
    meta = open_dataset(tmp_path / "d").meta
    assert meta["instructions"] == ["instruction 2", "unused", "instruction 0"]
    assert meta["tasks"] == ["close_drawer", "open_drawer"]
    assert meta["episodes"][0]["instruction_index"] == 2


def test_video_round_trip(tmp_path):
    tmpl = {"kind": "video", "cameras": {"static": [8, 8]}, "control_rate_hz": 10}
    clips = [np.full((n, 8, 8, 3), n, np.uint8) for n in (3, 7)]
    with DatasetWriter(tmp_path / "v", tmpl) as w:
        for n, clip in enumerate(clips):
            w.add_episode(frames={"static": clip}, caption=f"clip {n}", source=f"c{n}.mp4")
    ds = open_dataset(tmp_path / "v")
    assert ds.meta["stats"] == {} and ds.meta["instructions"] == ["clip 0", "clip 1"]
    ep = ds.episode(1)
    np.testing.assert_array_equal(ep["frames"]["static"], clips[1])
    assert ep["caption"] == "clip 1" and ep["source"] == "c1.mp4" and "actions" not in ep
    with pytest.raises(DatasetError, match="actions"):
        DatasetWriter(tmp_path / "v2", tmpl).add_episode(
            frames={"static": clips[0]}, caption="x", actions=np.zeros((3, 7))
        )


def test_frameless_episodes_round_trip_and_need_a_length_without_vectors(
    tmp_path, episodes, template
):
    """frames=None: an episode whose pictures live only as codes (make_data frames=sample)."""
    with DatasetWriter(tmp_path / "d", template) as w:
        w.add_episode(**episodes[0])
        w.add_episode(**dict(episodes[1], frames=None))
    ds = open_dataset(tmp_path / "d")
    assert [ds.has_frames(i) for i in range(2)] == [True, False]
    assert ds.meta["episodes"][1]["frames"] is False and "frames" not in ds.meta["episodes"][0]
    got = ds.episode(1, mmap=True)
    assert got["frames"] is None
    np.testing.assert_array_equal(got["actions"], episodes[1]["actions"])
    assert ds.meta["fingerprint"]
    ds.validate()
    tmpl = {"kind": "video", "cameras": {"static": [8, 8]}, "control_rate_hz": 10}
    w = DatasetWriter(tmp_path / "v", tmpl)
    with pytest.raises(DatasetError, match="length"):
        w.add_episode(frames=None, caption="no pictures, no length")
    w.add_episode(frames=None, caption="five steps", length=5)
    with pytest.raises(DatasetError, match="length"):  # a length that contradicts the frames
        w.add_episode(frames={"static": np.zeros((3, 8, 8, 3), np.uint8)}, caption="c", length=4)
    assert open_dataset(w.finalize().path).episode_lengths.tolist() == [5]


def _write_with_flipping_roll(path, episodes, template, seed):
    """The episodes with the TCP roll pointing down (around pi, flipping sign: the wrapped
    dims' case), written as a dataset; opened."""
    rng = np.random.default_rng(seed)
    for ep in episodes:
        roll = np.pi + 0.05 * rng.standard_normal(len(ep["robot_obs"]))
        ep["robot_obs"][:, 3] = (roll + np.pi) % (2 * np.pi) - np.pi
    with DatasetWriter(path, template) as w:
        for ep in episodes:
            w.add_episode(**ep)
    return open_dataset(path)


def test_stats_match_numpy(tmp_path, episodes, template):
    for ep in episodes:  # a constant dim: std floored, quantiles exact
        ep["robot_obs"][:, 6] = 0.04
    stats = _write_with_flipping_roll(tmp_path / "d", episodes, template, seed=1).meta["stats"]
    for name in ("robot_obs", "actions"):
        x = np.concatenate([ep[name] for ep in episodes]).astype(np.float64)
        s = {k: np.asarray(v) for k, v in stats[name].items() if k not in ("count", "wrapped")}
        assert stats[name]["count"] == len(x)
        linear = [d for d in range(x.shape[1]) if d not in stats[name].get("wrapped", [])]
        np.testing.assert_allclose(s["mean"][linear], x.mean(0)[linear], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(
            s["std"][linear], np.maximum(x.std(0), STD_FLOOR)[linear], rtol=1e-6
        )
        np.testing.assert_array_equal(s["min"], x.min(0))
        np.testing.assert_array_equal(s["max"], x.max(0))
        bin_width = (x.max(0) - x.min(0)) / QUANTILE_BINS
        for q, key in ((0.01, "q01"), (0.99, "q99")):
            err = np.abs(s[key] - np.quantile(x, q, axis=0))
            assert np.all(err <= bin_width + 1e-9), (name, key, err / np.maximum(bin_width, 1e-30))
    assert stats["robot_obs"]["std"][6] == STD_FLOOR
    assert stats["robot_obs"]["q01"][6] == pytest.approx(0.04)
    # The euler angles: circular mean and the std of the wrapped deviations.
    assert stats["robot_obs"]["wrapped"] == [3, 4, 5]
    roll = np.concatenate([ep["robot_obs"][:, 3] for ep in episodes]).astype(np.float64)
    assert np.sum(roll > 0) and np.sum(roll < 0)  # it does flip sign
    mean = np.arctan2(np.sin(roll).mean(), np.cos(roll).mean())
    dev = (roll - mean + np.pi) % (2 * np.pi) - np.pi
    assert stats["robot_obs"]["mean"][3] == pytest.approx(mean, abs=1e-9)
    assert stats["robot_obs"]["std"][3] == pytest.approx(dev.std(), rel=1e-6)
    assert stats["robot_obs"]["std"][3] < 0.1  # the linear std of these is ~3


def test_stats_are_the_same_held_in_memory_streamed_or_after_a_resume(
    tmp_path, episodes, template, monkeypatch
):
    """finalize holds the vectors in memory (this writer's as written, an earlier process's
    read from disk) up to a size, else streams them from disk: the same stats every way."""
    held = _write_with_flipping_roll(tmp_path / "held", episodes, template, seed=3).meta["stats"]
    monkeypatch.setattr(writer, "STATS_IN_MEMORY_BYTES", 0)  # nothing fits: every pass streams
    with DatasetWriter(tmp_path / "streamed", template) as w:
        for ep in episodes:
            w.add_episode(**ep)
    assert w._vectors == {}
    streamed = open_dataset(tmp_path / "streamed").meta["stats"]
    monkeypatch.undo()
    w = DatasetWriter(tmp_path / "resumed", template)
    w.add_episode(**episodes[0])
    del w  # an interrupted process: episode 0 is on disk only
    with DatasetWriter(tmp_path / "resumed", template, resume=True) as w:
        for ep in episodes[1:]:
            w.add_episode(**ep)
        assert sorted(w._vectors) == [f"{i:06d}" for i in range(1, len(episodes))]
    resumed = open_dataset(tmp_path / "resumed").meta["stats"]
    for name in ("robot_obs", "actions"):
        for key in ("mean", "std", "min", "max", "q01", "q99"):
            np.testing.assert_allclose(streamed[name][key], held[name][key], rtol=1e-9)
            np.testing.assert_allclose(resumed[name][key], held[name][key], rtol=1e-9)
        assert streamed[name]["count"] == resumed[name]["count"] == held[name]["count"]


def test_old_stats_get_wrapped_angles_on_read(tmp_path, episodes, template):
    """A dataset whose meta.json predates the wrapped angles: normalization_stats gives them
    the circular stats a fresh finalize would write, and leaves meta.json as it is."""
    fresh = _write_with_flipping_roll(tmp_path / "d", episodes, template, seed=2).meta["stats"]
    stats, upgraded = open_dataset(tmp_path / "d").normalization_stats()
    assert upgraded == [] and stats == fresh  # already wrapped: unchanged

    meta_file = tmp_path / "d" / "meta.json"
    meta = json.loads(meta_file.read_text())
    linear = np.concatenate([ep["robot_obs"] for ep in episodes]).astype(np.float64)
    meta["stats"]["robot_obs"].pop("wrapped")
    meta["stats"]["robot_obs"]["mean"] = linear.mean(0).tolist()  # the old, linear stats
    meta["stats"]["robot_obs"]["std"] = np.maximum(linear.std(0), STD_FLOOR).tolist()
    meta_file.write_text(json.dumps(meta))
    before = meta_file.read_text()
    old = open_dataset(tmp_path / "d")
    assert old.meta["stats"]["robot_obs"]["std"][3] > 2.0  # the flipping roll, linearly
    stats, upgraded = old.normalization_stats()
    assert upgraded == ["robot_obs"]
    assert stats["robot_obs"]["wrapped"] == [3, 4, 5]
    np.testing.assert_allclose(stats["robot_obs"]["mean"], fresh["robot_obs"]["mean"], atol=1e-7)
    np.testing.assert_allclose(stats["robot_obs"]["std"], fresh["robot_obs"]["std"], rtol=1e-6)
    assert stats["actions"] == fresh["actions"]
    assert meta_file.read_text() == before  # nothing written


def test_failure_mid_episode_leaves_no_partial_episode(tmp_path, episodes, template, monkeypatch):
    path = tmp_path / "d"
    w = DatasetWriter(path, template)
    w.add_episode(**episodes[0])
    w.add_episode(**episodes[1])
    calls = {"n": 0}
    real_write = writer._write_array

    def flaky(p, arr):
        calls["n"] += 1
        if calls["n"] == 3:  # after two of the episode's five arrays
            raise OSError("disk full (simulated)")
        real_write(p, arr)

    monkeypatch.setattr(writer, "_write_array", flaky)
    with pytest.raises(OSError, match="disk full"):
        w.add_episode(**episodes[2])
    monkeypatch.setattr(writer, "_write_array", real_write)
    ep_dir = path.with_name("d.partial") / "episodes"
    assert sorted(p.name for p in ep_dir.iterdir()) == ["000000", "000001"]
    assert w.num_episodes == 2
    # The writer goes on where it was; nothing earlier was touched.
    w.add_episode(**episodes[3])
    ds = w.finalize()
    assert len(ds) == 3
    for i, want in enumerate((episodes[0], episodes[1], episodes[3])):
        _same_episode(ds.episode(i), want)


def test_crash_then_resume(tmp_path, episodes, template):
    path = tmp_path / "d"
    w = DatasetWriter(path, template)
    w.add_episode(**episodes[0])
    # A crash mid-episode leaves a hidden temp folder and no meta.json.
    (path.with_name("d.partial") / "episodes" / ".tmp-000001-x").mkdir()
    del w
    with pytest.raises(DatasetError, match="unfinished write"):
        open_dataset(path)
    with pytest.raises(DatasetError, match="resume=True"):
        DatasetWriter(path, template)
    other = dict(template, control_rate_hz=15)
    with pytest.raises(DatasetError, match="template differs"):
        DatasetWriter(path, other, resume=True)
    with DatasetWriter(path, template, resume=True) as w:
        assert w.num_episodes == 1
        w.add_episode(**episodes[1])
    ds = open_dataset(path)
    assert len(ds) == 2
    _same_episode(ds.episode(1), episodes[1])


def test_exception_in_with_block_does_not_finalize(tmp_path, episodes, template):
    path = tmp_path / "d"
    with pytest.raises(RuntimeError), DatasetWriter(path, template) as w:
        w.add_episode(**episodes[0])
        raise RuntimeError("boom")
    assert not path.exists() and (tmp_path / "d.partial" / "episodes" / "000000").is_dir()


def test_never_overwrites_unless_asked(written, episodes, template):
    before = open_dataset(written).meta
    with pytest.raises(DatasetError, match="overwrite=True"):
        DatasetWriter(written, template)
    w = DatasetWriter(written, template, overwrite=True)
    w.add_episode(**episodes[3])
    # Until finalize, the old dataset is untouched and readable.
    assert open_dataset(written).meta == before
    w.finalize()
    ds = open_dataset(written)
    assert len(ds) == 1
    _same_episode(ds.episode(0), episodes[3])
    assert sorted(p.name for p in written.parent.iterdir()) == ["demos"]


def test_refuses_a_foreign_folder(tmp_path, template):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="no meta.json"):
        DatasetWriter(tmp_path / "x", template, overwrite=True)
    assert (tmp_path / "x" / "notes.txt").read_text() == "mine"


# --- validation: every error names its file and field


def _edit_meta(path, fn):
    meta = json.loads((path / "meta.json").read_text())
    fn(meta)
    (path / "meta.json").write_text(json.dumps(meta))


def test_missing_meta(tmp_path):
    with pytest.raises(DatasetError, match="missing dataset meta") as e:
        open_dataset(tmp_path)
    assert e.value.file.endswith("meta.json")


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda m: m.update(format_version=99), "format_version"),
        (lambda m: m.pop("cameras"), "cameras"),
        (lambda m: m.update(cameras={"static": [12]}), "cameras.static"),
        (lambda m: m.update(kind="images"), "kind"),
        (lambda m: m.update(control_rate_hz=-1), "control_rate_hz"),
        (lambda m: m["robot_obs_layout"].pop(), "robot_obs_layout"),
        (lambda m: m["stats"]["actions"]["std"].pop(), "stats.actions.std"),
        (lambda m: m["stats"]["robot_obs"].pop("q99"), "stats.robot_obs.q99"),
        (lambda m: m["episodes"][2].update(length="5"), "episodes[2].length"),
        (lambda m: m["episodes"][1].update(instruction_index=7), "episodes[1].instruction_index"),
        (lambda m: m.pop("instructions"), "instructions"),
        (lambda m: m.update(num_episodes=3), "num_episodes"),
        # Episode folders stay inside the dataset (this one exists, in another dataset).
        (
            lambda m: m["episodes"][0].update(file="episodes/../../demos/episodes/000000"),
            "episodes[0].file",
        ),
        (lambda m: m["episodes"][1].update(file="/tmp/000001"), "episodes[1].file"),
    ],
)
def test_malformed_meta_names_field(written, edit, field):
    _edit_meta(written, edit)
    with pytest.raises(DatasetError) as e:
        open_dataset(written)
    assert e.value.field == field and e.value.file.endswith("meta.json")
    assert field in str(e.value)


def test_meta_not_json(written):
    (written / "meta.json").write_text("{not json")
    with pytest.raises(DatasetError, match="valid JSON"):
        open_dataset(written)


def _save(path, arr):
    np.save(path, arr)


def _nan_at(path, step):
    a = np.load(path)
    a[step, 0] = np.nan
    np.save(path, a)


@pytest.mark.parametrize(
    "corrupt, field, text",
    [
        (lambda d: _save(d / "robot_obs.npy", np.zeros((9, 15))), "robot_obs", "dtype float64"),
        (
            lambda d: _save(d / "actions.npy", np.zeros((9, 6), np.float32)),
            "actions",
            "shape [T, 7]",
        ),
        (
            lambda d: _save(d / "scene_obs.npy", np.zeros((8, 24), np.float32)),
            "scene_obs",
            "8 steps",
        ),
        (
            lambda d: _save(d / "frames_static.npy", np.zeros((9, 12, 11, 3), np.uint8)),
            "frames_static",
            "shape [T, 12, 10, 3]",
        ),
        (
            lambda d: _save(d / "frames_side.npy", np.zeros((9, 4, 4, 3), np.uint8)),
            "frames",
            "unknown camera 'side'",
        ),
        (lambda d: (d / "actions.npy").unlink(), "actions", "missing file"),
        (  # written by hand or another tool: NaN reaches no training step
            lambda d: _save(
                d / "actions.npy",
                np.where(np.arange(9)[:, None] == 4, np.inf, 0.0).repeat(7, 1).astype(np.float32),
            ),
            "actions",
            "NaN or Inf at step 4",
        ),
        (
            lambda d: (d / "episode.json").write_text(
                json.dumps({"length": 9, "instruction": " ", "task": "b", "success": True})
            ),
            "instruction",
            "an empty text",
        ),
        (lambda d: _nan_at(d / "robot_obs.npy", 3), "robot_obs", "NaN or Inf at step 3"),
        (lambda d: _nan_at(d / "scene_obs.npy", 0), "scene_obs", "NaN or Inf at step 0"),
        (  # a lone surrogate, as bytes decoded with errors="surrogateescape" leave it
            lambda d: (d / "episode.json").write_text(
                json.dumps(
                    {"length": 9, "instruction": "dr\udce4wer", "task": "b", "success": True}
                )
            ),
            "instruction",
            "is not UTF-8",
        ),
        (lambda d: (d / "robot_obs.npy").write_bytes(b"garbage"), "robot_obs", "unreadable"),
        (
            lambda d: (d / "episode.json").write_text(
                json.dumps({"length": 9, "instruction": "a", "task": "b", "success": "yes"})
            ),
            "success",
            "bool",
        ),
    ],
)
def test_malformed_episode_names_field(written, corrupt, field, text):
    corrupt(written / "episodes" / "000000")
    ds = open_dataset(written)  # meta is fine; the episode is checked when read
    with pytest.raises(DatasetError) as e:
        ds.episode(0)
    assert e.value.field == field and text in str(e.value)
    assert "000000" in e.value.file
    ds.episode(1)  # the other episodes still read


def _flip_byte(path, offset_from_end):
    data = bytearray(path.read_bytes())
    data[-offset_from_end] ^= 0x01
    path.write_bytes(data)


@pytest.mark.parametrize(
    "file, back",
    [("actions.npy", 3), ("robot_obs.npy", 40), ("frames_static.npy", 10 * 3 * 2)],
)
def test_a_byte_changed_on_disk_is_found_where_the_contents_are_verified(written, file, back):
    """Each episode records its sha256 as it is written: a byte flipped later (in the vectors,
    or in a frame's pixel on the digest's 4x4 grid) still reads, but verify=True, the
    dataset's contents check and a token store's build refuse the episode, naming it."""
    folder = written / "episodes" / "000001"
    ds = open_dataset(written)
    ds.validate(contents=True)  # as written: passes
    if file.startswith("frames_"):  # the pixel at row 8 (on the grid), column 0, of the last frame
        h, w = ds.cameras["static"]
        back = (h - 8) * w * 3
    _flip_byte(folder / file, back)
    ds.episode(1)  # shapes and values are still valid: only the digest can tell
    with pytest.raises(DatasetError, match="differ from the sha256 recorded") as e:
        ds.episode(1, verify=True)
    assert e.value.field == "sha256" and "000001" in e.value.file
    with pytest.raises(DatasetError, match="000001"):
        ds.validate(contents=True)
    ds.validate()  # headers only: no contents read
    for i in (0, 2, 3):
        ds.episode(i, verify=True)  # the other episodes verify
    from gr2jax.tokenizer.data import iter_episodes  # what a token store is built from

    with pytest.raises(DatasetError, match="000001.*differ from the sha256"):
        list(iter_episodes(str(written)))


def test_an_episode_written_before_the_digest_still_verifies(written):
    info = written / "episodes" / "000000" / "episode.json"
    meta = json.loads(info.read_text())
    del meta["sha256"]
    info.write_text(json.dumps(meta))
    open_dataset(written).validate(contents=True)


def test_missing_episode_folder(written):
    import shutil

    shutil.rmtree(written / "episodes" / "000002")
    with pytest.raises(DatasetError, match="missing episode folder") as e:
        open_dataset(written)
    assert e.value.field == "episodes[2].file"


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda e: e["frames"].update(static=e["frames"]["static"] / 255.0), "frames_static"),
        (lambda e: e["frames"].pop("gripper"), "frames.gripper"),
        (lambda e: e["frames"].update(side=e["frames"]["static"]), "frames"),
        (lambda e: e["actions"].__setitem__((0, 0), np.nan), "actions"),
        (lambda e: e["robot_obs"].__setitem__((2, 1), np.inf), "robot_obs"),
        (lambda e: e["scene_obs"].__setitem__((0, 0), np.nan), "scene_obs"),
        (lambda e: e.update(actions=e["actions"][:-1]), "actions"),
        (lambda e: e.update(robot_obs=e["robot_obs"].astype(np.int32)), "robot_obs"),
        (lambda e: e.update(task=None), "task"),
        (lambda e: e.update(caption="not for demonstrations"), "caption"),
        (lambda e: e.update(instruction=""), "instruction"),
        (lambda e: e.update(instruction="open the dr\udce4wer"), "instruction"),  # not UTF-8
    ],
)
def test_writer_validates_episodes(tmp_path, episodes, template, change, field):
    ep = episodes[0]
    change(ep)
    w = DatasetWriter(tmp_path / "d", template)
    with pytest.raises(DatasetError) as e:
        w.add_episode(**ep)
    assert e.value.field == field
    assert w.num_episodes == 0
    assert list((tmp_path / "d.partial" / "episodes").iterdir()) == []


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda t: t.pop("cameras"), "cameras"),
        (lambda t: t.update(cameras={"a b": [4, 4]}), "cameras"),
        (lambda t: t.update(kind="demos"), "kind"),
        (lambda t: t.update(action_layout=["x"]), "action_layout"),
        (lambda t: t.update(colour="red"), "colour"),
        (lambda t: t.update(info=["not", "a", "dict"]), "info"),
    ],
)
def test_writer_validates_template(tmp_path, template, change, field):
    change(template)
    with pytest.raises(DatasetError) as e:
        DatasetWriter(tmp_path / "d", template)
    assert e.value.field == field


def test_streaming_stats_on_many_rows():
    rng = np.random.default_rng(1)
    chunks = [rng.standard_t(3, size=(n, 4)) * [1, 5, 0.001, 1] for n in (5000, 1, 12000, 300)]
    stats = store.compute_stats(lambda: iter(chunks))
    x = np.concatenate(chunks)
    width = (x.max(0) - x.min(0)) / QUANTILE_BINS
    np.testing.assert_allclose(stats["mean"], x.mean(0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(stats["std"], np.maximum(x.std(0), STD_FLOOR), rtol=1e-9)
    for q, key in ((0.01, "q01"), (0.99, "q99")):
        assert np.all(np.abs(np.asarray(stats[key]) - np.quantile(x, q, axis=0)) <= width)


def test_normalize_round_trip_with_wrapped_angles():
    stats = {"mean": np.array([1.0, 3.1]), "std": np.array([2.0, 0.1]), "wrapped": (1,)}
    x = np.array([[3.0, 3.13], [-1.0, -3.13]])
    z = store.normalize(x, stats)
    np.testing.assert_allclose(z[:, 0], [1.0, -1.0])
    np.testing.assert_allclose(z[:, 1], [0.3, (2 * np.pi - 6.23) / 0.1], atol=1e-6)  # near
    np.testing.assert_allclose(store.denormalize(z, stats), x, atol=1e-9)
    plain = {"mean": stats["mean"], "std": stats["std"]}  # stats without wrapped dims
    np.testing.assert_allclose(store.normalize(x, plain)[1, 1], (-3.13 - 3.1) / 0.1)
