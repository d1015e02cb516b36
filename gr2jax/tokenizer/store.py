"""The token store: a whole dataset encoded once, so training never runs the tokenizer.

Layout (written to a temporary sibling directory, renamed into place when complete):

    out_dir/
      meta.json                     tokenizer checkpoint path, step and config; views, shapes
      <view>/episode_000000.npy     uint16 [T, h, w] codes of every frame of the episode
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from gr2jax.checkpoint import replace_dir
from gr2jax.config import ConfigError, to_dict
from gr2jax.errors import check_folder
from gr2jax.locks import exclusive
from gr2jax.tokenizer.checkpoints import Tokenizer, load_tokenizer
from gr2jax.tokenizer.data import DataError, dataset_views, is_synthetic, iter_episodes
from gr2jax.tokenizer.model import check_frame_shape, encode
from gr2jax.tokenizer.report import _padded

STORE_FORMAT = 1


def episode_file(view: str, index: int) -> str:
    return f"{view}/episode_{index:06d}.npy"


def token_store_path(data: str | Path, tokenizer_step: str | Path) -> Path:
    """Where `data`'s codes under one tokenizer checkpoint live: beside the dataset, named for
    the tokenizer run, its step and a hash of the run's path. One store per checkpoint, so
    switching between tokenizers on one corpus (comparing them) neither rebuilds nor deletes
    another's store. Training finds a store here by itself (gr2jax/train/pipeline.py)."""
    step = Path(tokenizer_step).resolve()
    tag = hashlib.sha1(str(step.parent).encode()).hexdigest()[:6]
    return Path(f"{Path(data)}_tokens_{step.parent.name}_{step.name}_{tag}")


def default_encode_batch() -> int:
    """Frames per encode call: a GPU runs 4,096 at once (packed across episodes), a CPU 256."""
    return 256 if jax.default_backend() == "cpu" else 4096


def built_from_these_episodes(store_meta: dict, lengths, fingerprint: str | None = None) -> bool:
    """Whether a token store was built from the dataset as it is now: its recorded episode
    lengths are `lengths` and, where both are known, its recorded source fingerprint is the
    dataset's content `fingerprint` (a dataset regenerated at the same path with equal lengths
    has other episodes, so the store's codes are stale)."""
    if [int(n) for n in store_meta["lengths"]] != [int(n) for n in lengths]:
        return False
    had = store_meta.get("source_fingerprint")
    return had is None or fingerprint is None or had == fingerprint


def ensure_token_store(
    data: str, tokenizer, tokenizer_step: Path, lengths, fingerprint: str | None = None
) -> str:
    """The token store of `data` under this tokenizer checkpoint, built if it is missing, holds
    other codes, or was built from the dataset as it was before (its episode `lengths` or its
    content `fingerprint` differ): a dataset regenerated at the same path must not keep the old
    codes."""
    out = token_store_path(data, tokenizer_step)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Checked, removed and rebuilt under the store's lock: another job building the same store
    # meanwhile is refused (exit 2) instead of finding it half removed.
    with exclusive(out, "tokenisation", option="data"):
        meta = None
        if out.exists():
            try:
                meta = read_store_meta(out)
            except DataError as e:  # ours (the automatic path, by its name): rebuilt
                print(f"{e}: rebuilding it", file=sys.stderr)
                shutil.rmtree(out)  # torn or foreign: the overwrite below would refuse it
        if meta is not None and meta["tokenizer"]["checkpoint"] == str(tokenizer_step):
            if built_from_these_episodes(meta, lengths, fingerprint):
                return str(out)
            print(
                f"note: {data} changed since its token store {out} was built "
                f"({meta['episodes']} episodes then, {len(lengths)} now; contents "
                f"{'equal' if meta.get('source_fingerprint') == fingerprint else 'differ'}): "
                "rebuilding it",
                file=sys.stderr,
            )
        _tokenize_locked(data, tokenizer, out, (), default_encode_batch(), True, True)
    return str(out)


def _source_fingerprint(source) -> str | None:
    """The content fingerprint in a dataset's meta.json (None for other frame sources)."""
    try:
        return json.loads((Path(source) / "meta.json").read_text()).get("fingerprint")
    except (OSError, ValueError, AttributeError, TypeError):
        return None


