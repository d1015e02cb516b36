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

import jax
import numpy as np

from gr2jax import checkpoint, optim
from gr2jax.config import (
    ConfigError,
    describe_fields,
    get_preset,
    to_dict,
)
from gr2jax.data.stats import STATS_OF, episodes_stats
from gr2jax.data.store import open_dataset
from gr2jax.data.windows import WindowConfig, WindowSampler, dataset_episodes
from gr2jax.errors import PAUSED_EXIT_STATUS, check_folder, report_errors
from gr2jax.locks import exclusive
from gr2jax.model import GR2Config, finetune_loss, init_params, pretrain_loss, transfer_pretrained
from gr2jax.nn.attention import check_cudnn
from gr2jax.parallel import DATA_AXIS, check_divisible
from gr2jax.text.table import text_hashes
from gr2jax.train import plots, predictions
from gr2jax.train.batches import model_batch
from gr2jax.train.job_config import (  # noqa: F401
    FinetuneConfig,
    JobConfig,
    PretrainConfig,
    episode_choice,
    job_overrides,
)
from gr2jax.train.loop import LoopConfig, run_training
from gr2jax.train.model_setup import (  # noqa: F401  (re-exported: callers import them here)
    auto_code_patch,
    grid_notice,
    model_config,
)
from gr2jax.train.provenance import (  # noqa: F401  (re-exported: callers import them here)
    CONTENT_PREFIX,
    JOB_MODEL_FIELDS,
    SHARED_FIELDS,
    check_pretrained_compatible,
    check_same_dataset,
    check_same_schedule,
    check_same_subset,
    check_same_tokenizer,
    check_token_store,
    dataset_fingerprint,
    delta_t_notice,
    pretrained_config,
    recorded_tokenizer,
    refuse_new_tokenizer,
    saved_run_model,
)
from gr2jax.train.steps import init_train_state, make_eval_step, make_train_step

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

    check_folder(cfg.tokenizer, "tokenizer")  # a file: not a tokenizer to train there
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


def variant_episodes(ds, variants: str) -> list[int]:
    """The indices of the episodes of `variants` (e.g. "ABC"; all when empty), in order."""
    return [i for i in range(len(ds)) if not variants or ds.record(i).get("variant") in variants]


def split_episodes(ds, cfg: JobConfig, data_fraction: float = 1.0) -> tuple[list, list]:
    """(train, validation) episode indices, sorted: of the episodes of `cfg.variants` (all
    when empty), `val_episodes` held out at random by one fixed draw (the same for every seed
    and subset: arms of a comparison share it; not the last ones written, which a generation's
    order makes mostly chain subtasks), and of the rest a `data_fraction` drawn at random by
    `subset_seed` (all of them at 1)."""
    choice = episode_choice(cfg)
    variants = choice.variants
    keep = variant_episodes(ds, variants)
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
        rng = np.random.default_rng([choice.subset_seed, SUBSET_STREAM])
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


def training_stats(ds, run_dir: str | Path, variants: str = "") -> dict:
    """The state and action stats a fine-tune normalises with (and saves in its checkpoints).

    A run that resumes keeps its own, from its latest checkpoint: a dataset regenerated or
    re-statted in between must not change the inputs' scale mid-run. A new run takes the
    dataset's, its angle dims given circular stats where meta.json predates them
    (`Dataset.normalization_stats`), with a note saying so; or, trained on some of the
    dataset's variants only (`variants`, e.g. "ABC" for CALVIN's ABC -> D), the stats of
    those variants' episodes, so nothing of the held-out variant's scale leaks into training.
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
    keep = variant_episodes(ds, variants)
    if len(keep) < len(ds):
        return variant_stats(ds, keep, variants)
    stats, upgraded = ds.normalization_stats()
    for name in upgraded:
        print(
            f"note: {ds.path}/meta.json's {name} stats predate the wrapped euler angles; "
            "their circular mean and wrapped std were computed now (regenerate the dataset "
            "to store them)",
            file=sys.stderr,
        )
    return stats


def variant_stats(ds, keep: list[int], variants: str) -> dict:
    """The normalisation stats of the episodes `keep` (those of `variants`) alone
    (data/stats.py, as a dataset's own are computed), their vectors read once into memory."""
    if not keep:
        raise ConfigError(f"variants={variants!r}: {ds.path} has no episode of them")
    vectors = {n: [np.array(ds.episode(i, mmap=True)[n]) for i in keep] for n in STATS_OF}
    print(
        f"note: normalisation stats of the {len(keep)} episodes of variants {variants} "
        f"(not of all {len(ds)} in {ds.path})",
        file=sys.stderr,
    )
    return episodes_stats(lambda name: iter(vectors[name]))


def _run(cfg: JobConfig, *, finetune: bool) -> dict:
    get_preset("gr2", cfg.preset)  # unknown preset: refuse before any work
    bb = cfg.model_preset().backbone
    if bb.attention == "cudnn":
        check_cudnn(bb.dtype)  # a CUDA GPU: refused here, not at the first traced step
    ndev = cfg.num_devices or jax.device_count()
    check_divisible(cfg.batch_size, ndev)
    # The run's only writer from here (gr2jax/locks.py), before a tokenizer, a token store or
    # the text table is built for it: a second job on this run_dir is refused at once.
    with exclusive(cfg.run_dir, "training run", option="run_dir"):
        return _run_stages(cfg, finetune=finetune)


def _run_stages(cfg: JobConfig, *, finetune: bool) -> dict:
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
    choice = episode_choice(cfg)
    if finetune and choice.init:
        pre_config = pretrained_config(choice.init)
        pre_model = pre_config["model"]
        notice = delta_t_notice(pre_config.get("job", {}), cfg)
        if notice:
            print(notice, file=sys.stderr)
        runs.append((choice.init, "init"))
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
        check_pretrained_compatible(pre_model, model_cfg, choice.init)
    notice = grid_notice(cfg, model_cfg)
    if notice:
        print(notice, file=sys.stderr)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    text_table = _text_table(ds, run_dir)
    stats = training_stats(ds, run_dir, choice.variants) if finetune else None
    fraction = choice.data_fraction
    split = split_episodes(ds, cfg, fraction)
    subset = subset_record(split[0], fraction, choice.subset_seed)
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
        pre, _ = checkpoint.restore(choice.init)
        params = transfer_pretrained(params, jax.tree.map(np.asarray, pre["params"]))
        if choice.freeze_backbone:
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
    out = run_training(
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
        preset = next((a[len("preset=") :] for a in argv if a.startswith("preset=")), None)
        preset = preset or config.preset
        print(f"{noun}: key=value overrides of {type(config).__name__} (defaults shown)\n")
        print(describe_fields(config))
        print(f"\nmodel.<key>=value: the GR2Config of preset {preset!r}, as it stands\n")
        print(describe_fields(get_preset("gr2", preset), "model."))
        return 0
    cfg = job_overrides(config, argv)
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
