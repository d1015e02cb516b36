"""The open-loop check (gr2jax/eval/open_loop.py, experiments/open_loop.py): replay through a
policy's observe / predict / imagine, metrics against hand-computed ones, the CLI end to end."""

import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from gr2jax.eval import open_loop as ol
from gr2jax.rollout.policy import Policy

REPO = Path(__file__).resolve().parents[2]


class FakeDataset:
    """Two episodes (lengths 5 and 3) of 8 x 8 frames, 15-dim state, 7-dim actions."""

    path = Path("fake")
    meta = {"action_layout": ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"]}

    def __init__(self):
        rng = np.random.default_rng(0)
        self.eps = [
            {
                "length": n,
                "frames": {"static": rng.integers(0, 256, (n, 8, 8, 3), np.uint8)},
                "robot_obs": rng.normal(size=(n, 15)).astype(np.float32),
                "actions": rng.normal(size=(n, 7)).astype(np.float32),
                "instruction": f"task {n}",
            }
            for n in (5, 3)
        ]

    def episode(self, i):
        return self.eps[i]


def echo_policy():
    """Predicts robot_obs[:7] as the first action and imagines the frame it last saw."""

    def observe(params, carry, env_state, obs, task_id, emb):
        return {"obs": obs.robot_obs, "frame": obs.rgb["static"]}

    def predict(params, carry, emb):
        return jnp.repeat(carry["obs"][:, None, :7], 2, axis=1)

    def imagine(params, carry, emb, index):
        return {"static": carry["frame"][index]}

    def init(key, w):
        return {"obs": jnp.zeros((w, 15)), "frame": jnp.zeros((w, 8, 8, 3), jnp.uint8)}

    return Policy(
        init=init, reset=None, act=None, chunk=2, needs_images=True, imagine=imagine,
        name="echo", observe=observe, predict=predict,
    )  # fmt: skip


def test_replay_feeds_each_recorded_step_and_scores_it():
    data = FakeDataset()
    batch = ol.episode_batch(data, [0, 1], max_steps=10)
    assert batch["robot_obs"].shape == (2, 5, 15) and batch["mask"].sum() == 8
    got = ol.replay(echo_policy(), None, batch, jnp.zeros((2, 4)))
    np.testing.assert_allclose(got["predicted"], batch["robot_obs"][..., :7], rtol=1e-6)
    # Imagined next frame = this frame: PSNR against the recorded next frame, by hand.
    f = batch["frames"]["static"].astype(np.float64)
    mse = ((f[:, :-1] - f[:, 1:]) ** 2).mean(axis=(-3, -2, -1))
    real = batch["mask"][:, 1:]  # pairs of recorded frames (not padding)
    want = 10 * np.log10(255**2 / mse[real])
    np.testing.assert_allclose(got["psnr"][:, :-1, 0][real], want, rtol=1e-4)
    assert np.isnan(got["psnr"][:, -1]).all()
    m = ol.action_metrics(
        got["predicted"], batch["actions"], batch["mask"], data.meta["action_layout"]
    )
    live = batch["mask"]
    p, r = batch["robot_obs"][..., :7][live], batch["actions"][live]
    assert m["steps"] == 8
    assert m["dx"]["mae"] == pytest.approx(np.abs(p[:, 0] - r[:, 0]).mean(), rel=1e-5)
    assert m["rz"]["corr"] == pytest.approx(np.corrcoef(p[:, 5], r[:, 5])[0, 1], rel=1e-5)
    assert m["gripper_agreement"] == pytest.approx(((p[:, 6] > 0) == (r[:, 6] > 0)).mean())


def test_pngs_are_written(tmp_path):
    data = FakeDataset()
    batch = ol.episode_batch(data, [0, 1], max_steps=10)
    got = ol.replay(echo_policy(), None, batch, jnp.zeros((2, 4)))
    names = data.meta["action_layout"]
    for path in (
        ol.actions_png(
            got["predicted"], batch["actions"], batch["mask"], names, tmp_path / "a.png"
        ),
        ol.frames_png(batch, got, tmp_path / "f.png", shown=3),
    ):
        assert Path(path).read_bytes()[:4] == b"\x89PNG"


def test_an_episode_without_frames_is_one_clear_error():
    data = FakeDataset()
    data.eps[1]["frames"] = None
    with pytest.raises(ValueError, match="episode 1 stores no frames"):
        ol.episode_batch(data, [0, 1], 10)


@pytest.mark.slow
def test_the_shipped_policy_on_generated_demonstrations(tmp_path):
    """make_data's demonstrations of D, replayed through the shipped policy (~2 min)."""
    env = {"XLA_FLAGS": "--xla_backend_optimization_level=1", "PATH": "/usr/bin:/bin"}
    py = sys.executable
    subprocess.run(
        [py, "experiments/make_data.py", f"out={tmp_path}", "what=demos", "variants=[D]",
         "demos.singles_per_variant=2", "demos.chains_per_variant=0", "progress=false"],
        cwd=REPO, check=True, env=env, capture_output=True,
    )  # fmt: skip
    out = tmp_path / "ol"
    done = subprocess.run(
        [py, "experiments/open_loop.py", f"data={tmp_path / 'demos_default'}", "episodes=2",
         "max_steps=30", f"out={out}", "record=false"],
        cwd=REPO, env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    m = json.loads((out / "open_loop.json").read_text())["metrics"]
    assert m["steps"] > 20 and m["gripper_agreement"] > 0.8  # the policy was trained on D
    assert m["dx"]["corr"] > 0.5 and min(m["next_frame_psnr"].values()) > 18
    bad = subprocess.run(
        [py, "experiments/open_loop.py", f"data={tmp_path / 'nothing'}"],
        cwd=REPO, env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert bad.returncode == 2 and "nothing" in bad.stderr
