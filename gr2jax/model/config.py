"""GR2Config and the tiny / XS / S / B / L / XL presets (XS: the shipped policy's size).

Widths and depths of GR-2 are not published; GPT-2-like shapes fit its trainable counts of
30M / 95M / 312M / 719M (the GR-2 paper, Cheang et al. 2024). Depths below were picked so that the
whole fine-tuning model (backbone + embeddings + video head + cVAE action head + state encoder)
lands within 5% of those counts; `tests/model/test_presets.py` counts them.
"""

from __future__ import annotations

import dataclasses

from gr2jax.config import ConfigError, TransformerConfig, register_preset


@dataclasses.dataclass(frozen=True)
class GR2Config:
    backbone: TransformerConfig = TransformerConfig()
    views: tuple[str, ...] = ("static", "wrist")
    grid: int = 8  # image codes per side per view: N = grid * grid codes per view
    # Codes per image token along each side: each transformer token embeds (and its frame query
    # predicts) a code_patch x code_patch block of codes, so a finer tokenizer (grid 16) costs
    # the transformer no more tokens than grid 8 (code_patch 2). 1: one token per code.
    code_patch: int = 1
    codebook_size: int = 1000  # FSQ [8, 5, 5, 5]
    # One code embedding table and video head per view, for per-view tokenizers (their code k
    # means different things in each view); shared tokenizers share one of each.
    per_view_codes: bool = False
    history: int = 10  # T: timesteps in the context window (GR-1 uses 10)
    text_dim: int = 384  # MiniLM-L6 sentence embedding
    arm_dim: int = 6  # state: TCP xyz + euler; action: relative xyz + euler
    chunk: int = 5  # k actions predicted per step (GR-MG)
    latent_dim: int = 32
    cvae_width: int = 128
    cvae_depth: int = 4  # blocks in each of the cVAE encoder and decoder
    cvae_heads: int = 8
    kl_weight: float = 1.0
    gripper_weight: float = 0.01
    # The step's state as a decoder token of the action head too (ACT's decoder sees the joint
    # state; GR-1 / GR-MG route it through the backbone only). Off: the reference layout.
    state_in_action_head: bool = False
    video_weight: float = 0.1  # per view, in fine-tuning (pre-training weighs video 1.0)

    def __post_init__(self):
        if not self.views:
            raise ConfigError("GR2Config.views must name at least one camera view")
        for name in (
            "grid",
            "code_patch",
            "codebook_size",
            "history",
            "chunk",
            "latent_dim",
            "cvae_width",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"GR2Config.{name} must be positive, got {getattr(self, name)}")
        if self.cvae_width % self.cvae_heads:
            raise ConfigError(
                f"GR2Config.cvae_width={self.cvae_width} is not divisible by "
                f"cvae_heads={self.cvae_heads}"
            )
        if self.grid % self.code_patch:
            raise ConfigError(
                f"GR2Config.grid={self.grid} is not divisible by code_patch={self.code_patch}: "
                f"each image token covers a code_patch x code_patch block of the code grid"
            )

    @property
    def codes_per_view(self) -> int:
        """N: codes per frame of one view, as the data holds them (row-major grid x grid)."""
        return self.grid * self.grid

    @property
    def token_grid(self) -> int:
        """Image tokens per side per view in the transformer's sequence."""
        return self.grid // self.code_patch

    @property
    def tokens_per_view(self) -> int:
        """Image tokens per view in the transformer's sequence (each code_patch^2 codes)."""
        return self.token_grid * self.token_grid

    @property
    def width(self) -> int:
        return self.backbone.width


_SHAPES = {  # name: (depth, width, heads, cvae_width, cvae_depth, cvae_heads)
    "tiny": (4, 100, 4, 64, 2, 4),
    # The shipped policy's size: <= 20 MB in bf16 on the 16x16 store (about 9.5M parameters with
    # code_patch=2 and the state in the action head), so it travels to a GPU with every call.
    "XS": (7, 256, 4, 128, 4, 8),
    "S": (8, 512, 8, 128, 4, 8),
    "B": (13, 768, 12, 128, 4, 8),
    "L": (24, 1024, 16, 128, 4, 8),
    "XL": (36, 1280, 20, 128, 4, 8),
}
# Approximate trainable parameter targets the presets must hit within 5%.
PRESET_TARGETS = {"tiny": 1e6, "XS": 8e6, "S": 30e6, "B": 95e6, "L": 312e6, "XL": 719e6}

for _name, (_d, _w, _h, _cw, _cd, _ch) in _SHAPES.items():
    register_preset(
        "gr2",
        _name,
        GR2Config(
            backbone=TransformerConfig(depth=_d, width=_w, heads=_h),
            cvae_width=_cw,
            cvae_depth=_cd,
            cvae_heads=_ch,
            history=4 if _name == "tiny" else 10,
        ),
    )
