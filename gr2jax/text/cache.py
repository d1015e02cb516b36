"""Instruction embeddings computed once and cached in an .npz file.

The cache is keyed by a SHA-256 over the texts (in order), the weights file and tokenizer.json
(their contents, hashed once per process and file version), and the encoder's settings. A cache
whose key differs (other texts, other weights), or that cannot be read, is stale: the embeddings are
recomputed and the file is replaced atomically (written to a temporary file, then renamed).

File layout: ``key`` (str), ``texts`` [N] (str), ``embeddings`` [N, 384] float32,
``weights_sha256`` (str), ``format`` (int).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from gr2jax.text.minilm import (
    EMBED_DIM,
    TOKENIZER_FILE,
    WEIGHTS_FILE,
    _check_texts,
    default_encoder,
    embed_sentences,
    load_text_encoder,
    read_config,
    resolve_model_dir,
)

CACHE_FORMAT = 1
_FILE_HASHES: dict[tuple[str, int, int], str] = {}


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, memoised per (path, size, mtime) for this process."""
    path = Path(path).resolve()
    stat = path.stat()
    memo_key = (str(path), stat.st_size, stat.st_mtime_ns)
    if memo_key not in _FILE_HASHES:
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
        _FILE_HASHES[memo_key] = digest.hexdigest()
    return _FILE_HASHES[memo_key]


def cache_key(texts: Sequence[str], path: str | Path | None = None) -> str:
    """The key a cache of `texts` embedded with the MiniLM at `path` (None: the package) has."""
    model_dir = resolve_model_dir(path)
    config = read_config(model_dir)
    blob = json.dumps(
        {
            "format": CACHE_FORMAT,
            "weights_sha256": file_sha256(model_dir / WEIGHTS_FILE),
            "tokenizer_sha256": file_sha256(model_dir / TOKENIZER_FILE),
            "max_seq_length": config.max_seq_length,
            "texts": list(texts),
        },
        ensure_ascii=False,
    )
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def _read_cache(cache_path: Path, key: str, n: int) -> np.ndarray | None:
    """The cached embeddings if the file exists, reads, and matches `key`; else None."""
    if not cache_path.exists():
        return None
    try:
        with np.load(cache_path, allow_pickle=False) as data:
            stored_key = str(data["key"])
            embeddings = np.asarray(data["embeddings"], np.float32)
    except Exception as err:  # a truncated or foreign file: recompute rather than fail
        warnings.warn(
            f"instruction-embedding cache {cache_path} is unreadable ({err}); recomputing it",
            stacklevel=3,
        )
        return None
    if stored_key != key or embeddings.shape != (n, EMBED_DIM):
        return None
    return embeddings


def _write_cache(
    cache_path: Path, key: str, texts: list[str], embeddings: np.ndarray, weights_sha256: str
) -> None:
    cache_path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=cache_path.name + ".", suffix=".tmp", dir=cache_path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(
                f,
                key=np.array(key),
                texts=np.array(texts, dtype=str),
                embeddings=embeddings.astype(np.float32),
                weights_sha256=np.array(weights_sha256),
                format=np.array(CACHE_FORMAT),
            )
        os.replace(tmp, cache_path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def embed_instructions_cached(
    texts: Sequence[str],
    cache_path: str | Path,
    *,
    encoder=None,
    path: str | Path | None = None,
) -> np.ndarray:
    """Embeddings of `texts` -> np.ndarray [N, 384] float32, read from `cache_path` when fresh.

    `path` names the MiniLM files (None: the installed package) and so the weights in the key;
    `encoder` (params, tokenizer), if given, must be the one loaded from `path`; without it the
    encoder is loaded only when the cache is stale. Repeated texts are embedded once.
    """
    texts = _check_texts(texts)
    cache_path = Path(cache_path)
    key = cache_key(texts, path)
    cached = _read_cache(cache_path, key, len(texts))
    if cached is not None:
        return cached
    if encoder is None:
        encoder = default_encoder() if path is None else load_text_encoder(path)
    unique = list(dict.fromkeys(texts))
    unique_emb = embed_sentences(unique, encoder) if unique else np.zeros((0, EMBED_DIM))
    row = {text: i for i, text in enumerate(unique)}
    embeddings = np.asarray(unique_emb, np.float32)[[row[t] for t in texts]].reshape(-1, EMBED_DIM)
    weights_sha256 = file_sha256(resolve_model_dir(path) / WEIGHTS_FILE)
    _write_cache(cache_path, key, texts, embeddings, weights_sha256)
    return embeddings
