"""From sampled windows (gr2jax.data.windows) to the model's batch (gr2jax.model.gr2).

Window batch -> model batch:
    codes        stack views[v] for v in cfg.views  -> [B, T, V, N]
    target_codes stack future_views likewise         -> [B, T, V, N]
    step_mask = mask, target_mask = future_mask
    text         text_table[instruction]             -> [B, 384]
    state        z-scored robot_obs[..., :6] (TCP xyz + euler) ++ robot_obs[..., 14] (gripper)
    actions      z-scored arm actions[..., :6] ++ gripper (+1 / -1), action_mask

The statistics are the dataset's (meta.json "stats"), saved with every checkpoint so a policy
de-normalises with exactly what it was trained on.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from gr2jax.data.stats import wrapped_deviation
from gr2jax.errors import InputError
from gr2jax.model.config import GR2Config

ARM = slice(0, 6)
GRIPPER_OBS = 14  # robot_obs[14]: last gripper action (-1 close, +1 open)


class BatchError(InputError):
    """The data does not fit the model config (views, grid, state size)."""


def _stats(stats: Mapping, name: str) -> tuple[np.ndarray, np.ndarray]:
    if name not in stats:
        raise BatchError(f"normalisation statistics for {name!r} missing; have {sorted(stats)}")
    mean = np.asarray(stats[name]["mean"], np.float32)[ARM]
    std = np.maximum(np.asarray(stats[name]["std"], np.float32)[ARM], 1e-2)
    return mean, std


def stack_views(views: Mapping[str, np.ndarray], cfg: GR2Config) -> np.ndarray:
    """{view: [B, T, h, w]} -> [B, T, V, N] in cfg.views order, checking names and grid."""
    missing = [v for v in cfg.views if v not in views]
    if missing:
        raise BatchError(
            f"data lacks view(s) {missing}; the model expects {list(cfg.views)}, "
            f"the data has {sorted(views)}"
        )
    arrays = []
    for v in cfg.views:
        a = np.asarray(views[v])
        if a.shape[-2:] != (cfg.grid, cfg.grid):
            raise BatchError(
                f"view {v!r} has {a.shape[-2:]} codes per frame; the model expects "
                f"{(cfg.grid, cfg.grid)} (GR2Config.grid={cfg.grid})"
            )
        arrays.append(a.reshape(*a.shape[:2], cfg.codes_per_view))
    return np.stack(arrays, axis=2).astype(np.int32)


def model_batch(
    window: Mapping,
    cfg: GR2Config,
    text_table: np.ndarray,
    *,
    stats: Mapping | None = None,
    finetune: bool = False,
) -> dict:
    """A model batch (numpy) from one sampled window batch."""
    if text_table.ndim != 2 or text_table.shape[1] != cfg.text_dim:
        raise BatchError(
            f"text embeddings must be [num_instructions, {cfg.text_dim}], got {text_table.shape}"
        )
    instruction = np.asarray(window["instruction"])
    if (instruction < 0).any() or (instruction >= len(text_table)).any():
        raise BatchError(f"instruction index out of range [0, {len(text_table)}): {instruction}")
    batch = {
        "text": text_table[instruction].astype(np.float32),
        "codes": stack_views(window["views"], cfg),
        "step_mask": np.asarray(window["mask"], bool),
        "target_codes": stack_views(window["future_views"], cfg),
        "target_mask": np.asarray(window["future_mask"], bool),
    }
    if finetune:
        if stats is None:
            raise BatchError("fine-tuning needs the dataset's normalisation statistics")
        robot_obs = np.asarray(window["robot_obs"], np.float32)
        if robot_obs.shape[-1] != 15:
            raise BatchError(
                f"robot_obs has {robot_obs.shape[-1]} values per step, expected 15 (CALVIN layout)"
            )
        batch["state"] = normalize_state(robot_obs, stats)
        actions = np.asarray(window["actions"], np.float32)
        if actions.shape[-1] != cfg.arm_dim + 1 or actions.shape[-2] != cfg.chunk:
            raise BatchError(
                f"actions are [..., {actions.shape[-2]}, {actions.shape[-1]}], the model "
                f"expects chunks of [{cfg.chunk}, {cfg.arm_dim + 1}]"
            )
        batch["actions"] = normalize_actions(actions, stats)
        batch["action_mask"] = np.asarray(window["action_mask"], bool)
    return batch


def normalize_state(robot_obs: np.ndarray, stats: Mapping) -> np.ndarray:
    """robot_obs [..., 15] -> state [..., 7]: z-scored TCP pose + gripper sign. The euler
    angles the stats mark as wrapped deviate from their circular mean modulo 2 pi, so a roll
    near +-pi does not jump by 2 pi / std when it changes sign."""
    mean, std = _stats(stats, "robot_obs")
    wrapped = stats["robot_obs"].get("wrapped", ())
    pose = wrapped_deviation(robot_obs[..., ARM], mean, wrapped) / std
    grip = np.where(robot_obs[..., GRIPPER_OBS : GRIPPER_OBS + 1] > 0, 1.0, -1.0)
    return np.concatenate([pose, grip], -1).astype(np.float32)


def normalize_actions(actions: np.ndarray, stats: Mapping) -> np.ndarray:
    mean, std = _stats(stats, "actions")
    arm = (actions[..., ARM] - mean) / std
    grip = np.where(actions[..., 6:7] > 0, 1.0, -1.0)
    return np.concatenate([arm, grip], -1).astype(np.float32)


def denormalize_actions(actions, stats: Mapping):
    """Model output [..., 7] -> relative actions in the env's convention, arm clipped to [-1, 1]."""
    mean, std = _stats(stats, "actions")
    arm = np.clip(np.asarray(actions)[..., ARM] * std + mean, -1.0, 1.0)
    return np.concatenate([arm, np.asarray(actions)[..., 6:7]], -1).astype(np.float32)
