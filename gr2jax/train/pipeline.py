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
from gr2jax.train import plots
from gr2jax.train.batches import model_batch
from gr2jax.train.loop import LoopConfig, train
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
    val_episodes: int = 2  # held out from the end of the dataset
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
    data_fraction: float = 1.0  # use only the first fraction of training episodes (ablation)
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


CONTENT_PREFIX = "content:"  # a fingerprint of the episodes' contents, not only their lengths


def dataset_fingerprint(ds, content: bool = True) -> str:
    """The dataset's identity: the content fingerprint its writer computed as the episodes were
    written (meta.json "fingerprint", gr2jax.data.store.episode_digest), else (datasets written
    before it existed, or `content=False`) its kind and episode lengths, hashed. Another dataset
    at the same path (regenerated in place with equal lengths, too) or the same one at another
    path is told apart without reading any frame."""
    if content and ds.meta.get("fingerprint"):
        return CONTENT_PREFIX + ds.meta["fingerprint"][:16]
    lengths = [int(n) for n in ds.episode_lengths]
    return hashlib.sha1(f"{ds.kind}:{lengths}".encode()).hexdigest()[:16]


def check_same_dataset(run_dir: str, ds, data: str) -> None:
    """Resuming `run_dir` on another dataset than its checkpoint's would silently continue (or,
    finished, do nothing) on other data: refused before any token store is built. Checkpoints
    from before the fingerprint was saved are not checked; those that saved the lengths-only
    fingerprint are checked against it."""
    saved = _latest_meta(run_dir).get("metadata", {})
    had = saved.get("dataset_fingerprint")
    now = dataset_fingerprint(ds, content=str(had).startswith(CONTENT_PREFIX))
    if had is not None and had != now:
        raise ConfigError(
            f"run_dir={run_dir} was trained on dataset {saved.get('dataset')}; data={data} holds "
            "other episodes: name another run_dir= for a run on this dataset"
        )


def _latest_meta(run: str | Path) -> dict:
    """meta.json of the checkpoint in `run` (run dir: its latest step; or a step dir), or {}
    where `run` holds none (a fresh run; `init` errors are restore's)."""
    try:
        step_dir = checkpoint.resolve_step_dir(run)
    except checkpoint.CheckpointError:
        return {}
    return checkpoint.read_meta(step_dir)


def recorded_tokenizer(run: str | Path) -> str | None:
    """The tokenizer step dir a GR-2 checkpoint in `run` (run dir or step dir) records, or None
    where `run` holds no checkpoint or no record."""
    return _latest_meta(run).get("metadata", {}).get("tokenizer") or None


def saved_run_model(run_dir: str | Path) -> dict | None:
    """The model config (a GR2Config dict) of `run_dir`'s latest checkpoint, or None for a
    fresh run (no checkpoint)."""
    return _latest_meta(run_dir).get("config", {}).get("model")


def _keep_codes_hint(recorded: str, role: str) -> str:
    return f"Pass tokenizer=<the run dir of {recorded}> (a copy of it will do), or " + (
        "another run_dir to start afresh." if role == "run_dir" else "init= another run."
    )


def refuse_new_tokenizer(tokenizer: str, runs: list[tuple[str, str]]) -> None:
    """Before a tokenizer is trained into the empty dir `tokenizer`: refuse if any (run, role)
    already holds a model of another tokenizer's codes (a new tokenizer's codes are new
    pictures), rather than train for minutes and refuse afterwards."""
    for run, role in runs:
        recorded = recorded_tokenizer(run)
        if recorded:
            raise ConfigError(
                f"{role}={run} was trained on the codes of tokenizer {recorded}, but this job's "
                f"tokenizer dir {tokenizer} holds no checkpoint, so it would train a new "
                f"tokenizer whose codes mean other pictures. " + _keep_codes_hint(recorded, role)
            )


