"""End-to-end pre-training and fine-tuning jobs: data -> tokenizer -> token store -> GR-2.

    run_pretrain(PretrainConfig())   # `make pretrain`: the CPU default end to end
    run_finetune(FinetuneConfig())   # `make finetune`

Each stage reuses what exists (dataset, tokenizer checkpoint, token store, text-embedding cache,
training checkpoints) and builds what is missing, so a job can be stopped and started again.
Every check that can fail (unknown preset, views or grid that don't fit the model, a checkpoint
of another preset) runs before the first training step.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import sys
from pathlib import Path
from typing import Literal

import jax
import numpy as np

from gr2jax import checkpoint, optim
from gr2jax.config import (
    ConfigError,
    apply_overrides,
    check_at_least,
    check_choices,
    describe_fields,
    get_preset,
    to_dict,
    weight_config,
)
from gr2jax.data.store import open_dataset
from gr2jax.data.windows import WindowConfig, WindowSampler, dataset_episodes
from gr2jax.errors import PAUSED_EXIT_STATUS, report_errors
from gr2jax.model import GR2Config, finetune_loss, init_params, pretrain_loss, transfer_pretrained
from gr2jax.nn.attention import check_cudnn
from gr2jax.parallel import DATA_AXIS, check_divisible
from gr2jax.text.table import text_hashes
from gr2jax.train import plots, predictions
from gr2jax.train.batches import model_batch
from gr2jax.train.loop import LoopConfig, train
from gr2jax.train.provenance import (  # noqa: F401  (re-exported: callers import them here)
    CONTENT_PREFIX,
    check_same_dataset,
    check_same_schedule,
    check_same_subset,
    check_same_tokenizer,
    check_token_store,
    dataset_fingerprint,
    recorded_tokenizer,
    refuse_new_tokenizer,
    saved_run_model,
)
from gr2jax.train.steps import init_train_state, make_eval_step, make_train_step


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
    dtype: Literal["", "float32", "bfloat16", "float16"] = ""  # "": the preset's (float32)
    attention: Literal["", "xla", "cudnn"] = ""  # "" keeps the preset's (xla); cudnn on GPU
    remat: Literal["", "none", "full", "dots", "dots_no_batch"] = ""  # "": the preset's
    scan_unroll: int = -1  # -1 keeps the preset's (0 = auto: every layer on a GPU); see nn.stack
    # Image codes per side per view: 0 takes the token store's (16 from the default tokenizer,
    # downsample 4 on 64x64 frames; 8 from tiny or f8, downsample 8); a number is checked.
    grid: int = 0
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
        if self.attention == "cudnn" and self.dtype in ("", "float32"):
            raise ConfigError(
                "attention=cudnn needs dtype=bfloat16 (or float16): cuDNN's fused attention "
                f"has no float32 kernel (dtype={self.dtype or 'the preset float32'})"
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
        if self.scan_unroll < -1:
            raise ConfigError(
                f"scan_unroll must be >= -1 (-1 = the preset's, 0 = auto), got {self.scan_unroll}"
            )
        if self.max_seconds < 0:
            raise ConfigError(f"max_seconds must be >= 0 (0 = no limit), got {self.max_seconds}")
        if self.grid < 0:
            raise ConfigError(f"grid must be >= 0 (0 = the token store's), got {self.grid}")
        if self.code_patch < 0:
            raise ConfigError(
                f"code_patch must be >= 0 (0 = auto, 1 = a token per code), got {self.code_patch}"
            )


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
    # The gripper BCE's weight in the loss; < 0 keeps the preset's (GR-MG's 0.01). A short or
    # small fine-tune may not learn the gripper at 0.01 (benchmarks/results/gripper_cpu.md).
    gripper_weight: float = -1.0
    # The step's state as a token of the action head's decoder too (GR2Config).
    state_in_action_head: bool = False
    # Keep only episodes of these desk variants, e.g. "ABC" for CALVIN's ABC -> D split ("" = all;
    # the action normalisation statistics stay those of the whole dataset).
    variants: str = ""

    def __post_init__(self):
        super().__post_init__()
        bad = sorted(set(self.variants) - set("ABCD"))
        if bad:
            raise ConfigError(f"variants={self.variants!r}: letters A-D only, got {bad}")
        if not 0 < self.data_fraction <= 1:
            raise ConfigError(f"data_fraction must be in (0, 1], got {self.data_fraction}")


SUBSET_STREAM = 404  # numpy SeedSequence entropy of data_fraction's draw, beside subset_seed
VAL_STREAM = 505  # the held-out episodes' draw (fixed: no seed changes the validation set)
FIT_STEPS = 50  # steps timed (after the compiling one) before a time budget sets the schedule

# --- stages ---------------------------------------------------------------------------------
DEFAULT_DATASETS = {"video_default": "video", "demos_default": "demos"}  # dir name: what= kind


def ensure_dataset(path: str) -> None:
    """Generate the small default corpus that a missing default path names (video_default or
    demos_default, whichever the job reads); else insist the dataset exists."""
    p = Path(path)
    if (p / "meta.json").is_file():
        return
    if p.name in DEFAULT_DATASETS:
        from gr2jax.data import generate  # lazy: pulls in the simulator

        generate.generate_default(DEFAULT_DATASETS[p.name], out=str(p.parent))
        return
    raise FileNotFoundError(
        f"dataset {p} not found (no meta.json); run `make data` or pass data=<dir>"
    )


def ensure_tokenizer(cfg: JobConfig, keep_codes_of: list[tuple[str, str]]) -> str:
    """cfg.tokenizer, trained first if it holds no checkpoint, unless a (run, role) in
    `keep_codes_of` already holds a model of another tokenizer's codes."""
    import gr2jax.tokenizer.config  # noqa: F401  (registers the tokenizer presets)
    from gr2jax.tokenizer.train import train as train_tokenizer

    if checkpoint.latest_step(cfg.tokenizer) is not None:
        return cfg.tokenizer
    refuse_new_tokenizer(cfg.tokenizer, keep_codes_of)
    # Said out loud: a mistyped tokenizer= path lands here too, and trains a small tokenizer.
    print(
        f"tokenizer: {cfg.tokenizer} holds no checkpoint; training one (preset "
        f"{cfg.tokenizer_preset}, {cfg.tokenizer_steps} steps) on {cfg.data}",
        file=sys.stderr,
    )
    tcfg = get_preset("tokenizer_train", cfg.tokenizer_preset)
    tcfg = dataclasses.replace(
        tcfg, data=cfg.data, run_dir=cfg.tokenizer, steps=cfg.tokenizer_steps
    )
    train_tokenizer(tcfg)
    return cfg.tokenizer


