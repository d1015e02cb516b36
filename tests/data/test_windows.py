"""Window sampling: shapes, determinism, the future-frame offset, masking at episode ends."""

import numpy as np
import pytest

from gr2jax.data.store import DatasetError, open_dataset
from gr2jax.data.windows import WindowConfig, WindowSampler, dataset_episodes

CFG = WindowConfig(history=4, delta_t=3, chunk=5)


def _host_episodes(episodes):
    return [
        {
            "views": ep["frames"],
            "robot_obs": ep["robot_obs"],
            "actions": ep["actions"],
            "instruction_index": i,
        }
        for i, ep in enumerate(episodes)
    ]


def test_shapes_and_dtypes(written):
    ds = open_dataset(written)
    s = WindowSampler(dataset_episodes(ds), CFG, 6, seed=0, lengths=ds.episode_lengths)
    b = s.sample(0)
    B, T, k = 6, CFG.history, CFG.chunk
    assert b["views"]["static"].shape == (B, T, 12, 10, 3)
    assert b["views"]["gripper"].shape == (B, T, 6, 6, 3)
    assert b["future_views"]["static"].shape == (B, T, 12, 10, 3)
    assert b["views"]["static"].dtype == np.uint8
    assert b["robot_obs"].shape == (B, T, 15) and b["robot_obs"].dtype == np.float32
    assert b["actions"].shape == (B, T, k, 7) and b["actions"].dtype == np.float32
    assert b["mask"].shape == b["future_mask"].shape == (B, T) and b["mask"].dtype == bool
    assert b["action_mask"].shape == (B, T, k)
    assert b["instruction"].shape == b["episode"].shape == b["start"].shape == (B,)
    recs = [ds.record(int(e)) for e in b["episode"]]
    np.testing.assert_array_equal(b["instruction"], [r["instruction_index"] for r in recs])


def test_deterministic_given_seed(episodes):
    eps = _host_episodes(episodes)
    a = WindowSampler(eps, CFG, 8, seed=3)
    b = WindowSampler(eps, CFG, 8, seed=3)
    c = WindowSampler(eps, CFG, 8, seed=4)
    late = b.sample(5)  # batch n does not depend on what was drawn before
    for n, batch in zip(range(6), a.batches(), strict=False):
        other = late if n == 5 else b.sample(n)
        np.testing.assert_array_equal(batch["views"]["static"], other["views"]["static"])
        np.testing.assert_array_equal(batch["actions"], other["actions"])
    draws = [np.stack(a.draw(n)) for n in range(4)]
    assert any((np.stack(c.draw(n)) != d).any() for n, d in enumerate(draws))


@pytest.mark.parametrize("align", ["right", "left"])
def test_future_offset_and_no_boundary_crossing(episodes, align):
    eps = _host_episodes(episodes)
    cfg = WindowConfig(history=4, delta_t=3, chunk=5, align=align)
    s = WindowSampler(eps, cfg, 64, seed=0)
    for n in range(5):
        b = s.sample(n)
        for i in range(64):
            e, start = int(b["episode"][i]), int(b["start"][i])
            length = len(episodes[e]["actions"])
            t = start + np.arange(cfg.history)
            inside = (t >= 0) & (t < length)
            for view in ("static", "gripper"):
                obs, fut = b["views"][view][i], b["future_views"][view][i]
                # Channel 0 holds each frame's own step index, channel 1 its episode.
                np.testing.assert_array_equal(obs[:, 0, 0, 0], np.clip(t, 0, length - 1))
                np.testing.assert_array_equal(
                    fut[:, 0, 0, 0], np.clip(t + cfg.delta_t, 0, length - 1)
                )
                assert (obs[..., 1] == e).all() and (fut[..., 1] == e).all()
            np.testing.assert_array_equal(b["mask"][i], inside)
            np.testing.assert_array_equal(b["future_mask"][i], inside & (t + cfg.delta_t < length))
            np.testing.assert_array_equal(
                b["robot_obs"][i], episodes[e]["robot_obs"][np.clip(t, 0, length - 1)]
            )
            if align == "right":  # the newest step is always real
                assert b["mask"][i, -1]
            else:
                assert b["mask"][i, 0]


