"""Frozen configs of the image tokenizer (model) and of its training run, with presets.

    cfg = get_preset("tokenizer_train", "default")
    cfg = apply_overrides(cfg, ["data=corpus/", "model.quantizer=vq", "steps=5000"])

`TokenizerConfig` fixes everything that shapes the parameters (a checkpoint is only compatible
with an equal one); `TokenizerTrainConfig` adds what can change between runs on the same weights.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from gr2jax import optim
from gr2jax.config import ConfigError, check_at_least, check_choices, register_preset

SHARED = "shared"  # parameter group name when all views share one tokenizer


@dataclasses.dataclass(frozen=True)
class TokenizerConfig:
    """Conv autoencoder + quantiser. Frames [H, W, 3] -> codes [H/downsample, W/downsample]."""

    channels: int = 64  # base width; level i has channels * channel_mult[i]
    channel_mult: tuple[int, ...] = (1, 2, 2, 4)  # one entry per resolution, fine to coarse
    downsample: int = 8  # must equal 2 ** (len(channel_mult) - 1)
    num_res_blocks: int = 2  # residual blocks per resolution
    # The encoder's own count (0: num_res_blocks). The data engine runs only the encoder, on
    # every live frame, and there it is half of a world-step's device time (~24.5 of ~49 us
    # on an H200, profile_datagen_h200_2048_codes.json); one block instead of two halves it,
    # the decoder (training, video predictions) unchanged.
    encoder_res_blocks: int = 0
    groups: int = 32  # GroupNorm groups
    quantizer: Literal["fsq", "vq"] = "fsq"
    fsq_levels: tuple[int, ...] = (8, 5, 5, 5)  # prod = codebook size (1000)
    vq_codebook_size: int = 1024
    vq_dim: int = 32  # low-dim, l2-normalised codes (ViT-VQGAN) keep usage high
    vq_decay: float = 0.99  # EMA decay of codebook statistics
    vq_commitment: float = 0.25  # beta in beta * ||z - sg(q)||^2
    vq_dead_threshold: float = 0.01  # EMA assignments per step below which a code restarts
    views: tuple[str, ...] = ()  # camera names; () = fill from the dataset at training time
    shared_views: bool = True  # one tokenizer for all views, else one per view
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"  # compute; params stay fp32

    def __post_init__(self):
        check_choices(self)  # dtype / quantizer set by `dataclasses.replace` (load_tokenizer)
        if self.encoder_res_blocks < 0:
            raise ConfigError(
                f"TokenizerConfig.encoder_res_blocks must be >= 0 (0: num_res_blocks), got "
                f"{self.encoder_res_blocks}"
            )
        for name in ("channels", "downsample", "num_res_blocks", "groups", "vq_dim"):
            if getattr(self, name) <= 0:
                raise ConfigError(
                    f"TokenizerConfig.{name} must be positive, got {getattr(self, name)}"
                )
        if not self.channel_mult or min(self.channel_mult) <= 0:
            raise ConfigError(
                f"TokenizerConfig.channel_mult must be positive ints, got {self.channel_mult}"
            )
        levels = round(math.log2(self.downsample))
        if 2**levels != self.downsample:
            raise ConfigError(
                f"TokenizerConfig.downsample must be a power of 2, got {self.downsample}"
            )
        if len(self.channel_mult) != levels + 1:
            raise ConfigError(
                f"TokenizerConfig.channel_mult has {len(self.channel_mult)} entries but "
                f"downsample={self.downsample} needs {levels + 1} (one per resolution)"
            )
        for m in self.channel_mult:
            if (self.channels * m) % self.groups:
                raise ConfigError(
                    f"TokenizerConfig: width channels*mult = {self.channels * m} is not divisible "
                    f"by groups={self.groups}"
                )
        if self.quantizer == "fsq":
            if not self.fsq_levels or min(self.fsq_levels) < 2:
                raise ConfigError(
                    f"TokenizerConfig.fsq_levels must be ints >= 2, got {self.fsq_levels}"
                )
        if not 2 <= self.codebook_size <= 65536:
            raise ConfigError(
                f"TokenizerConfig: codebook size {self.codebook_size} must be in [2, 65536] "
                "(codes are stored as uint16)"
            )
        if not 0.0 < self.vq_decay < 1.0:
            raise ConfigError(f"TokenizerConfig.vq_decay must be in (0, 1), got {self.vq_decay}")
        if len(set(self.views)) != len(self.views):
            raise ConfigError(f"TokenizerConfig.views has duplicates: {self.views}")

    @property
    def codebook_size(self) -> int:
        return math.prod(self.fsq_levels) if self.quantizer == "fsq" else self.vq_codebook_size

    @property
    def code_dim(self) -> int:
        """Channels of the latent the quantiser sees."""
        return len(self.fsq_levels) if self.quantizer == "fsq" else self.vq_dim

    def groups_of_views(self) -> dict[str, str]:
        """view -> parameter group ("shared" or the view's own name)."""
        return {v: (SHARED if self.shared_views else v) for v in self.views}

    def param_groups(self) -> tuple[str, ...]:
        return (SHARED,) if self.shared_views else self.views


@dataclasses.dataclass(frozen=True)
class TokenizerTrainConfig:
    """One training run: data, optimisation, losses, checkpoints and the report."""

    model: TokenizerConfig = TokenizerConfig()
    data: str = ""  # episode-store dir, a .npz of uint8 frames, or "synthetic:N"
    run_dir: str = "runs/tokenizer"
    max_frames: int = 20000  # per view, loaded into host memory
    # Every k-th frame of each episode; 0 = the smallest k whose frames of all episodes fit in
    # max_frames (neighbours are near-duplicates, and a tokenizer must see every scene).
    frame_stride: int = 0
    holdout_frames: int = 256  # per view, picked evenly from the held-out scenes (rollouts)
    holdout_every: int = 20  # every k-th scene is held out (the last one if fewer)
    batch_size: int = 32  # frames per view per step
    # Augmentation of each training batch (augment.py): against memorising the training scenes.
    augment_shift: int = 0  # largest random translation, pixels (edges reflected)
    augment_flip: bool = False  # mirror half the frames left to right
    augment_colour: float = 0.0  # per-channel gains in [1 - x, 1 + x]
    eval_every: int = 1000  # held-out PSNR / SSIM / usage logged every k steps (0: report only)
    steps: int = 20000
    lr: float = 2e-4
    warmup_steps: int = 500
    weight_decay: float = 1e-4
    b1: float = 0.9
    b2: float = 0.99
    max_grad_norm: float = 1.0
    l1_weight: float = 1.0
    l2_weight: float = 1.0
    adv_weight: float = 0.0  # 0 disables the adversarial term
    adv_start: int = 5000  # step from which the discriminator trains and the term is on
    disc_channels: int = 64
    disc_layers: int = 3  # stride-2 convs of the patch discriminator
    disc_lr: float = 2e-4
    lecam_weight: float = 1e-3
    lecam_decay: float = 0.999
    seed: int = 0
    log_every: int = 50
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    eval_batch: int = 128  # frames per encode call in the report and the token store
    grid_frames: int = 8  # originals / reconstructions per view in the PNG grid

    def __post_init__(self):
        for name in ("batch_size", "steps", "log_every", "checkpoint_every", "eval_batch"):
            if getattr(self, name) <= 0:
                raise ConfigError(
                    f"TokenizerTrainConfig.{name} must be positive, got {getattr(self, name)}"
                )
        if self.warmup_steps < 0:  # > steps is fine: the schedule clamps it (order-free overrides)
            raise ConfigError(
                f"TokenizerTrainConfig.warmup_steps must be >= 0, got {self.warmup_steps}"
            )
        if self.holdout_frames < 1 or self.frame_stride < 0 or self.max_frames < 2:
            raise ConfigError(
                "TokenizerTrainConfig: holdout_frames must be >= 1, frame_stride >= 0 "
                f"(0 = span the dataset), max_frames >= 2; got {self.holdout_frames}, "
                f"{self.frame_stride}, {self.max_frames}"
            )
        if self.augment_shift < 0 or not 0 <= self.augment_colour < 1 or self.eval_every < 0:
            raise ConfigError(
                "TokenizerTrainConfig: augment_shift must be >= 0 pixels, augment_colour in "
                f"[0, 1), eval_every >= 0 (0 = off); got {self.augment_shift}, "
                f"{self.augment_colour}, {self.eval_every}"
            )
        check_at_least(self, ("lr", "disc_lr", "max_grad_norm"), 0, strict=True)
        check_at_least(
            self,
            ("weight_decay", "l1_weight", "l2_weight", "adv_weight", "lecam_weight", "adv_start"),
            0,
        )
        check_at_least(self, ("keep_checkpoints", "grid_frames"), 1)
        if self.l1_weight + self.l2_weight <= 0:
            raise ConfigError(
                "TokenizerTrainConfig: l1_weight and l2_weight are both 0; the reconstruction "
                "loss needs at least one"
            )
        for name in ("b1", "b2", "lecam_decay"):
            if not 0 <= getattr(self, name) < 1:
                raise ConfigError(
                    f"TokenizerTrainConfig.{name} must be in [0, 1), got {getattr(self, name)}"
                )
        if self.holdout_every < 2:
            raise ConfigError(
                f"TokenizerTrainConfig.holdout_every must be >= 2 (every k-th scene held out), "
                f"got {self.holdout_every}"
            )

    def lr_schedule(self):
        return optim.warmup_cosine(self.lr, min(self.warmup_steps, self.steps), self.steps)

    def adversarial_at(self, step: int) -> bool:
        return self.adv_weight > 0 and step >= self.adv_start


TINY = TokenizerConfig(
    channels=16,
    channel_mult=(1, 1, 2, 2),
    num_res_blocks=1,
    groups=8,
    vq_codebook_size=64,
    vq_dim=8,
)
# 8 x 8 codes per 64 x 64 frame: the default until session 25. On an H100 (unaugmented, L1 = L2)
# it stayed at 24.5 dB on the static view of held-out scenes
# (benchmarks/results/archive/tokenizer_default_h100_video_2048x120_by_variant).
F8 = TokenizerConfig(dtype="bfloat16")
# 16 x 16 codes per 64 x 64 frame: of every lever tried, the only one that moved the static view
# on held-out scenes (+2.3 dB with augmentation on the CPU, tokenizer_levers_augment_cpu.md). On
# an H100 (DEFAULT_TRAIN below, two seeds) held-out PSNR is 30.24 / 30.28 dB static and
# 38.81 / 38.97 dB wrist with 98.7-99.6% of codes used: issue 5's targets, in both views
# (tokenizer_f4_h100_video_2048x120_8000steps{,_seed1}/). GR-2 embeds a 16 x 16 store's codes in
# 2 x 2 blocks (code_patch=0 picks it), so a step costs about what 8 x 8 codes cost
# (B: 42.4% vs 42.7% MFU on an H100, model_h100_b32_loop.json).
F4 = dataclasses.replace(F8, downsample=4, channel_mult=(1, 2, 4))
# The shipped tokenizer (checkpoints/tokenizer_default): F4 with the coarsest level half as wide,
# 5.0M parameters instead of 13.3M, so its bf16 weights (10.0 MB) fit the 16 MB a tokenizer may
# take of the 64 MiB that travel to a GPU with every call. On an H200 (DEFAULT_TRAIN, 8,000
# steps, a 2,048 x 120 corpus) held-out PSNR 29.61 / 37.89 dB (static / wrist) in bf16, 98.4% /
# 96.8% of codes used; F4 scored 30.24 / 38.81 dB on an H100, (1, 1, 2) 29.07 / 37.55 dB
# (tokenizer_default_h200_w122_video_2048x120/, tokenizer_h200_w112_video_2048x120/).
DEFAULT = dataclasses.replace(F4, channel_mult=(1, 2, 2))

# DEFAULT with one residual block per resolution in the encoder instead of two: 1.6 instead of
# 3.0 GFLOP a frame (tests/tokenizer/test_model.py), for the data engine's in-pass encoding;
# its held-out PSNR against DEFAULT's is for a GPU run to measure (scripts/lease_tokenizer.sh).
LEAN = dataclasses.replace(DEFAULT, encoder_res_blocks=1)

register_preset("tokenizer", "tiny", TINY)
register_preset("tokenizer", "default", DEFAULT)
register_preset("tokenizer", "lean", LEAN)
register_preset("tokenizer", "f4", F4)  # the default of session 25 (13.3M parameters)
register_preset("tokenizer", "f8", F8)
register_preset(
    "tokenizer_train",
    "tiny",
    TokenizerTrainConfig(
        model=TINY,
        data="synthetic:64",
        max_frames=64,
        holdout_frames=8,
        batch_size=8,
        steps=200,
        lr=2e-3,
        warmup_steps=10,
        log_every=10,
        checkpoint_every=100,
        eval_batch=16,
        adv_start=100,
        disc_channels=16,
        disc_layers=2,
    ),
)
# Augmented batches: on held-out scenes +1.7 / +1.9 dB (static / wrist) for a tokenizer that
# trained on few scenes, whose gap to its own frames fell from 6.0 to 1.1 dB on the static view
# (benchmarks/results/tokenizer_augment_cpu.md).
AUGMENTED = dict(augment_shift=4, augment_flip=True, augment_colour=0.1)
# L2 weighed 4x: PSNR measures L2 alone, and near convergence L1's gradient (the error's sign)
# is about 4x L2's, so equal weights mostly minimise L1. +0.40 / +0.68 dB held out (static /
# wrist) over two seeds on the CPU (tokenizer_levers_loss{,_seed1}_cpu.md).
PSNR_LOSS = dict(l1_weight=1.0, l2_weight=4.0)
# The H100 run that met issue 5's targets: 8,000 steps x 64 frames per view, up to 60,000 frames
# per view in host memory (1.5 GB for two views), 6.5-7 minutes on an H100.
DEFAULT_TRAIN = TokenizerTrainConfig(
    model=DEFAULT, steps=8000, batch_size=64, max_frames=60000, **AUGMENTED, **PSNR_LOSS
)
register_preset("tokenizer_train", "default", DEFAULT_TRAIN)
register_preset(
    "tokenizer_train",
    "default_gan",  # sharper frames: hinge + LeCam patch discriminator after 10k steps
    dataclasses.replace(DEFAULT_TRAIN, steps=30000, adv_weight=0.1, adv_start=10000),
)
register_preset(  # session 25's default: the wider F4 (30.24 / 38.81 dB, 26.6 MB in bf16)
    "tokenizer_train", "f4", dataclasses.replace(DEFAULT_TRAIN, model=F4)
)
register_preset(  # the default run with the lean encoder (LEAN above)
    "tokenizer_train", "lean", dataclasses.replace(DEFAULT_TRAIN, model=LEAN)
)
register_preset(  # the default run with 8 x 8 codes (F8 above)
    "tokenizer_train", "f8", dataclasses.replace(DEFAULT_TRAIN, model=F8)
)
