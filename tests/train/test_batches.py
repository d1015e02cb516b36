import numpy as np
import pytest

from gr2jax.config import TransformerConfig
from gr2jax.model import GR2Config
from gr2jax.train.batches import BatchError, denormalize_actions, model_batch, normalize_actions

CFG = GR2Config(
    backbone=TransformerConfig(depth=1, width=16, heads=2),
    grid=2,
    codebook_size=8,
    history=3,
    chunk=2,
    text_dim=4,
)
STATS = {
    "robot_obs": {"mean": list(range(15)), "std": [2.0] * 15},
    "actions": {"mean": [0.1] * 7, "std": [0.5] * 7},
}


def _window(b=2):
    rng = np.random.default_rng(0)
    views = {v: rng.integers(0, 8, (b, 3, 2, 2)).astype(np.uint16) for v in ("static", "wrist")}
    return {
        "views": views,
        "future_views": views,
        "mask": np.ones((b, 3), bool),
        "future_mask": np.ones((b, 3), bool),
        "instruction": np.array([1, 0]),
        "robot_obs": rng.normal(size=(b, 3, 15)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (b, 3, 2, 7)).astype(np.float32),
        "action_mask": np.ones((b, 3, 2), bool),
    }


def test_model_batch_layout_and_normalisation():
    w = _window()
    text = np.eye(4, dtype=np.float32)[:3]
    batch = model_batch(w, CFG, text, stats=STATS, finetune=True)
    assert batch["codes"].shape == (2, 3, 2, 4)
    np.testing.assert_array_equal(batch["codes"][:, :, 1], w["views"]["wrist"].reshape(2, 3, 4))
    np.testing.assert_array_equal(batch["text"][0], text[1])
    np.testing.assert_allclose(
        batch["state"][..., :6], (w["robot_obs"][..., :6] - np.arange(6)) / 2.0, rtol=1e-6
    )
    # the gripper as a sign: of the last gripper action in robot_obs[14], and of the command
    np.testing.assert_array_equal(
        batch["state"][..., 6], np.where(w["robot_obs"][..., 14] > 0, 1, -1)
    )
    # closed forms of STATS (actions: mean 0.1, std 0.5), not the functions under test
    np.testing.assert_allclose(
        batch["actions"][..., :6], (w["actions"][..., :6] - 0.1) / 0.5, rtol=1e-6, atol=1e-6
    )
    np.testing.assert_array_equal(
        batch["actions"][..., 6], np.where(w["actions"][..., 6] > 0, 1, -1)
    )
    back = denormalize_actions(batch["actions"], STATS)
    np.testing.assert_allclose(back[..., :6], w["actions"][..., :6], atol=1e-6)
    np.testing.assert_allclose(
        normalize_actions(w["actions"], STATS)[..., :6], batch["actions"][..., :6]
    )


def test_mismatches_are_named():
    w = _window()
    text = np.zeros((3, 4), np.float32)
    bad = dict(w, views={"static": w["views"]["static"]})
    with pytest.raises(BatchError, match=r"lacks view\(s\) \['wrist'\]"):
        model_batch(bad, CFG, text)
    big = {v: np.zeros((2, 3, 4, 4), np.uint16) for v in ("static", "wrist")}
    with pytest.raises(BatchError, match="GR2Config.grid=2"):
        model_batch(dict(w, views=big), CFG, text)
    with pytest.raises(BatchError, match=r"\[num_instructions, 4\]"):
        model_batch(w, CFG, np.zeros((3, 5), np.float32))
    with pytest.raises(BatchError, match="expected 15"):
        model_batch(
            dict(w, robot_obs=np.zeros((2, 3, 9), np.float32)),
            CFG,
            text,
            stats=STATS,
            finetune=True,
        )
    with pytest.raises(BatchError, match="statistics"):
        model_batch(w, CFG, text, finetune=True)


def test_state_of_a_roll_across_pi_is_continuous_and_the_eval_twin_agrees():
    import jax.numpy as jnp

    from gr2jax.eval.policies import policy_state
    from gr2jax.train.batches import normalize_state

    stats = {"mean": [0.0] * 3 + [3.13, 0.0, 1.5] + [0.0] * 9, "std": [0.05] * 15}
    obs = np.zeros((3, 15), np.float32)
    obs[:, 3] = [3.13, -3.13, 3.10]  # 0.023 rad and 0.03 rad from the mean, across +-pi
    obs[:, 14] = [1, -1, 1]
    wrapped = {"robot_obs": {**stats, "wrapped": [3, 4, 5]}}
    state = normalize_state(obs, wrapped)
    np.testing.assert_allclose(state[:, 3], [0.0, 0.4637, -0.6], atol=1e-3)
    np.testing.assert_array_equal(state[:, 6], [1, -1, 1])
    # The evaluation's JAX twin gives the same state, with and without the wrapped dims.
    for s in (wrapped, {"robot_obs": stats}):
        twin = policy_state(jnp.asarray(obs), {k: np.asarray(v) for k, v in s["robot_obs"].items()})
        np.testing.assert_allclose(np.asarray(twin), normalize_state(obs, s), atol=1e-5)
    # Stats written before the wrapped dims existed keep the plain z-score (old checkpoints).
    assert normalize_state(obs, {"robot_obs": stats})[1, 3] == pytest.approx(-125.2, abs=0.1)
