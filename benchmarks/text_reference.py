"""How closely our MiniLM-L6 matches sentence-transformers: the stored reference vectors
(tests/fixtures/minilm_reference.npz, made once with PyTorch) against `embed_sentences`.

    python benchmarks/text_reference.py [out=benchmarks/results/text_encoder_cpu.json]

Writes the largest absolute difference and the smallest cosine over the fixture's sentences
(and its one sentence truncated at max_seq_length), with the device and the reference's versions.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax import text

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "minilm_reference.npz"


def agreement(ours: np.ndarray, reference: np.ndarray) -> dict:
    """max |ours - reference| and the smallest cosine between matching rows."""
    cos = np.sum(ours * reference, -1) / (
        np.linalg.norm(ours, axis=-1) * np.linalg.norm(reference, axis=-1)
    )
    return {"max_abs_diff": float(np.abs(ours - reference).max()), "min_cosine": float(cos.min())}


def main(argv: list[str]) -> None:
    opts = dict(a.split("=", 1) for a in argv)
    out = Path(opts.get("out", ROOT / "benchmarks" / "results" / "text_encoder_cpu.json"))
    import jax

    with np.load(FIXTURE, allow_pickle=False) as data:
        ref = {k: data[k] for k in data.files}
    encoder = text.load_text_encoder()
    sentences = [str(s) for s in ref["sentences"]]
    result = {
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
        "reference": {
            k: str(ref[k])
            for k in ("torch_version", "sentence_transformers_version", "transformers_version")
        },
        "sentences": agreement(text.embed_sentences(sentences, encoder), ref["embeddings"]),
        "long_sentence_truncated": agreement(
            text.embed_sentences([str(ref["long_sentence"])], encoder), ref["long_embedding"]
        ),
        "count": len(sentences),
    }
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