def tokenizer_checkpoint(tokenizer: str) -> Path:
    """The resolved step dir of a tokenizer run's latest step: what token stores and GR-2
    checkpoints record as the tokenizer their codes come from."""
    return checkpoint.resolve_step_dir(tokenizer, "tokenizer checkpoint").resolve()


def auto_code_patch(grid: int, preset_grid: int, saved_model: dict | None = None) -> int:
    """code_patch=0's choice: a saved model's block (the run's own checkpoint when resuming,
    else the pre-trained model a fine-tune starts from) on the same grid, else the block that
    gives the preset's image tokens per view on this code grid (16 on an 8x8 preset: 2), else
    1 (a token per code)."""
    if saved_model is not None and saved_model.get("grid", preset_grid) == grid:
        return int(saved_model.get("code_patch", 1))  # saved before code blocks existed: 1
    if grid > preset_grid and grid % preset_grid == 0:
        return grid // preset_grid
    return 1


def grid_notice(cfg: JobConfig, model_cfg: GR2Config) -> str | None:
    """A note when the token store's code grid is not the preset's: what each image token
    carries, and the option that changes it."""
    preset_grid = get_preset("gr2", cfg.preset).grid
    if model_cfg.grid == preset_grid:
        return None
    p, n = model_cfg.code_patch, model_cfg.tokens_per_view
    how = "chosen by code_patch=0" if cfg.code_patch == 0 else "as asked"
    if p > 1:
        other = "code_patch=1 gives a token per code"
    else:
        other = f"code_patch=P gives each token a PxP block (P dividing {model_cfg.grid})"
    return (
        f"note: the token store has {model_cfg.grid}x{model_cfg.grid} codes per view (preset "
        f"{cfg.preset!r}: {preset_grid}x{preset_grid}); {p}x{p} codes per image token ({how}), "
        f"{n} image tokens per view; {other}"
    )


