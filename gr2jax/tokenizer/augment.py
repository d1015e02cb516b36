"""Training-batch augmentation for the tokenizer: random shifts, mirror flips, colour gains.

Why: a tokenizer trained on a few thousand simulated scenes learns to reproduce those scenes
rather than to code pictures. The static camera sees one background per scene (randomised
colours, light and camera pose), and on held-out scenes PSNR falls several dB below what the
same tokenizer reaches on frames it trained on (docs/tokenizer.md). Every augmented frame is
still a valid picture to code, so each one is a new "scene" for free:
- a shift by a few pixels (edges reflected) moves the picture against the 8x8 code grid, as a
  camera-pose change does;
- a mirror flip swaps the scene's layout left to right;
- per-channel gains recolour it, as the simulator's colour jitter does per object.

Done on the host in numpy, drawn from the same generator as the batch indices, so a batch stays
a pure function of (seed, step): resumed runs see exactly the frames they would have.
"""

from __future__ import annotations

import numpy as np


def shift_frames(frames: np.ndarray, dy: np.ndarray, dx: np.ndarray, pad: int) -> np.ndarray:
    """uint8 [B, H, W, C] with frame i moved by (dy[i], dx[i]) pixels, |d| <= pad, the border
    filled by reflecting the picture (no black edges the tokenizer would learn to draw)."""
    b, h, w, _ = frames.shape
    padded = np.pad(frames, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="reflect")
    rows = pad - dy[:, None] + np.arange(h)[None, :]  # [B, H]
    cols = pad - dx[:, None] + np.arange(w)[None, :]  # [B, W]
    return padded[np.arange(b)[:, None, None], rows[:, :, None], cols[:, None, :]]


def augment_frames(
    frames: np.ndarray,
    rng: np.random.Generator,
    *,
    shift: int = 0,
    flip: bool = False,
    colour: float = 0.0,
) -> np.ndarray:
    """uint8 [B, H, W, C] -> augmented uint8 [B, H, W, C], each frame on its own draw.

    shift: largest translation in pixels (uniform in [-shift, shift] per axis);
    flip: mirror half the frames left to right;
    colour: per-channel gains uniform in [1 - colour, 1 + colour].
    """
    b, h, w, c = frames.shape
    if shift >= min(h, w):
        raise ValueError(f"augment shift={shift} px must be smaller than the frame ({h}x{w})")
    out = frames
    if shift > 0:
        dy, dx = rng.integers(-shift, shift + 1, (2, b))
        out = shift_frames(out, dy, dx, shift)
    if flip:
        mirror = rng.random(b) < 0.5
        out = np.where(mirror[:, None, None, None], out[:, :, ::-1], out)
    if colour > 0:
        gain = rng.uniform(1 - colour, 1 + colour, (b, 1, 1, c))
        out = np.clip(out * gain + 0.5, 0, 255).astype(np.uint8)
    return out
