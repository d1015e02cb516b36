"""The tiny GR-2 and synthetic training windows that the loop and device tests share."""

import numpy as np

from gr2jax.config import TransformerConfig
from gr2jax.model import GR2Config

CFG = GR2Config(
    backbone=TransformerConfig(depth=1, width=16, heads=2),
    grid=2,
    codebook_size=8,
    history=2,
    chunk=2,
    latent_dim=2,
    cvae_width=8,
    cvae_depth=1,
    cvae_heads=2,
    text_dim=4,
)


def window_batch(seed: int, b: int = 4, *, padded: bool = False) -> dict:
    """A batch of b full windows drawn from `seed` (gripper open in state and actions).

    padded: the second half of the batch (device 1's shard on 2 devices) are right-aligned
    windows whose first step is padding, and the last sample's last action chunk is cut short,
    so the shards hold different numbers of real targets."""
    rng = np.random.default_rng(seed)
    t, v, n, k = CFG.history, len(CFG.views), CFG.codes_per_view, CFG.chunk
    codes = rng.integers(0, CFG.codebook_size, (b, t, v, n)).astype(np.int32)
    step_mask = np.ones((b, t), bool)
    action_mask = np.ones((b, t, k), bool)
    if padded:
        step_mask[b // 2 :, 0] = False
        action_mask[-1, -1, 1:] = False
    open_gripper = np.ones((b, t, 1))
    return {
        "text": rng.normal(size=(b, CFG.text_dim)).astype(np.float32),
        "codes": codes,
        "step_mask": step_mask,
        "target_codes": (codes + 1) % CFG.codebook_size,
        "target_mask": np.ones((b, t), bool),
        "state": np.concatenate([rng.normal(size=(b, t, 6)), open_gripper], -1).astype(np.float32),
        "actions": np.concatenate(
            [rng.normal(size=(b, t, k, 6)), np.ones((b, t, k, 1))], -1
        ).astype(np.float32),
        "action_mask": action_mask,
    }
