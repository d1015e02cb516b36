"""CALVIN's dataset in (gr2jax/data/importers.py import_calvin), on a split folder the test
writes to CALVIN's published layout (mees/calvin's loaders: one episode_XXXXXXX.npz per frame,
lang_annotations/auto_lang_ann.npy, scene_info.npy): every annotated window one demonstration
with its arrays, resized frames, instruction, task and variant; damaged inputs one error naming
the file and field, with nothing written."""

from pathlib import Path

import numpy as np
import pytest

from gr2jax.data import open_dataset
from gr2jax.data.importers import import_calvin
from gr2jax.data.store import DatasetError


def _frame(rng, i):
    return {
        "actions": rng.normal(size=7),
        "rel_actions": np.clip(rng.normal(size=7), -1, 1),
        "robot_obs": rng.normal(size=15),
        "scene_obs": rng.normal(size=24),
        "rgb_static": np.full((20, 20, 3), i % 256, np.uint8),  # 200 x 200 in the release
        "rgb_gripper": rng.integers(0, 256, (12, 12, 3), dtype=np.uint8),  # 84 x 84
        "depth_static": rng.normal(size=(20, 20)),
    }


def write_calvin_split(root: Path, ids=range(100, 130), windows=((100, 109), (112, 129))):
    """A CALVIN split folder: frames with float64 arrays as released, two annotated windows."""
    split = root / "training"
    (split / "lang_annotations").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in ids:
        np.savez(split / f"episode_{i:07d}.npz", **_frame(rng, i))
    tasks = ["open_drawer", "lift_red_block_table"][: len(windows)]
    ann = {
        "language": {"ann": [f"please {t.replace('_', ' ')}" for t in tasks], "task": tasks,
                     "emb": np.zeros((len(tasks), 1, 384), np.float32)},
        "info": {"episodes": [], "indx": list(windows)},
    }  # fmt: skip
    np.save(split / "lang_annotations" / "auto_lang_ann.npy", ann, allow_pickle=True)
    np.save(split / "scene_info.npy", {"calvin_scene_B": [100, 110], "calvin_scene_C": [111, 200]})
    np.save(split / "ep_start_end_ids.npy", np.array([[100, 129]]))
    return split


def test_each_annotated_window_is_one_demonstration_with_its_arrays(tmp_path):
    split = write_calvin_split(tmp_path / "task_BC_D")
    report = import_calvin(tmp_path / "task_BC_D", tmp_path / "ours", resolution=(8, 8),
                           progress=False)  # fmt: skip
    assert report.episodes == 2 and report.frames == 10 + 18
    ds = open_dataset(tmp_path / "ours")
    assert ds.kind == "demonstrations" and ds.cameras == {"static": (8, 8), "wrist": (8, 8)}
    ep = ds.episode(1, verify=True)
    assert ep["length"] == 18 and ep["task"] == "lift_red_block_table"
    assert ep["instruction"] == "please lift red block table" and ep["variant"] == "C"
    assert ds.episode(0)["variant"] == "B"
    with np.load(split / "episode_0000115.npz") as f:
        np.testing.assert_allclose(ep["actions"][3], f["rel_actions"].astype(np.float32))
        np.testing.assert_allclose(ep["robot_obs"][3], f["robot_obs"].astype(np.float32))
        np.testing.assert_allclose(ep["scene_obs"][3], f["scene_obs"].astype(np.float32))
    assert ep["actions"].dtype == np.float32 and ep["frames"]["static"].shape == (18, 8, 8, 3)
    assert (ep["frames"]["static"][3] == 115).all()  # frame 115, resized (a flat image stays)
    assert ds.meta["stats"]["actions"]["mean"] is not None  # normalisation stats, as ours


@pytest.mark.parametrize(
    "damage, file, field",
    [
        (lambda s: (s / "episode_0000104.npz").unlink(), "episode_0000104.npz", None),
        (lambda s: np.savez(s / "episode_0000105.npz", robot_obs=np.zeros(15)),
         "episode_0000105.npz", "rel_actions"),
        (lambda s: (s / "lang_annotations" / "auto_lang_ann.npy").unlink(),
         "auto_lang_ann.npy", None),
        (lambda s: np.save(s / "lang_annotations" / "auto_lang_ann.npy",
                           {"language": {"ann": ["a"], "task": ["b", "c"]},
                            "info": {"indx": [(100, 101)]}}, allow_pickle=True),
         "auto_lang_ann.npy", "info.indx"),
    ],
)  # fmt: skip
def test_a_damaged_split_is_one_error_naming_the_file_and_nothing_is_written(
    tmp_path, damage, file, field
):
    split = write_calvin_split(tmp_path / "calvin")
    damage(split)
    with pytest.raises(DatasetError) as e:
        import_calvin(split, tmp_path / "ours", progress=False)
    assert e.value.file.endswith(file) and e.value.field == field
    assert not (tmp_path / "ours").exists() and not (tmp_path / "ours.partial").exists()


def test_the_command_imports_a_split_and_names_a_damaged_file(tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "import_data", Path(__file__).resolve().parents[2] / "experiments" / "import_data.py"
    )
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    split = write_calvin_split(tmp_path / "calvin")
    out = tmp_path / "ours"
    argv = ["format=calvin", f"src={tmp_path / 'calvin'}", f"out={out}", "resolution=8"]
    argv.append("check_tokenizer=")  # the tokenizer's check: tests/data/test_lerobot.py
    assert cli.main([*argv, "progress=false"]) == 0
    assert f"{out}: 2 episodes, 28 frames" in capsys.readouterr().out
    assert cli.main([*argv, "format=rlds"]) == 2
    assert "format" in capsys.readouterr().err
    np.savez(split / "episode_0000120.npz", rel_actions=np.zeros(7))
    assert cli.main([*argv, f"out={tmp_path / 'again'}", "progress=false"]) == 2
    err = capsys.readouterr().err.strip()
    assert "episode_0000120.npz" in err and "robot_obs" in err and len(err.splitlines()) == 1
    assert cli.main(["format=calvin", f"out={out}"]) == 2
    assert "missing src=" in capsys.readouterr().err
