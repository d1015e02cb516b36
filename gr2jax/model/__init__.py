"""GR-2: token layout and masks, the transformer, video head and cVAE action head."""

from gr2jax.model.config import PRESET_TARGETS, GR2Config
from gr2jax.model.gr2 import (
    count_params,
    finetune_loss,
    forward,
    init_params,
    make_layout,
    predict_actions,
    predict_frames,
    pretrain_loss,
    transfer_pretrained,
)
from gr2jax.model.layout import Layout, render_mask

__all__ = [
    "PRESET_TARGETS",
    "GR2Config",
    "Layout",
    "count_params",
    "finetune_loss",
    "forward",
    "init_params",
    "make_layout",
    "predict_actions",
    "predict_frames",
    "pretrain_loss",
    "render_mask",
    "transfer_pretrained",
]