def test_end_of_episode_masking(episode_factory):
    rng = np.random.default_rng(0)
    short = episode_factory(rng, 3, 0)  # shorter than the history
    eps = _host_episodes([short])
    cfg = WindowConfig(history=5, delta_t=2, chunk=4, align="left", full_history=True)
    b = WindowSampler(eps, cfg, 2, seed=0).sample(0)
    assert (b["start"] == 0).all()
    np.testing.assert_array_equal(b["mask"][0], [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(b["future_mask"][0], [1, 0, 0, 0, 0])
    # Padding repeats the last step.
    np.testing.assert_array_equal(b["views"]["static"][0, :, 0, 0, 0], [0, 1, 2, 2, 2])
    np.testing.assert_array_equal(b["future_views"]["static"][0, :, 0, 0, 0], [2, 2, 2, 2, 2])
    t_plus_j = np.arange(5)[:, None] + np.arange(4)
    np.testing.assert_array_equal(b["action_mask"][0], t_plus_j < 3)
    np.testing.assert_array_equal(b["actions"][0], short["actions"][np.minimum(t_plus_j, 2)])


def test_right_aligned_short_episode(episode_factory):
    short = episode_factory(np.random.default_rng(0), 3, 0)
    cfg = WindowConfig(history=5, delta_t=2, chunk=4, align="right", full_history=True)
    b = WindowSampler(_host_episodes([short]), cfg, 2, seed=0).sample(0)
    assert (b["start"] == -2).all()  # steps -2, -1 are padding, the newest is step 2
    np.testing.assert_array_equal(b["mask"][0], [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(b["views"]["static"][0, :, 0, 0, 0], [0, 0, 0, 1, 2])
    np.testing.assert_array_equal(b["future_views"]["static"][0, :, 0, 0, 0], [0, 1, 2, 2, 2])
    np.testing.assert_array_equal(b["future_mask"][0], [0, 0, 1, 0, 0])
    t_plus_j = np.arange(-2, 3)[:, None] + np.arange(4)
    real = np.array([0, 0, 1, 1, 1], bool)[:, None]  # padded steps predict no actions at all
    np.testing.assert_array_equal(b["action_mask"][0], real & (t_plus_j < 3))
    np.testing.assert_array_equal(b["actions"][0], short["actions"][np.clip(t_plus_j, 0, 2)])


def _expected_starts(length, h, align, full):
    if align == "left":
        return range(max(length - h, 0) + 1) if full else range(length)
    if full:
        return range(length - h + 1) if length >= h else [length - h]
    return range(1 - h, length - h + 1)  # newest step 0 .. L-1


@pytest.mark.parametrize("align", ["right", "left"])
@pytest.mark.parametrize("full", [True, False])
def test_window_starts_cover_each_episode(episodes, episode_factory, align, full):
    eps = _host_episodes(episodes) + _host_episodes([episode_factory(np.random.default_rng(1), 2)])
    lengths = [len(e["actions"]) for e in eps]
    h = 4
    cfg = WindowConfig(history=h, delta_t=1, chunk=2, align=align, full_history=full)
    s = WindowSampler(eps, cfg, 512, seed=1)
    seen = {(int(e), int(st)) for n in range(4) for e, st in zip(*s.draw(n), strict=True)}
    want = {(e, st) for e, n in enumerate(lengths) for st in _expected_starts(n, h, align, full)}
    assert seen == want  # every valid window is drawn, nothing else
    assert s.num_windows == len(want)


def test_token_views(written):
    ds = open_dataset(written)
    codes = [
        {"static": np.full((n, 3, 2), 1000 + i, np.uint16)}
        for i, n in enumerate(ds.episode_lengths)
    ]
    s = WindowSampler(dataset_episodes(ds, views=codes), CFG, 4, seed=0, lengths=ds.episode_lengths)
    b = s.sample(0)
    assert set(b["views"]) == {"static"}
    assert b["views"]["static"].shape == (4, CFG.history, 3, 2)
    assert b["views"]["static"].dtype == np.uint16
    np.testing.assert_array_equal(b["views"]["static"][:, 0, 0, 0], 1000 + b["episode"])
    bad = [dict(c) for c in codes]
    bad[1] = {"static": np.zeros((2, 3, 2), np.uint16)}
    with pytest.raises(DatasetError, match="2 steps"):
        [dataset_episodes(ds, views=bad)[i] for i in range(len(ds))]


def test_bad_config():
    with pytest.raises(ValueError, match="history"):
        WindowConfig(history=0)
