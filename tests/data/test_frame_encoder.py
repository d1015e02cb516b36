"""The in-pass encoder (gr2jax/data/rollouts.py frame_encoder): a pack of frames encodes to what
the tokenizer's own encode gives for each view, and with the views merged into one call the
codes change only by bf16 rounding at a quantiser's boundaries."""

from pathlib import Path

import numpy as np
import pytest

from gr2jax.data.rollouts import frame_encoder

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def shipped():
    from gr2jax.tokenizer.checkpoints import load_tokenizer

    return load_tokenizer(REPO / "checkpoints" / "tokenizer_default")


def test_a_pack_encodes_as_the_tokenizer_does_and_merged_views_agree(shipped):
    from gr2jax.tokenizer.model import encode

    frames = np.load(REPO / "checkpoints" / "tokenizer_default" / "sample_frames.npz")
    pack = {"static": frames["static"], "wrist": frames["wrist"]}  # committed frames
    views = ("static", "wrist")
    base = frame_encoder(shipped, views)(pack)["codes"]
    for v in views:
        assert base[v].shape == (len(pack[v]), 16, 16) and base[v].dtype == np.uint16
        np.testing.assert_array_equal(base[v], encode(shipped.params, pack[v], shipped.cfg, v))
    merged = frame_encoder(shipped, views, merge_views=True)(pack)["codes"]
    for v in views:
        # bf16 convolutions batched otherwise round otherwise: a code on a quantiser's boundary
        # may flip (98.6% equal with the views merged, on this CPU)
        assert np.mean(np.asarray(merged[v]) == np.asarray(base[v])) > 0.95