def model_config(
    cfg: JobConfig, store_meta: dict, grid: int, saved_model: dict | None = None
) -> GR2Config:
    """The job's preset fitted to its token store: its views (static and wrist where it has
    them, else all), its codebook size, one code table per view when each view has its own
    tokenizer, and its code grid (checked against the job's `grid` if one is given), with
    `code_patch` codes per image token (0: `auto_code_patch`, given `saved_model`: the model
    config of the checkpoint being resumed, or of the pre-trained one a fine-tune starts from)."""
    views = tuple(v for v in ("static", "wrist") if v in store_meta["views"])
    views = views or tuple(store_meta["views"])
    tokenizer = store_meta["tokenizer"]
    base = get_preset("gr2", cfg.preset)
    bb = base.backbone
    bb = dataclasses.replace(
        bb,
        dtype=cfg.dtype or bb.dtype,
        attention=cfg.attention or bb.attention,
        remat=cfg.remat or bb.remat,
        scan_unroll=bb.scan_unroll if cfg.scan_unroll < 0 else cfg.scan_unroll,
    )
    if cfg.grid and grid != cfg.grid:
        raise ConfigError(
            f"the token store has {grid}x{grid} codes per view, this run asks for grid="
            f"{cfg.grid}: leave grid= out to train on the store's codes, or use a tokenizer "
            f"with downsample image_size/{cfg.grid}"
        )
    code_patch = cfg.code_patch or auto_code_patch(grid, base.grid, saved_model)
    if grid % code_patch:
        raise ConfigError(
            f"code_patch={code_patch} does not divide the token store's {grid}x{grid} code "
            f"grid: each image token takes a code_patch x code_patch block of codes"
        )
    head = {}  # fine-tuning's action-head options (pre-training has no action head)
    if getattr(cfg, "gripper_weight", -1.0) >= 0:
        head["gripper_weight"] = cfg.gripper_weight
    if getattr(cfg, "state_in_action_head", False):
        head["state_in_action_head"] = True
    return dataclasses.replace(
        base,
        **head,
        backbone=bb,
        grid=grid,
        code_patch=code_patch,
        codebook_size=tokenizer["codebook_size"],
        views=views,
        per_view_codes=not tokenizer["config"].get("shared_views", True),
    )


SHARED_FIELDS = (
    "backbone",
    "views",
    "grid",
    "code_patch",
    "codebook_size",
    "per_view_codes",
    "history",
    "text_dim",
)


JOB_MODEL_FIELDS = ("grid", "code_patch")  # GR2Config fields a job sets by name


def pretrained_config(init: str) -> dict:
    """The saved config ({"model", "job", "kind"}) of the pre-training checkpoint `init` (run or
    step dir), read from its metadata alone: a missing path, or a checkpoint of something else
    (a tokenizer's), is refused before the job builds anything."""
    step_dir = checkpoint.resolve_step_dir(init, "GR-2 pre-training checkpoint")
    config = checkpoint.read_meta(step_dir).get("config", {})
    model = config.get("model")
    if not isinstance(model, dict) or "backbone" not in model:
        raise ConfigError(
            f"init={init}: {step_dir} is not a GR-2 checkpoint (its config has no "
            "model.backbone; a tokenizer run?); pass the run_dir of an experiments/pretrain.py "
            "run, or init= to train from scratch"
        )
    return config


def delta_t_notice(pre_job: dict, cfg: JobConfig) -> str | None:
    """A warning when fine-tuning predicts frames another delta_t ahead than its pre-training
    did (allowed: no weight shape depends on it, but the video head starts from the other
    target; GR-1 keeps 3 for both)."""
    pre = pre_job.get("delta_t")
    if pre is None or pre == cfg.delta_t:
        return None
    return (
        f"warning: init={cfg.init} was pre-trained to predict the frame delta_t={pre} steps "
        f"ahead, this fine-tuning predicts delta_t={cfg.delta_t}: its video head starts from "
        f"another target (pass delta_t={pre} to keep it)"
    )


