"""The options of the pre-training and fine-tuning jobs (`make pretrain`, `make finetune`):
where the data, tokenizer and run live, the schedule, the model overrides, the time box.
gr2jax/train/pipeline.py runs them."""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

from gr2jax import checkpoint
from gr2jax.config import ConfigError, apply_overrides, check_at_least, check_choices, get_preset
from gr2jax.model import GR2Config

# The job options that were GR2Config fields, kept as aliases of `model.<key>=` overrides;
# their old "keep the preset's" values are dropped (they change nothing).
MODEL_ALIASES = {
    "dtype": ("backbone.dtype", ""),
    "attention": ("backbone.attention", ""),
    "remat": ("backbone.remat", ""),
    "scan_unroll": ("backbone.scan_unroll", "-1"),
    "grid": ("grid", "0"),
    "gripper_weight": ("gripper_weight", None),
    "state_in_action_head": ("state_in_action_head", None),
}


def job_overrides(config: JobConfig, argv: list[str] | tuple[str, ...]) -> JobConfig:
    """`config` with command-line `key=value` overrides: `model.<key>=` (and the aliases in
    MODEL_ALIASES) join its `model` overrides, the rest are its own fields."""
    own, model = [], []
    for item in argv:
        key, sep, text = item.partition("=")
        key = key.strip()
        if sep and key.startswith("model."):
            model.append(f"{key[len('model.') :]}={text}")
        elif sep and key in MODEL_ALIASES:
            field, keep = MODEL_ALIASES[key]
            if key == "gripper_weight" and _negative(text):
                continue  # < 0 used to mean "the preset's"
            if text.strip() != keep:
                model.append(f"{field}={text}")
        else:
            own.append(item)
    config = apply_overrides(config, own)
    return dataclasses.replace(config, model=(*config.model, *model)) if model else config


def _negative(text: str) -> bool:
    try:
        return float(text) < 0
    except ValueError:
        return False


@dataclasses.dataclass(frozen=True)
class JobConfig:
    preset: str = "tiny"
    data: str = "data/video_default"
    # A tokenizer checkpoint dir: by default the shipped one (checkpoints/tokenizer_default,
    # 16x16 codes per 64x64 frame, bf16 weights), so no job trains a tokenizer first. A dir that
    # holds no checkpoint is trained on `data` (tokenizer_preset, tokenizer_steps) first.
    tokenizer: str = str(checkpoint.SHIPPED_DIR / "tokenizer_default")
    tokenizer_preset: str = "tiny"  # the tokenizer_train preset of a tokenizer trained here
    tokenizer_steps: int = 400
    run_dir: str = "runs/pretrain_tiny"
    # A token store built beforehand (experiments/tokenize_dataset.py, e.g. on a GPU) from `data`
    # with `tokenizer`; "" builds (or reuses) the one beside the dataset.
    token_store: str = ""
    steps: int = 150  # the CPU default finishes in minutes; GPU runs set steps/batch_size
    batch_size: int = 4
    lr: float = 3.6e-4  # GR-MG pre-training
    warmup_steps: int = 30
    weight_decay: float = 0.01
    delta_t: int = 3  # future frame offset (GR-1: 3 is best)
    val_episodes: int = 2  # held out, drawn at random once (0: validate on a training one)
    seed: int = 0
    log_every: int = 10
    ckpt_every: int = 50
    val_every: int = 50
    # GR-2 model overrides applied to the preset, `model.<key>=value` on the command line:
    # model.backbone.dtype=bfloat16 and model.backbone.attention=cudnn (a GPU's),
    # model.backbone.remat=dots, model.backbone.scan_unroll=0 (auto), model.gripper_weight=1
    # (fine-tuning), model.grid=16 (checked against the token store, whose code grid the model
    # takes); fields not named keep the preset's (GR2Config, gr2jax/model/config.py). The flat
    # dtype=, attention=, remat=, scan_unroll=, grid=, gripper_weight= and
    # state_in_action_head= still work, as aliases of these.
    model: tuple[str, ...] = ()
    # Codes per image token along each side (GR2Config.code_patch). 0 (auto): the run's own
    # checkpoint's when resuming, the pre-trained model's when fine-tuning from one, else the
    # block that keeps the preset's tokens per view
    # (2 on a 16x16 store for the 8x8 presets: each token carries 2x2 codes). 1: a token per
    # code (a 16x16 store then costs four times the image tokens of every step).
    code_patch: int = 0
    backend: Literal["shard_map", "pmap"] = "shard_map"
    num_devices: int = 0  # 0: all visible devices
    record: bool = True  # rerun recording + PNG of predicted vs real next frames
    # Stop with a checkpoint after this many seconds of the training loop (0 = no limit; see
    # LoopConfig.max_seconds); the same command resumes. For time-limited GPU slots.
    max_seconds: float = 0.0
    # With max_seconds: measure the step time once compiled and end the learning-rate schedule
    # where the time runs out (at most `steps`), so the run finishes decayed in this one call
    # (LoopConfig.fit_steps). Off, a paused run keeps the schedule of `steps` and resumes.
    fit_schedule: bool = False
    # Resume a run_dir with another batch_size, lr or seed than it was trained with (refused
    # otherwise: train/provenance.py check_same_schedule).
    allow_config_change: bool = False

    def __post_init__(self):
        check_choices(self)
        bb = self.model_preset().backbone  # an unknown preset or model key: refused here
        if bb.attention == "cudnn" and bb.dtype == "float32":
            raise ConfigError(
                "attention=cudnn needs dtype=bfloat16 (or float16): cuDNN's fused attention "
                "has no float32 kernel (model.backbone.dtype=float32)"
            )
        check_at_least(
            self,
            (
                "steps",
                "batch_size",
                "tokenizer_steps",
                "delta_t",
                "log_every",
                "ckpt_every",
                "val_every",
            ),
            1,
        )
        # warmup_steps > steps is fine: the schedule clamps it to steps
        check_at_least(self, ("val_episodes", "num_devices", "weight_decay", "warmup_steps"), 0)
        check_at_least(self, ("lr",), 0, strict=True)
        if self.max_seconds < 0:
            raise ConfigError(f"max_seconds must be >= 0 (0 = no limit), got {self.max_seconds}")
        if self.code_patch < 0:
            raise ConfigError(
                f"code_patch must be >= 0 (0 = auto, 1 = a token per code), got {self.code_patch}"
            )

    def model_preset(self) -> GR2Config:
        """The preset with this job's `model` overrides (before the token store fits it)."""
        try:
            return apply_overrides(get_preset("gr2", self.preset), list(self.model))
        except ConfigError as e:
            raise ConfigError(f"model: {e}") from None

    def model_overridden(self, key: str) -> bool:
        """Whether the job names GR2Config field `key` (e.g. "grid") among its overrides."""
        return any(item.partition("=")[0].strip() == key for item in self.model)


