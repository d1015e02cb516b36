"""Provenance: a run, its tokenizer, its token store and its dataset belong together.

Each check is one function that refuses, in one line naming what differs and what to pass, a
job whose parts do not match what its checkpoint records: resuming on another dataset (by its
content fingerprint), on another tokenizer's codes (by path, else by the weights' hash), with a
token store of other episodes, on another subset of training episodes, or with another batch
size, learning rate or seed than the run was trained with (`allow_config_change=true` lets a
run go on with new ones); and a fine-tune whose pre-trained checkpoint is not a GR-2 one, or
whose model could not take its weights.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

from gr2jax import checkpoint
from gr2jax.config import ConfigError, to_dict, weight_config
from gr2jax.model import GR2Config

# The training options a resumed run keeps: changed, the run continues as another experiment
# (a new batch size or learning rate changes what the schedule and the optimizer state mean,
# a new seed another data order) under the first one's name.
SCHEDULE_FIELDS = ("batch_size", "lr", "seed")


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


def check_same_schedule(run_dir: str | Path, job: dict, allow_change: bool = False) -> None:
    """Resuming `run_dir` with another batch_size, lr or seed than its latest checkpoint's job
    config is refused (one line, each field's saved and new value) unless `allow_change`; a
    fresh run, or a checkpoint that saved no job config, is not checked."""
    saved = _latest_meta(run_dir).get("config", {}).get("job", {})
    changed = [
        f"{k} {saved[k]!r} -> {job[k]!r}"
        for k in SCHEDULE_FIELDS
        if k in saved and saved[k] != job[k]
    ]
    if changed and not allow_change:
        raise ConfigError(
            f"run_dir={run_dir} was trained with other settings ({', '.join(changed)}): resuming "
            "would mix two runs under one name; name another run_dir=, use the saved values, or "
            "pass allow_config_change=true to go on with the new ones"
        )
    if changed:
        print(
            f"note: {run_dir} resumes with {', '.join(changed)} (allow_config_change=true)",
            file=sys.stderr,
        )


def check_same_subset(run_dir: str | Path, subset: dict) -> None:
    """Resuming `run_dir` on another set of training episodes than its checkpoint's (another
    data_fraction, subset_seed or val_episodes, or a dataset of another size) is refused: the
    run would go on as another data-size arm under the first one's name."""
    saved = _latest_meta(run_dir).get("metadata", {}).get("train_subset")
    if saved and saved.get("sha256") != subset["sha256"]:
        raise ConfigError(
            f"run_dir={run_dir} was trained on another set of episodes ({saved['episodes']} at "
            f"data_fraction={saved['fraction']}, subset_seed={saved['seed']}; now "
            f"{subset['episodes']} at data_fraction={subset['fraction']}, subset_seed="
            f"{subset['seed']}): name another run_dir= or use the saved settings"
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


def delta_t_notice(pre_job: dict, cfg) -> str | None:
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