def check_pretrained_compatible(pre_model: dict, model_cfg: GR2Config, where: str) -> None:
    """The fields that shape shared weights must agree between pre-training and fine-tuning."""
    # Both as JSON sees them (tuples -> lists), so saved and live configs compare directly.
    want, pre_model = weight_config(to_dict(model_cfg)), weight_config(pre_model)
    defaults = weight_config(to_dict(GR2Config()))  # a checkpoint older than a field had it so
    for field in SHARED_FIELDS:
        have = pre_model.get(field, defaults[field])
        if have != want[field]:
            # The grid comes from the token store; code_patch is a job option to repeat.
            if field == "grid":
                fix = f"use the tokenizer it was pre-trained on (a {have}x{have} code grid)"
            elif field in JOB_MODEL_FIELDS:
                fix = f"pass {field}={have} and use the same tokenizer"
            else:
                fix = "use the same preset and tokenizer"
            raise ConfigError(
                f"{where} was pre-trained with {field}={have}, this fine-tuning run "
                f"has {field}={want[field]}; {fix}"
            )


def _load_tokens(token_store: str):
    from gr2jax.tokenizer.store import load_token_store

    meta, codes = load_token_store(token_store)
    grids = {tuple(v["codes"]) for v in meta["views"].values()}
    if len(grids) != 1:
        raise ConfigError(f"{token_store}: views have different code grids {grids}")
    ((h, w),) = grids
    if h != w:
        raise ConfigError(f"{token_store}: code grid {h}x{w} is not square")
    return meta, codes, h


def _text_table(ds, run_dir: Path) -> np.ndarray:
    """The dataset's instruction embeddings: computed (and cached in the run) where the MiniLM
    weights package is installed, else read from the committed table (a GPU machine)."""
    from gr2jax.text import embed_instructions_cached
    from gr2jax.text.table import encoder_available, load_table

    if not encoder_available():
        return load_table().lookup(ds.instructions)
    return embed_instructions_cached(ds.instructions, run_dir / "text_embeddings.npz")


def split_episodes(ds, cfg: JobConfig, data_fraction: float = 1.0) -> tuple[list, list]:
    """(train, validation) episode indices, sorted: of the episodes of `cfg.variants` (all
    when empty), `val_episodes` held out at random by one fixed draw (the same for every seed
    and subset: arms of a comparison share it; not the last ones written, which a generation's
    order makes mostly chain subtasks), and of the rest a `data_fraction` drawn at random by
    `subset_seed` (all of them at 1)."""
    variants = getattr(cfg, "variants", "")
    keep = [i for i in range(len(ds)) if not variants or ds.record(i).get("variant") in variants]
    n, n_val = len(keep), cfg.val_episodes
    which = f" of variants {variants}" if variants else ""
    if n < 1:
        raise ConfigError(f"{ds.path} has no episodes{which}; need at least one for training")
    if n_val >= n:  # not cut silently: the held-out loss would be of fewer episodes than asked
        raise ConfigError(
            f"val_episodes={n_val}, but {ds.path} has {n} episodes{which}: hold out fewer "
            "(at least one must train; val_episodes=0 validates on a training episode)"
        )
    held = set(np.random.default_rng(VAL_STREAM).choice(n, n_val, replace=False).tolist())
    val_idx = [i for j, i in enumerate(keep) if j in held]
    train_idx = [i for j, i in enumerate(keep) if j not in held]
    k = max(1, int(round(len(train_idx) * data_fraction)))
    if k < len(train_idx):  # not the first k: those are the earliest-written rollouts' episodes
        rng = np.random.default_rng([getattr(cfg, "subset_seed", 0), SUBSET_STREAM])
        train_idx = sorted(int(i) for i in rng.choice(train_idx, k, replace=False))
    return train_idx, val_idx or train_idx[:1]


def subset_record(train_idx: list, data_fraction: float, seed: int) -> dict:
    """What a checkpoint records of its training episodes (metadata.train_subset)."""
    digest = hashlib.sha256(json.dumps([int(i) for i in train_idx]).encode()).hexdigest()
    return {"fraction": data_fraction, "seed": seed, "episodes": len(train_idx), "sha256": digest}