@dataclasses.dataclass(frozen=True)
class PretrainConfig(JobConfig):
    pass


@dataclasses.dataclass(frozen=True)
class FinetuneConfig(JobConfig):
    data: str = "data/demos_default"
    run_dir: str = "runs/finetune_tiny"
    init: str = "runs/pretrain_tiny"  # pre-trained run dir; "" = from scratch (the ablation)
    freeze_backbone: bool = False
    lr: float = 1e-3  # GR-MG CALVIN fine-tuning
    steps: int = 150
    # Train on this fraction of the training episodes (the data-size ablations), drawn at
    # random by `subset_seed` and recorded by the sha256 of their list (metadata.train_subset).
    data_fraction: float = 1.0
    subset_seed: int = 0
    # Keep only episodes of these desk variants, e.g. "ABC" for CALVIN's ABC -> D split ("" = all);
    # the normalisation statistics are then those of these variants' episodes alone.
    variants: str = ""

    def __post_init__(self):
        super().__post_init__()
        bad = sorted(set(self.variants) - set("ABCD"))
        if bad:
            raise ConfigError(f"variants={self.variants!r}: letters A-D only, got {bad}")
        if not 0 < self.data_fraction <= 1:
            raise ConfigError(f"data_fraction must be in (0, 1], got {self.data_fraction}")


class EpisodeChoice(NamedTuple):
    """Which episodes a job trains on and where its weights start: a fine-tune's options, and
    for pre-training every episode from scratch."""

    init: str = ""
    freeze_backbone: bool = False
    data_fraction: float = 1.0
    subset_seed: int = 0
    variants: str = ""


def episode_choice(cfg: JobConfig) -> EpisodeChoice:
    if not isinstance(cfg, FinetuneConfig):
        return EpisodeChoice()
    return EpisodeChoice(
        cfg.init, cfg.freeze_backbone, cfg.data_fraction, cfg.subset_seed, cfg.variants
    )