def check_same_tokenizer(run: str | Path, tokenizer_step: Path, role: str) -> None:
    """Refuse a GR-2 checkpoint in `run` (a run dir or step dir) whose codes came from another
    tokenizer than this job's: another tokenizer's code 17 is another picture, so resuming or
    fine-tuning on it would silently start over. Where the recorded step dir is gone (rotated by
    keep_checkpoints, moved), the recorded weights hash decides; a checkpoint from before the
    hash was recorded is trusted with a warning."""
    metadata = _latest_meta(run).get("metadata", {})
    recorded = metadata.get("tokenizer") or None
    if not recorded:
        return
    if not Path(recorded).is_dir():  # moved or deleted: compare the weights' hash instead
        digest = metadata.get("tokenizer_sha256")
        if digest is None:
            print(
                f"warning: {role}={run} records tokenizer {recorded}, which no longer exists "
                f"(and no weights hash); trusting that {tokenizer_step} is the same tokenizer",
                file=sys.stderr,
            )
            return
        if checkpoint.arrays_digest(tokenizer_step) != digest:
            raise ConfigError(
                f"{role}={run} was trained on the codes of tokenizer {recorded} (gone; weights "
                f"sha256 {digest[:12]}), and this job's tokenizer {tokenizer_step} has other "
                "weights: another tokenizer's codes mean other pictures. "
                + _keep_codes_hint(recorded, role)
            )
        return
    if not checkpoint.same_checkpoint(recorded, tokenizer_step):
        raise ConfigError(
            f"{role}={run} was trained on the codes of tokenizer {recorded}, but this job's "
            f"tokenizer is {tokenizer_step}; another tokenizer's codes mean other pictures. "
            + _keep_codes_hint(recorded, role)
        )


def check_token_store(store: str, ds, tokenizer_step: Path) -> str:
    """A token store the user names (`token_store=`), refused unless it holds the codes of this
    tokenizer checkpoint (or a byte-equal copy) for every episode of the open dataset `ds` as it
    is now."""
    from gr2jax.tokenizer.store import built_from_these_episodes, read_store_meta

    where = f"token_store={store}"
    meta = read_store_meta(store)
    recorded = meta["tokenizer"]["checkpoint"]
    if not checkpoint.same_checkpoint(recorded, tokenizer_step):
        raise ConfigError(
            f"{where} holds the codes of tokenizer {recorded}, this job's tokenizer is "
            f"{tokenizer_step}: name that tokenizer (tokenizer=) or leave token_store= out"
        )
    if Path(meta["source"]).resolve() != Path(ds.path).resolve():
        raise ConfigError(
            f"{where} was built from {meta['source']}, this job's data is {ds.path}: the codes "
            "of another dataset (rebuild the store from this one, or leave token_store= out)"
        )
    lengths = ds.episode_lengths
    if not built_from_these_episodes(meta, lengths, ds.meta.get("fingerprint")):
        raise ConfigError(
            f"{where} has {meta['episodes']} episodes of lengths {meta['lengths'][:5]}..., "
            f"dataset {ds.path} now has {len(lengths)} of lengths {list(lengths[:5])}... (content "
            f"fingerprint then {meta.get('source_fingerprint')}, now {ds.meta.get('fingerprint')}"
            "): the dataset changed since the store was built; rebuild it"
        )
    return str(store)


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


def _samplers(ds, codes, model_cfg: GR2Config, cfg: JobConfig, *, data_fraction: float = 1.0):
    variants = getattr(cfg, "variants", "")
    keep = [i for i in range(len(ds)) if not variants or ds.record(i).get("variant") in variants]
    n = len(keep)
    n_val = min(cfg.val_episodes, max(n - 1, 0))
    if n - n_val < 1:
        which = f" of variants {variants}" if variants else ""
        raise ConfigError(f"{ds.path} has {n} episodes{which}; need at least one for training")
    per_episode = [{v: codes[v][i] for v in model_cfg.views} for i in range(len(ds))]
    episodes = dataset_episodes(ds, views=per_episode)
    train_idx = keep[: n - n_val]
    train_idx = train_idx[: max(1, int(round(len(train_idx) * data_fraction)))]
    val_idx = keep[n - n_val :] or train_idx[:1]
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
    train_s, val_s, n_train = _samplers(
        ds, codes, model_cfg, cfg, data_fraction=getattr(cfg, "data_fraction", 1.0)
    )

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
        plots.record_predictions(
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