def _samplers(
    ds, codes, model_cfg: GR2Config, cfg: JobConfig, *, data_fraction: float = 1.0, split=None
):
    """(train sampler, validation sampler, training episodes); `split`: the (train,
    validation) indices of `split_episodes`, where the caller has them already."""
    train_idx, val_idx = split_episodes(ds, cfg, data_fraction) if split is None else split
    per_episode = [{v: codes[v][i] for v in model_cfg.views} for i in range(len(ds))]
    episodes = dataset_episodes(ds, views=per_episode)
    wcfg = WindowConfig(history=model_cfg.history, delta_t=cfg.delta_t, chunk=model_cfg.chunk)
    subset = lambda idx: [episodes[i] for i in idx]  # noqa: E731
    lengths = ds.episode_lengths
    train_s = WindowSampler(
        subset(train_idx),
        wcfg,
        cfg.batch_size,
        seed=cfg.seed,
        lengths=[lengths[i] for i in train_idx],
    )
    val_s = WindowSampler(
        subset(val_idx),
        wcfg,
        cfg.batch_size,
        seed=cfg.seed + 1,
        lengths=[lengths[i] for i in val_idx],
    )
    return train_s, val_s, len(train_idx)


@functools.lru_cache(maxsize=8)
def job_steps(
    model_cfg: GR2Config,
    *,
    finetune: bool,
    lr: float,
    warmup_steps: int,
    steps: int,
    weight_decay: float,
    frozen: tuple[str, ...],
    seed: int,
    fit_schedule: bool = False,
):
    """(optimizer, train step, eval step) of a job, from exactly the settings they read.

    Cached: runs in one process that differ only in data, paths or time limits (a paused run
    resumed, another data fraction) get the same step functions, so the loop's
    `cached_data_parallel` reuses their compilation instead of compiling again.
    """
    trainable = None
    if frozen:  # the mask needs only the parameter tree's structure
        shapes = jax.eval_shape(
            lambda: init_params(jax.random.key(0), model_cfg, finetune=finetune)
        )
        trainable = optim.mask_by_prefix(shapes, frozen)
    if fit_schedule:  # the horizon lives in the optimizer state, set once the step is timed
        schedule = optim.warmup_cosine_to(lr, warmup_steps)
    else:
        schedule = optim.warmup_cosine(lr, warmup_steps, steps)
    opt = optim.adamw(
        schedule,
        b2=0.999,
        weight_decay=weight_decay,
        trainable=trainable,
        horizon=steps if fit_schedule else None,
    )
    loss_fn = finetune_loss if finetune else pretrain_loss
    step = make_train_step(loss_fn, model_cfg, opt, seed=seed, axis_name=DATA_AXIS)
    evaluate = make_eval_step(loss_fn, model_cfg, axis_name=DATA_AXIS)
    return opt, step, evaluate


def training_stats(ds, run_dir: str | Path) -> dict:
    """The state and action stats a fine-tune normalises with (and saves in its checkpoints).

    A run that resumes keeps its own, from its latest checkpoint: a dataset regenerated or
    re-statted in between must not change the inputs' scale mid-run. A new run takes the
    dataset's, its angle dims given circular stats where meta.json predates them
    (`Dataset.normalization_stats`), with a note saying so.
    """
    step = checkpoint.latest_step(run_dir)
    if step is not None:
        saved = checkpoint.read_meta(checkpoint.step_dir(run_dir, step)).get("metadata", {})
        if saved.get("stats"):
            trained_on = saved.get("dataset")
            if trained_on and Path(trained_on).resolve() != Path(ds.path).resolve():
                print(
                    f"note: {run_dir} was trained on {trained_on}, not {ds.path}; it keeps the "
                    "normalisation stats it was trained with",
                    file=sys.stderr,
                )
            return saved["stats"]
    stats, upgraded = ds.normalization_stats()
    for name in upgraded:
        print(
            f"note: {ds.path}/meta.json's {name} stats predate the wrapped euler angles; "
            "their circular mean and wrapped std were computed now (regenerate the dataset "
            "to store them)",
            file=sys.stderr,
        )
    return stats


