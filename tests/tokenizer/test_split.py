"""Which frames the tokenizer trains on and which it is judged on: a spanning stride over all
episodes, and held-out frames from whole scenes (rollouts) spread over the corpus."""

import numpy as np
import pytest

from gr2jax.config import ConfigError
from gr2jax.tokenizer import DataError, TokenizerTrainConfig
from gr2jax.tokenizer.data import holdout_scenes, spanning_stride, split_holdout


def _scenes(lengths):
    """Frames whose pixel value is their scene id (so a frame names its source), + the ids."""
    episode = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
    frames = np.broadcast_to(episode[:, None, None, None], (len(episode), 2, 2, 3))
    return {"static": frames.astype(np.uint8), "wrist": frames.astype(np.uint8) + 100}, episode


@pytest.mark.parametrize(
    "lengths,budget", [([100] * 1260, 20000), ([5, 5, 5], 7), ([3], 2), ([7, 1, 9, 2], 5)]
)
def test_spanning_stride_is_the_smallest_that_fits(lengths, budget):
    def taken(k):
        return sum(-(-n // k) for n in lengths)

    k = spanning_stride(lengths, budget)
    assert taken(k) <= budget and (k == 1 or taken(k - 1) > budget)


def test_spanning_stride_ends_when_episodes_outnumber_the_budget():
    """Each episode gives at least one frame: no stride fits, the longest length is the most."""
    assert spanning_stride([5] * 10, 5) == 5 and spanning_stride([100] * 3000, 2000) == 100


def test_held_out_scenes_are_spread_whole_and_never_trained_on():
    frames, scene = _scenes([10] * 100)
    train, held, held_scenes = split_holdout(frames, 30, scene, every=20)
    held_ids = set(np.unique(held["static"][:, 0, 0, 0]))
    assert held_ids == {19, 39, 59, 79, 99} == set(held_scenes)  # every 20th, across the corpus
    assert not held_ids & set(np.unique(train["static"][:, 0, 0, 0]))
    assert len(train["static"]) == 950 and len(held["static"]) == 30
    # frames picked evenly: all five held-out episodes contribute, views stay aligned
    assert np.bincount(held["static"][:, 0, 0, 0] // 20).min() >= 5
    np.testing.assert_array_equal(held["wrist"], held["static"] + 100)


def test_too_few_held_out_frames_take_scenes_from_the_end_but_leave_one_to_train():
    frames, scene = _scenes([4] * 5)  # fewer than `every` episodes: the last one, then more
    assert holdout_scenes(scene, 4, every=20) == [4]
    assert holdout_scenes(scene, 9, every=20) == [2, 3, 4]
    train, held, held_scenes = split_holdout(frames, 9, scene, every=20)
    assert held_scenes == [2, 3, 4]
    assert set(np.unique(train["static"][:, 0, 0, 0])) == {0, 1} and len(held["static"]) == 9
    with pytest.raises(DataError, match="at least one scene must stay for"):
        split_holdout(frames, 17, scene, every=20)


def test_a_missing_or_empty_source_is_named():
    from gr2jax.tokenizer.data import load_frames

    with pytest.raises(DataError, match="no frame source given"):
        load_frames("")
    with pytest.raises(DataError, match="does not exist"):
        load_frames("/nonexistent/corpus")


def test_a_damaged_or_mislabelled_npz_is_named(tmp_path):
    from gr2jax.tokenizer.data import load_frames

    frames = np.zeros((4, 8, 8, 3), np.uint8)
    good = tmp_path / "good.npz"
    np.savez(good, frames=frames)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:60])
    bare = tmp_path / "bare.npz"
    with open(bare, "wb") as f:
        np.save(f, frames)  # a .npy under an .npz name
    for path, message in ((truncated, "not a readable .npz"), (bare, "one array, not an .npz")):
        with pytest.raises(DataError, match=message):
            load_frames(str(path))
    # Random damage to a compressed archive: always one of our errors, never numpy's or zlib's
    # (a bad deflate stream, a garbled header, an unknown compression method, ...).
    packed = tmp_path / "packed.npz"
    np.savez_compressed(packed, frames=np.arange(4 * 8 * 8 * 3, dtype=np.uint8).reshape(4, 8, 8, 3))
    raw = packed.read_bytes()
    rng = np.random.default_rng(0)
    for trial in range(60):
        damaged = np.frombuffer(raw, np.uint8).copy()
        damaged[rng.integers(0, len(raw), 8)] = rng.integers(0, 256, 8, dtype=np.uint8)
        path = tmp_path / f"damaged_{trial}.npz"
        path.write_bytes(damaged.tobytes())
        try:
            load_frames(str(path))
        except DataError:
            pass  # anything else propagates and fails the test


def test_without_episode_ids_the_last_frames_are_held_out():
    frames, _ = _scenes([6, 6])
    train, held, held_scenes = split_holdout(frames, 4, None)
    assert held_scenes is None
    assert len(train["static"]) == 8 and (held["static"][:, 0, 0, 0] == 1).all()
    with pytest.raises(DataError, match="need more than holdout_frames=12"):
        split_holdout(frames, 12, None)


def test_config_refuses_bad_split_values():
    with pytest.raises(ConfigError, match="frame_stride >= 0"):
        TokenizerTrainConfig(frame_stride=-1)
    with pytest.raises(ConfigError, match="holdout_every must be >= 2"):
        TokenizerTrainConfig(holdout_every=1)
    frames, scene = _scenes([4] * 5)
    with pytest.raises(DataError, match="every=1: must be >= 2"):
        split_holdout(frames, 4, scene, every=1)


def test_clips_of_one_rollout_are_one_scene(tmp_path):
    """Episodes cut from one rollout (same variant and seed) share its randomised look, so they
    must land on the same side of the split; an episode without a seed is its own scene."""
    from gr2jax.data.writer import DatasetWriter
    from gr2jax.tokenizer.data import load_frames

    cams = {"static": [8, 8]}
    looks = [("A", 3), ("A", 3), ("B", 3), (None, None), (None, None)]
    with DatasetWriter(
        tmp_path / "v", {"kind": "video", "cameras": cams, "control_rate_hz": 30}
    ) as w:
        for i, (variant, seed) in enumerate(looks):
            f = np.full((4, 8, 8, 3), i, np.uint8)
            w.add_episode(frames={"static": f}, caption=f"clip {i}", variant=variant, seed=seed)
    frames, scene = load_frames(str(tmp_path / "v"), max_frames=100)
    assert scene.tolist() == [0] * 8 + [1] * 4 + [2] * 4 + [3] * 4  # unseeded: one each
    train, held, _ = split_holdout(frames, 4, scene, every=2)  # scenes 1 and 3: episodes 2 and 4
    assert set(np.unique(held["static"])) <= {2, 4} and set(np.unique(train["static"])) == {0, 1, 3}


def test_evenly_picked_spans_each_view_first_to_last():
    from gr2jax.tokenizer.data import even_indices, evenly_picked

    assert even_indices(10, 4).tolist() == [0, 3, 6, 9]
    frames = {"a": np.arange(10)[:, None], "b": np.arange(5)[:, None]}
    picked = evenly_picked(frames, 3)
    assert picked["a"][:, 0].tolist() == [0, 4, 9] and picked["b"][:, 0].tolist() == [0, 2, 4]
    assert len(evenly_picked(frames, 8)["b"]) == 5  # never more than a view has


def test_held_out_scenes_sample_every_variant(tmp_path):
    """The video corpus cycles variants A-D rollout by rollout. Numbered in corpus order,
    every 4th scene (and every 20th) would be variant D alone; numbered variant by variant,
    the held-out scenes come from all four, in proportion."""
    from gr2jax.data.writer import DatasetWriter
    from gr2jax.tokenizer.data import load_frames

    with DatasetWriter(
        tmp_path / "v", {"kind": "video", "cameras": {"static": [4, 4]}, "control_rate_hz": 30}
    ) as w:
        for rid in range(32):
            f = np.full((2, 4, 4, 3), rid, np.uint8)  # a frame names its rollout
            w.add_episode(frames={"static": f}, caption="c", variant="ABCD"[rid % 4], seed=rid)
        w.add_episode(frames={"static": np.full((2, 4, 4, 3), 99, np.uint8)}, caption="import")
    frames, scene = load_frames(str(tmp_path / "v"), max_frames=1000)
    assert sorted(np.unique(scene).tolist()) == list(range(33))
    assert scene[-1] == 32  # an unseeded episode is numbered after every variant's scenes
    _, held, held_ids = split_holdout(frames, 16, scene, every=4)
    rollouts = np.unique(held["static"][:, 0, 0, 0])
    assert len(held_ids) == 8 and len(rollouts) == 8
    assert np.bincount(rollouts % 4, minlength=4).tolist() == [2, 2, 2, 2]
