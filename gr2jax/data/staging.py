"""A generation's staging: the dataset written aside as <out>.partial with its resume record
(<out>.progress.json: the rollouts written, the episodes it vouches for), and the token store
built in the same pass (tokenizer=), staged and resumed with it. gr2jax/data/generate.py
writes through them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from gr2jax.config import ConfigError
from gr2jax.data.datagen_config import CAMERAS, PROGRESS_SUFFIX, DataConfig, GenerationError
from gr2jax.data.store import (
    EPISODES,
    META,
    DatasetError,
    _episode_name,
    open_dataset,
    read_json_object,
)
from gr2jax.data.writer import DatasetWriter


class _CodedWriter:
    """A DatasetWriter whose every episode's codes (encoded on the device, `frame_encoder`) go
    to a token store's writer; the dataset gets the frames the episode came with, if any."""

    def __init__(self, writer: DatasetWriter, codes):
        self.writer, self.codes = writer, codes

    def add_episode(self, *, frames, codes, **episode) -> int:
        length = len(next(iter(codes.values())))
        index = self.writer.add_episode(frames=frames, length=length, **episode)
        self.codes.add_codes(index, codes)
        return index


def _load_tokenizer(tokenizer):
    """The tokenizer of tokenizer= (a bad path is one clear line before anything is written)."""
    from gr2jax.tokenizer.checkpoints import load_tokenizer

    return load_tokenizer(tokenizer)


def _open_codes(tok, path: Path, cfg: DataConfig, writer: DatasetWriter, say):
    """The token store built in the same pass (tokenizer=): staged beside the dataset's own
    staging as <store>.partial and resumed with it, its episodes those the dataset keeps."""
    from gr2jax.tokenizer.store import (
        TokenStoreWriter,
        default_encode_batch,
        store_views,
        token_store_path,
    )

    out = token_store_path(path, tok.path)
    views = store_views(tok, CAMERAS)
    size = [cfg.image_size, cfg.image_size]
    codes = TokenStoreWriter(
        tok,
        out,
        path,
        views,
        batch=default_encode_batch(),
        staging=out.with_name(out.name + ".partial"),
        images={v: size for v in views},
    )
    missing = codes.keep_first(writer.num_episodes)
    if missing:  # written, not yet encoded when the last run stopped: encode them from disk
        say(f"{out.name}: encoding {len(missing)} episodes the last run left without codes")
    for i in missing:
        episode = writer.staging / EPISODES / _episode_name(i)
        if not (episode / f"frames_{views[0]}.npy").is_file():
            raise GenerationError(
                f"{episode} has no codes and was written without frames (frames="
                f"{cfg.frames}): run the same command with overwrite=true to generate it again"
            )
        codes.add(i, {v: np.load(episode / f"frames_{v}.npy") for v in views})
    return codes


def _ensure_codes(tok, path: Path) -> Path:
    """A skipped (finalized) dataset's token store under `tok`, built from its frames unless it
    is there already."""
    from gr2jax.tokenizer.store import ensure_token_store

    ds = open_dataset(path)
    fingerprint = ds.meta.get("fingerprint")
    return Path(ensure_token_store(str(path), tok, Path(tok.path), ds.episode_lengths, fingerprint))


def _progress_file(path: Path) -> Path:
    return path.with_name(path.name + PROGRESS_SUFFIX)


def _read_progress(progress_file: Path) -> dict | None:
    """The resume record of a staging write; None (start the staging again) where it is missing
    or was torn by a kill: it is ours, and the episodes it vouched for are rewritten."""
    try:
        stored = json.loads(progress_file.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return stored if isinstance(stored, dict) and isinstance(stored.get("episodes"), int) else None


def _open_writer(path: Path, template: dict, h: str, overwrite: bool, say) -> tuple:
    """(writer, progress) for a fresh or resumed write; (None, dataset) when skipping."""
    progress_file = _progress_file(path)
    if (path / META).is_file() and not overwrite:  # overwrite=true replaces even a damaged one
        meta = read_json_object(path / META, "dataset meta.json")  # damaged: named, no traceback
        if meta.get("info", {}).get("config_hash") == h:
            progress_file.unlink(missing_ok=True)
            return None, open_dataset(path)
        raise ConfigError(
            f"{path} holds a dataset of another config (hash "
            f"{meta.get('info', {}).get('config_hash')}, this one {h}); pass overwrite=true "
            "or choose another out="
        )
    staging = path.with_name(path.name + ".partial")
    progress = {"config_hash": h, "done": [], "episodes": 0, "counters": {}}
    if staging.is_dir() and not overwrite:
        stored = _read_progress(progress_file)
        if stored is not None and stored.get("config_hash") == h:
            episodes = staging / "episodes"
            for d in episodes.iterdir() if episodes.is_dir() else ():
                if d.name.isdigit() and int(d.name) >= stored["episodes"]:
                    shutil.rmtree(d)  # written by a rollout that had not finished
            try:
                writer = DatasetWriter(path, template, resume=True)
                say(f"resuming {path}: {len(stored['done'])} rollouts already written")
                return writer, stored
            except DatasetError:
                pass
        say(f"discarding an unfinished write of another config in {staging}")
    writer = DatasetWriter(path, template, overwrite=True)
    progress_file.write_text(json.dumps(progress))
    return writer, progress


def _save_progress(path: Path, progress: dict) -> None:
    f = _progress_file(path)
    tmp = f.with_name(f.name + ".tmp")
    tmp.write_text(json.dumps(progress))
    tmp.replace(f)