def tokenize_dataset(
    source: str,
    tokenizer: str | Path | Tokenizer,
    out_dir: str | Path,
    *,
    views: tuple[str, ...] | list[str] = (),
    batch: int = 256,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Encode every frame of every episode of `source` with `tokenizer`; returns out_dir.

    views: default all views the tokenizer knows (a per-view tokenizer needs the views it has).
    """
    out_dir = Path(out_dir)
    check_folder(out_dir, "out")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with exclusive(out_dir, "tokenisation", option="out"):
        return _tokenize_locked(source, tokenizer, out_dir, views, batch, overwrite, progress)


def _tokenize_locked(source, tokenizer, out_dir: Path, views, batch, overwrite, progress) -> Path:
    """tokenize_dataset's work, its caller holding out_dir's lock."""
    tok = tokenizer if isinstance(tokenizer, Tokenizer) else load_tokenizer(tokenizer)
    if out_dir.exists():
        if not overwrite:
            raise FileExistsError(
                f"token store {out_dir} exists; pass overwrite=true to replace it"
            )
        check_replaceable(out_dir, source, tok.path)
    views = store_views(tok, dataset_views(source), views)
    return _write_store(tok, source, out_dir, views, batch, progress)


def _write_store(tok, source, out_dir: Path, views, batch: int, progress: bool) -> Path:
    writer = TokenStoreWriter(tok, out_dir, source, views, batch=batch)
    try:
        bar = tqdm(desc="tokenize", unit="episode", disable=not progress)
        for index, episode in iter_episodes(source, views):
            writer.add(index, episode, where=f"{source} episode {index}")
            bar.update(1)
        bar.close()
        writer.finalize()
    except BaseException:
        writer.abort()
        raise
    return out_dir


def store_views(tok: Tokenizer, available, views=()) -> list[str]:
    """The views a store of this tokenizer holds: those asked for, else every view the
    tokenizer knows that the data has (else all the data's); a per-view tokenizer encodes only
    its own views."""
    views = list(views) or [v for v in tok.cfg.views if v in available] or list(available)
    if not tok.cfg.shared_views:
        unknown = [v for v in views if v not in tok.cfg.views]
        if unknown:
            raise ConfigError(
                f"views: the per-view tokenizer has no model for view(s) {unknown}; it has "
                f"{list(tok.cfg.views)}"
            )
    return views


class TokenStoreWriter:
    """A token store written episode by episode, as its dataset is read or generated.

    Codes go into `staging` (default a fresh temporary sibling of out_dir) and `finalize`
    renames it into place with its meta.json; `sync` puts the codes of every added episode on
    disk (call it before recording progress: a generation resumed after a crash keeps the
    codes of the episodes it keeps, `keep_first`). Frames are packed across episodes into
    full encoder calls (`PackedEncoder`)."""

    def __init__(
        self, tok: Tokenizer, out_dir, source, views, *, batch=256, staging=None, images=None
    ):
        self.tok, self.out_dir, self.source = tok, Path(out_dir), source
        self.views = list(views)
        if staging is None:
            prefix = f".tmp_{self.out_dir.name}_"
            staging = tempfile.mkdtemp(prefix=prefix, dir=self.out_dir.parent)
        self.staging = Path(staging)
        for v in self.views:
            (self.staging / v).mkdir(parents=True, exist_ok=True)
        self.packers = {v: PackedEncoder(tok, v, batch) for v in self.views}
        self.lengths: dict[int, int] = {}
        self.images: dict[str, list[int]] = dict(images or {})  # view -> [H, W] of its frames

    def add(self, index: int, frames, where: str = "") -> None:
        """frames: {view: uint8 [T, H, W, 3]} of episode `index` (every view of the store)."""
        for v in self.views:
            try:
                check_frame_shape(frames[v].shape, self.tok.cfg)
            except DataError as e:
                raise DataError(f"{where or f'episode {index}'} view {v!r}: {e}") from None
            self.images[v] = list(frames[v].shape[1:3])
            self._save(v, self.packers[v].add(index, frames[v]))
        self.lengths[index] = int(len(frames[self.views[0]]))

    def add_codes(self, index: int, codes) -> None:
        """codes: {view: uint16 [T, h, w]} of episode `index`, encoded already (on the device
        that rendered it: gr2jax/data/generate.py frame_encoder)."""
        lengths = {len(codes[v]) for v in self.views}
        if len(lengths) != 1:
            raise DataError(f"episode {index}: its views' codes have lengths {sorted(lengths)}")
        for v in self.views:
            self._save(v, [(index, np.asarray(codes[v], np.uint16))])
        self.lengths[index] = lengths.pop()

    def sync(self) -> None:
        for v, packer in self.packers.items():
            self._save(v, packer.flush())

    def keep_first(self, count: int) -> list[int]:
        """Resuming into an existing staging dir: codes of episodes >= count are deleted (their
        episodes were dropped); returns the episodes < count whose codes are missing."""
        for v in self.views:
            for f in (self.staging / v).glob("episode_*.npy"):
                if int(f.stem.split("_")[1]) >= count:
                    f.unlink()
        missing = []
        for i in range(count):
            files = [self.staging / episode_file(v, i) for v in self.views]
            if all(f.is_file() for f in files):
                self.lengths[i] = int(np.load(files[0], mmap_mode="r").shape[0])
            else:
                missing.append(i)
        return missing

    def finalize(self, fingerprint: str | None = None) -> Path:
        """Write meta.json (`fingerprint`: the source dataset's content fingerprint, default
        read from its meta.json) and rename the store into place."""
        self.sync()
        n = len(self.lengths)
        if sorted(self.lengths) != list(range(n)):
            raise DataError(
                f"{self.staging}: codes of episodes {sorted(self.lengths)[:5]}... "
                f"are not 0..{n - 1}; rebuild the token store"
            )
        codes = {v: list(p.code_shape) for v, p in self.packers.items() if p.code_shape}
        for v in self.views:
            if v not in codes:  # resumed with nothing new to encode: read a saved file
                codes[v] = list(np.load(self.staging / episode_file(v, 0), mmap_mode="r").shape[1:])
        images = {v: self.images.get(v, []) for v in self.views}
        tok, source = self.tok, self.source
        meta = {
            "format": STORE_FORMAT,
            # Absolute, so that a job run from another directory can check it (token_store=).
            "source": str(source) if is_synthetic(str(source)) else str(Path(source).resolve()),
            "tokenizer": {
                "checkpoint": tok.path,
                "step": tok.step,
                "config": to_dict(tok.cfg),
                "codebook_size": tok.cfg.codebook_size,
            },
            "views": {v: {"image": images[v], "codes": codes[v]} for v in self.views},
            "source_fingerprint": fingerprint or _source_fingerprint(source),
            "episodes": n,
            "lengths": [self.lengths[i] for i in range(n)],
            "dtype": "uint16",
            "files": "<view>/episode_XXXXXX.npy",
        }
        (self.staging / "meta.json").write_text(json.dumps(meta, indent=1))
        replace_dir(self.staging, self.out_dir)  # an old store goes only once this is in place
        return self.out_dir

    def abort(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def _save(self, view: str, done) -> None:
        for index, codes in done:
            np.save(self.staging / episode_file(view, index), codes)


class PackedEncoder:
    """Encodes the frames of many episodes of one view in full batches of one shape.

    An episode of ~100 frames encoded alone is one small call (padded, synchronous); here frames
    are packed across episodes into calls of exactly `batch` frames (the last one padded), so
    the device runs full batches, compiles once, and encodes one batch while the host reads the
    next episode. `add` and `flush` return the episodes whose codes are complete, in order."""

    def __init__(self, tok: Tokenizer, view: str, batch: int):
        self.tok, self.view, self.batch = tok, view, batch
        self.frames: list[np.ndarray] = []  # frames not yet sent, in order
        self.queued = 0  # their count
        self.owners: list[tuple[int, int]] = []  # (episode, frames) of every frame not yet back
        self.in_flight = None  # (device codes, number of real frames) of the last call
        self.parts: list[np.ndarray] = []  # codes back but not yet cut into episodes
        self.code_shape: tuple[int, ...] = ()

    def add(self, index: int, frames: np.ndarray) -> list[tuple[int, np.ndarray]]:
        self.frames.append(frames)
        self.queued += len(frames)
        self.owners.append((index, len(frames)))
        done = []
        while self.queued >= self.batch:
            done += self._send(self.batch)
        return done

    def flush(self) -> list[tuple[int, np.ndarray]]:
        done = self._send(self.queued) if self.queued else []
        return done + self._collect()

    def _send(self, n: int) -> list[tuple[int, np.ndarray]]:
        flat = np.concatenate(self.frames) if len(self.frames) > 1 else self.frames[0]
        take, rest = flat[:n], flat[n:]
        self.frames, self.queued = ([rest] if len(rest) else []), len(rest)
        # A partial call (a flush) is padded to the full batch: one compiled shape, although
        # a generation flushes after every chunk (a power-of-two size per flush compiled up
        # to 12 programs at 4,096; the padding costs at most one batch's encode per flush).
        x = _padded(take, self.batch)
        codes = encode(self.tok.params, jnp.asarray(x), self.tok.cfg, self.view)
        done = self._collect()  # the previous call's codes, while this one runs
        self.in_flight = (codes, n)
        return done

    def _collect(self) -> list[tuple[int, np.ndarray]]:
        if self.in_flight is None:
            return []
        codes, n = self.in_flight
        self.in_flight = None
        self.parts.append(np.asarray(codes)[:n])
        have = sum(len(p) for p in self.parts)
        done = []
        while self.owners and self.owners[0][1] <= have:
            index, length = self.owners.pop(0)
            flat = np.concatenate(self.parts) if len(self.parts) > 1 else self.parts[0]
            done.append((index, flat[:length]))
            self.parts, have = [flat[length:]], have - length
            self.code_shape = flat.shape[1:]
        return done


def check_replaceable(out_dir: Path, source: str, checkpoint: str | Path) -> None:
    """overwrite=true deletes out_dir: only an old token store, never the dataset, the
    tokenizer checkpoint or a folder holding either (a mistyped out=)."""
    out = out_dir.resolve()
    for name, path in (("data", source), ("checkpoint", checkpoint)):
        if is_synthetic(str(path)):
            continue
        path = Path(path).resolve()
        if out == path or out in path.parents:
            raise ConfigError(f"out={out_dir} is or holds {name}={path}: it would be deleted")
    if not looks_like_token_store(out_dir):
        raise ConfigError(
            f"out={out_dir} exists and is not a token store; overwrite=true replaces only a "
            "token store (name a new out=)"
        )


def looks_like_token_store(path: Path) -> bool:
    """Whether `path` was written as a token store, readable by this version or not: its
    meta.json names a format and a tokenizer, or (torn, an older format) it sits beside
    <view>/episode_*.npy files. What overwrite=true may delete."""
    try:
        meta = json.loads((path / "meta.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        meta = None
    if isinstance(meta, dict):
        return "format" in meta and "tokenizer" in meta
    return any(path.glob("*/episode_*.npy"))


# What every token store's meta.json holds (and what readers index without a check).
STORE_KEYS = ("format", "source", "tokenizer", "views", "episodes", "lengths")


def read_store_meta(path: str | Path) -> dict:
    """A token store's meta.json, checked: a DataError names the path and what is missing or
    malformed (a dataset dir, a checkpoint, a truncated file) instead of a KeyError later."""
    meta_file = Path(path) / "meta.json"
    if not meta_file.is_file():
        raise DataError(
            f"{path} is not a token store ({meta_file} is missing; build one with "
            "experiments/tokenize_dataset.py)"
        )
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(f"{meta_file}: not readable JSON ({e}); rebuild the token store") from None
    missing = [k for k in STORE_KEYS if not isinstance(meta, dict) or k not in meta]
    if (
        missing
        or not isinstance(meta.get("tokenizer"), dict)
        or "checkpoint" not in meta.get("tokenizer")
    ):
        raise DataError(
            f"{meta_file} is not a token store's meta.json (missing "
            f"{', '.join(missing) or 'tokenizer.checkpoint'}); expected the keys "
            f"{', '.join(STORE_KEYS)} that experiments/tokenize_dataset.py writes"
        )
    if meta["format"] != STORE_FORMAT:
        raise DataError(
            f"{meta_file}: token store format {meta['format']}, this version reads "
            f"{STORE_FORMAT}; rebuild it"
        )
    return meta


def load_token_store(path: str | Path) -> tuple[dict, dict[str, list[np.ndarray]]]:
    """(meta, {view: [uint16 [T, h, w] per episode]}) - memory-mapped."""
    path = Path(path)
    meta = read_store_meta(path)
    codes = {
        v: [_load_codes(path / episode_file(v, i)) for i in range(meta["episodes"])]
        for v in meta["views"]
    }
    return meta, codes


def _load_codes(file: Path) -> np.ndarray:
    """One episode's codes (read whole: ~50 KB per view for 100 steps, and a memory map holds
    its file open: 20k episodes' maps exhausted a GPU host's 65,536 descriptors); a missing,
    truncated or foreign file is a DataError naming it (exit 2), not numpy's own exception."""
    try:
        return np.load(file)
    except (OSError, ValueError, EOFError) as e:
        raise DataError(
            f"{file}: not a readable codes file ({e}); the token store is damaged: rebuild it "
            "(delete the store; training rebuilds it) or restore the copy"
        ) from None
