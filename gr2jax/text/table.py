"""The committed instruction-embedding table: every sim instruction's MiniLM embedding.

A GPU machine cannot carry the 83 MB MiniLM weights package, so the frozen encoder's outputs for
every instruction the simulated world uses (the training paraphrases and the held-out evaluation
phrasing of the 34 tasks, and the generic caption of unlabelled video) are committed once:

    python experiments/instruction_table.py          # rebuild the table (checkpoints/)
    python experiments/instruction_table.py check=true  # against the encoder (exit 1 if off)

File layout (safetensors): tensor ``embeddings`` float32 [N, 384] (unit rows, the order of
``texts``); metadata ``format``, ``texts`` (JSON list), ``text_sha256`` (JSON list, the sha256
of each text's UTF-8 bytes), ``encoder_weights_sha256`` and ``encoder_tokenizer_sha256`` (of the
package files the rows were computed with), ``encoder`` (its package name and version).

`instruction_embeddings(texts)` is what training and evaluation call: with the weights package
installed it computes (the encoder is the reference), without it it reads the table, and a text
missing from the table is one `TextNotInTableError` naming the text and the command that
rebuilds the table. New instructions are appended with `build_table(extra=...)`: rows of old
texts do not change, and a checkpoint records the hashes of the texts it used (`text_hashes`),
not the table's, so appending never invalidates a trained policy.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from gr2jax.checkpoint import SHIPPED_DIR
from gr2jax.errors import InputError
from gr2jax.text.minilm import (
    EMBED_DIM,
    PACKAGE,
    PACKAGE_VERSION,
    TOKENIZER_FILE,
    WEIGHTS_FILE,
    TextEncoderNotFoundError,
    _check_texts,
    default_encoder,
    embed_sentences,
    resolve_model_dir,
)

TABLE_FORMAT = 1
TABLE_FILE = "instruction_embeddings.safetensors"
REBUILD_COMMAND = "python experiments/instruction_table.py"
DEFAULT_TABLE = SHIPPED_DIR / TABLE_FILE


class TableError(InputError):
    """The table file is missing, unreadable or malformed."""


class TextNotInTableError(InputError):
    """A text without the encoder and without a row in the table."""


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def text_hashes(texts: Sequence[str]) -> list[str]:
    """What a checkpoint records of the instructions it trained on (order kept)."""
    return [text_sha256(t) for t in texts]


def sim_instructions() -> list[str]:
    """Every instruction the simulated world uses, in a fixed order: per task (CALVIN's order)
    its training paraphrases then its evaluation phrasing, then the generic video caption, then
    the evaluation settings' instructions that name other objects (appended: rows before them
    keep their place)."""
    from gr2jax.data.generate import GENERIC_CAPTION
    from gr2jax.sim.instructions import EVAL_INSTRUCTION, TRAIN_INSTRUCTIONS
    from gr2jax.sim.settings import all_eval_instructions
    from gr2jax.sim.task_catalog import TASK_NAMES

    texts = []
    for task in TASK_NAMES:
        texts += [*TRAIN_INSTRUCTIONS[task], EVAL_INSTRUCTION[task]]
    texts.append(GENERIC_CAPTION)
    texts += all_eval_instructions()
    return list(dict.fromkeys(texts))


class Table:
    """A loaded table: texts, their rows, and the encoder files they came from."""

    def __init__(self, texts: list[str], embeddings: np.ndarray, meta: dict, path: Path):
        self.texts, self.embeddings, self.meta, self.path = texts, embeddings, meta, path
        self.row = {t: i for i, t in enumerate(texts)}

    def lookup(self, texts: Sequence[str]) -> np.ndarray:
        """[N, 384] float32 rows of `texts`; the first missing text is a TextNotInTableError."""
        texts = _check_texts(texts)
        missing = [t for t in texts if t not in self.row]
        if missing:
            raise TextNotInTableError(
                f"instruction {missing[0]!r} is not in the embedding table {self.path} "
                f"({len(missing)} of {len(texts)} texts missing) and the MiniLM weights package "
                f"{PACKAGE} is not installed to compute it; on a machine with it, add the text "
                f"with `{REBUILD_COMMAND} --add TEXT` (or `make embeddings`) and bring the table"
            )
        idx = np.array([self.row[t] for t in texts], np.int64)
        return self.embeddings[idx].reshape(len(texts), EMBED_DIM)


def load_table(path: str | Path | None = None) -> Table:
    from safetensors import safe_open

    path = DEFAULT_TABLE if path is None else Path(path)
    if not path.is_file():
        raise TableError(
            f"instruction-embedding table {path} does not exist; expected the committed "
            f"{TABLE_FILE} (rebuild it with `{REBUILD_COMMAND}`)"
        )
    try:
        with safe_open(str(path), "numpy") as f:
            meta = dict(f.metadata() or {})
            embeddings = np.asarray(f.get_tensor("embeddings"), np.float32)
        texts = json.loads(meta["texts"])
        hashes = json.loads(meta["text_sha256"])
        fmt = int(meta["format"])
    except Exception as err:  # safetensors' own errors, a missing key, bad JSON
        raise TableError(
            f"{path} is not a readable instruction-embedding table ({type(err).__name__}: "
            f"{err}); expected a safetensors file with 'embeddings' and metadata 'texts', "
            f"'text_sha256', 'format' (rebuild it with `{REBUILD_COMMAND}`)"
        ) from None
    if fmt != TABLE_FORMAT:
        raise TableError(f"{path}: table format {fmt}, expected {TABLE_FORMAT}")
    if embeddings.shape != (len(texts), EMBED_DIM) or len(hashes) != len(texts):
        raise TableError(
            f"{path}: embeddings {embeddings.shape} and {len(texts)} texts / {len(hashes)} "
            f"hashes do not match; expected [{len(texts)}, {EMBED_DIM}]"
        )
    bad = next((t for t, h in zip(texts, hashes, strict=True) if text_sha256(t) != h), None)
    if bad is not None:
        raise TableError(f"{path}: the stored sha256 of text {bad!r} does not match the text")
    return Table(texts, embeddings, meta, path)


def encoder_available() -> bool:
    try:
        resolve_model_dir(None)
    except TextEncoderNotFoundError:
        return False
    return True


def instruction_embeddings(texts: Sequence[str], table: str | Path | None = None) -> np.ndarray:
    """[N, 384] float32 unit embeddings: computed by the encoder where its weights package is
    installed, else read from the table (`table`: its path, default the committed one)."""
    texts = _check_texts(texts)
    if encoder_available():
        unique = list(dict.fromkeys(texts))
        emb = embed_sentences(unique, default_encoder()) if unique else np.zeros((0, EMBED_DIM))
        row = {t: i for i, t in enumerate(unique)}
        return np.asarray(emb, np.float32)[[row[t] for t in texts]].reshape(-1, EMBED_DIM)
    return load_table(table).lookup(texts)


def _encoder_hashes() -> dict:
    from gr2jax.text.cache import file_sha256

    model_dir = resolve_model_dir(None)
    return {
        "encoder_weights_sha256": file_sha256(model_dir / WEIGHTS_FILE),
        "encoder_tokenizer_sha256": file_sha256(model_dir / TOKENIZER_FILE),
        "encoder": f"{PACKAGE}=={PACKAGE_VERSION}",
    }


def build_table(
    out: str | Path | None = None, extra: Sequence[str] = (), *, keep_existing: bool = True
) -> Path:
    """Write the table of `sim_instructions()` + `extra` (+ the texts an existing table at `out`
    already holds, first and in their order, when `keep_existing`), computed by the encoder.
    Rows are recomputed for every text, so the file always matches the installed encoder."""
    from safetensors.numpy import save_file

    out = DEFAULT_TABLE if out is None else Path(out)
    texts = [*sim_instructions(), *_check_texts(extra)]
    if keep_existing and out.is_file():
        texts = [*load_table(out).texts, *texts]
    texts = list(dict.fromkeys(texts))
    emb = embed_sentences(texts, default_encoder())
    meta = {
        "format": str(TABLE_FORMAT),
        "texts": json.dumps(texts, ensure_ascii=False),
        "text_sha256": json.dumps(text_hashes(texts)),
        **_encoder_hashes(),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        save_file({"embeddings": np.ascontiguousarray(emb, np.float32)}, tmp, metadata=meta)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; the table is a shipped artifact
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def check_table(path: str | Path | None = None) -> float:
    """Largest absolute difference between the table's rows and the encoder's, over all rows."""
    table = load_table(path)
    emb = embed_sentences(table.texts, default_encoder())
    return float(np.max(np.abs(emb - table.embeddings))) if table.texts else 0.0
