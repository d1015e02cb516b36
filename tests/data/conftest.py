"""Shared helpers for the data tests: small synthetic demonstration episodes."""

import numpy as np
import pytest

CAMERAS = {"static": [12, 10], "gripper": [6, 6]}
TEMPLATE = {"kind": "demonstrations", "cameras": CAMERAS, "control_rate_hz": 30}


def make_episode(rng: np.random.Generator, length: int, i: int = 0) -> dict:
    """A demonstration whose frames encode (step index, episode index) in channels 0 and 1."""
    frames = {}
    for cam, (h, w) in CAMERAS.items():
        f = np.zeros((length, h, w, 3), np.uint8)
        f[..., 0] = np.arange(length, dtype=np.uint8)[:, None, None]
        f[..., 1] = i
        f[..., 2] = rng.integers(0, 256, (length, h, w), dtype=np.uint8)
        frames[cam] = f
    return {
        "frames": frames,
        "robot_obs": rng.normal(size=(length, 15)).astype(np.float32),
        "scene_obs": rng.normal(size=(length, 24)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(length, 7)).astype(np.float32),
        "instruction": f"instruction {i % 3}",
        "task": ("open_drawer", "close_drawer")[i % 2],
        "success": bool(i % 2 == 0),
        "variant": "ABCD"[i % 4],
        "seed": 100 + i,
    }


@pytest.fixture
def episodes():
    rng = np.random.default_rng(0)
    return [make_episode(rng, length, i) for i, length in enumerate((9, 14, 5, 20))]


@pytest.fixture
def template():
    return dict(TEMPLATE)


@pytest.fixture
def episode_factory():
    return make_episode


@pytest.fixture
def written(tmp_path, episodes, template):
    """A finalized demonstrations dataset of the `episodes` fixture; returns its path."""
    from gr2jax.data.writer import DatasetWriter

    path = tmp_path / "demos"
    with DatasetWriter(path, template) as w:
        for ep in episodes:
            w.add_episode(**ep)
    return path