def _run(cfg: JobConfig, *, finetune: bool) -> dict:
    get_preset("gr2", cfg.preset)  # unknown preset: refuse before any work
    if cfg.attention == "cudnn":
        check_cudnn(cfg.dtype)  # a CUDA GPU: refused here, not at the first traced step
    ndev = cfg.num_devices or jax.device_count()
    check_divisible(cfg.batch_size, ndev)
    ensure_dataset(cfg.data)
    ds = open_dataset(cfg.data)
    if finetune and ds.kind != "demonstrations":  # pre-training reads either kind's frames
        raise ConfigError(
            f"data={cfg.data} is a {ds.kind} dataset; fine-tuning needs demonstrations (states "
            "and actions): make data, or data=data/demos_default"
        )
    check_same_dataset(cfg.run_dir, ds, cfg.data)
    check_same_schedule(cfg.run_dir, to_dict(cfg), cfg.allow_config_change)
    # A resumed or fine-tuned model must keep its codes: checked before a tokenizer is trained
    # and before the token store is (re)built.
    runs = [(cfg.run_dir, "run_dir")]
    pre_model = None  # the pre-trained model's config, when fine-tuning from one
    if finetune and getattr(cfg, "init", ""):
        pre_config = pretrained_config(cfg.init)
        pre_model = pre_config["model"]
        notice = delta_t_notice(pre_config.get("job", {}), cfg)
        if notice:
            print(notice, file=sys.stderr)
        runs.append((cfg.init, "init"))
    tokenizer = ensure_tokenizer(cfg, runs)
    tokenizer_step = tokenizer_checkpoint(tokenizer)
    for run, role in runs:
        check_same_tokenizer(run, tokenizer_step, role)
    if cfg.token_store:
        token_store = check_token_store(cfg.token_store, ds, tokenizer_step)
    else:
        from gr2jax.tokenizer.store import ensure_token_store

        token_store = ensure_token_store(
            cfg.data, tokenizer, tokenizer_step, ds.episode_lengths, ds.meta.get("fingerprint")
        )
    tmeta, codes, grid = _load_tokens(token_store)
    # code_patch=0 follows the run's own checkpoint when resuming, else the pre-trained model.
    model_cfg = model_config(cfg, tmeta, grid, saved_run_model(cfg.run_dir) or pre_model)
    if pre_model is not None:  # before the text cache, the samplers and the restore
        check_pretrained_compatible(pre_model, model_cfg, cfg.init)
    notice = grid_notice(cfg, model_cfg)
    if notice:
        print(notice, file=sys.stderr)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    text_table = _text_table(ds, run_dir)
    stats = training_stats(ds, run_dir) if finetune else None
    fraction = getattr(cfg, "data_fraction", 1.0)
    split = split_episodes(ds, cfg, fraction)
    subset = subset_record(split[0], fraction, getattr(cfg, "subset_seed", 0))
    check_same_subset(cfg.run_dir, subset)  # before the samplers read every episode
    train_s, val_s, n_train = _samplers(ds, codes, model_cfg, cfg, split=split)

    def batch_fn(step):
        return model_batch(
            train_s.sample(step), model_cfg, text_table, stats=stats, finetune=finetune
        )

    def val_fn(i):
        return model_batch(val_s.sample(i), model_cfg, text_table, stats=stats, finetune=finetune)

    batch_fn(0)  # views, grid, state size, instructions: fail here, before training

    params = init_params(jax.random.key(cfg.seed), model_cfg, finetune=finetune)
    frozen = ()  # parameter groups the optimizer leaves alone
    if pre_model is not None:
        pre, _ = checkpoint.restore(cfg.init)
        params = transfer_pretrained(params, jax.tree.map(np.asarray, pre["params"]))
        if getattr(cfg, "freeze_backbone", False):
            frozen = ("backbone",)
    fit = bool(cfg.fit_schedule and cfg.max_seconds)  # a time box sets the schedule's end
    opt, step, evaluate = job_steps(
        model_cfg,
        finetune=finetune,
        lr=cfg.lr,
        warmup_steps=min(cfg.warmup_steps, cfg.steps),
        steps=cfg.steps,
        weight_decay=cfg.weight_decay,
        frozen=frozen,
        seed=cfg.seed,
        fit_schedule=fit,
    )
    loop = LoopConfig(
        total_steps=cfg.steps,
        log_every=cfg.log_every,
        ckpt_every=cfg.ckpt_every,
        val_every=cfg.val_every,
        backend=cfg.backend,
        num_devices=cfg.num_devices or None,
        max_seconds=cfg.max_seconds or None,
        fit_steps=FIT_STEPS if fit else 0,
    )
    config = {
        "model": to_dict(model_cfg),
        "job": to_dict(cfg),
        "kind": "finetune" if finetune else "pretrain",
    }
    metadata = {
        "stats": stats,
        "instructions": ds.instructions,
        "instruction_sha256": text_hashes(ds.instructions),  # the texts, not the table file
        "views": list(model_cfg.views),
        "tokenizer": tmeta["tokenizer"]["checkpoint"],
        # Its weights' identity: a run resumed after the recorded step dir was rotated away or
        # moved is checked against it (check_same_tokenizer).
        "tokenizer_sha256": checkpoint.arrays_digest(tokenizer_step),
        "token_store": token_store,
        "dataset": str(cfg.data),
        "dataset_fingerprint": dataset_fingerprint(ds),
        "train_episodes": n_train,
        "train_subset": subset,
    }
    from gr2jax.model.gr2 import make_layout

    tokens = cfg.batch_size * make_layout(model_cfg, finetune=finetune).length
    out = train(
        run_dir=run_dir,
        init_state=init_train_state(params, opt),
        train_step=step,
        batch_fn=batch_fn,
        loop=loop,
        config=config,
        metadata=metadata,
        eval_step=evaluate,
        val_batch_fn=val_fn,
        tokens_per_batch=tokens,
        desc=config["kind"],
        model_defaults=to_dict(GR2Config()),  # a run saved before a GR2Config field existed
    )
    summary = plots.write_summary(run_dir, config)
    if cfg.record and out["complete"]:  # a run paused by max_seconds records at its last step
        predictions.record_predictions(
            run_dir, out["state"]["params"], model_cfg, val_fn(0), tokenizer, finetune=finetune
        )
    return {
        "run_dir": str(run_dir),
        "summary": summary,
        "model": model_cfg,
        "complete": out["complete"],
        "step": out["step"],
        "resumed_from": out["resumed_from"],
    }


def run_pretrain(cfg: PretrainConfig) -> dict:
    return _run(cfg, finetune=False)


def run_finetune(cfg: FinetuneConfig) -> dict:
    return _run(cfg, finetune=True)


def job_main(name: str, noun: str, config: JobConfig, run, argv: list[str]) -> int:
    """A job's command line (`experiments/pretrain.py`, `finetune.py`): `key=value` overrides
    of `config`, then `run(config)`. Returns the exit status: 0 done, PAUSED_EXIT_STATUS when
    max_seconds paused it with a checkpoint, 2 for a mendable input (one line on stderr naming
    what was expected, no traceback), 1 when the loss went non-finite."""
    return report_errors(name, lambda: _run_job(noun, config, run, argv))


def _run_job(noun: str, config: JobConfig, run, argv: list[str]) -> int:
    if "-h" in argv or "--help" in argv:
        print(f"{noun}: key=value overrides of {type(config).__name__} (defaults shown)\n")
        print(describe_fields(config))
        return 0
    cfg = apply_overrides(config, argv)
    out = run(cfg)
    if not out["complete"]:
        print(
            f"{noun} paused at step {out['step']} of {cfg.steps} (max_seconds="
            f"{cfg.max_seconds:g}): {out['run_dir']}; run the same command again to resume"
        )
        return PAUSED_EXIT_STATUS
    if out.get("resumed_from", 0) >= cfg.steps:
        print(
            f"{noun}: {out['run_dir']} had already reached step {out['step']}; nothing trained "
            f"(raise steps= to train on, or name another run_dir=)"
        )
    print(f"{noun} done: {out['run_dir']}  summary: {out['summary']}")
    return 0
