"""Training-batch augmentation for the tokenizer: random shifts, mirror flips, colour gains.

Why: a tokenizer trained on a few thousand simulated scenes learns to reproduce those scenes
rather than to code pictures. The static camera sees one background per scene (randomised
colours, light and camera pose), and on held-out scenes PSNR falls several dB below what the
same tokenizer reaches on frames it trained on (docs/tokenizer.md). Every augmented frame is
still a valid picture to code, so each one is a new "scene" for free:
- a shift by a few pixels (edges reflected) moves the picture against the code grid, as a
  camera-pose change does;
- a mirror flip swaps the scene's layout left to right;
- per-channel gains recolour it, as the simulator's colour jitter does per object.

The random draws are made on the host, from the same generator as the batch indices, so a batch
stays a pure function of (seed, step): resumed runs see exactly the frames they would have. The
pictures are changed on the device, inside the jitted training step (`apply_augment`): done in
numpy on the host the same work took 7.9 ms per batch of 32 frames x 2 views on a 2-core CPU
(benchmarks/results/tokenizer_cpu_host_batch.json) and about halved a GPU run's steps/s.
`augment_frames` is the numpy reference the device version is tested against.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.config import ConfigError

AUGMENT_KEY = "augment"  # the batch entry holding each view's draws


def draw_augment(
    rng: np.random.Generator,
    batch: int,
    channels: int,
    *,
    shift: int = 0,
    flip: bool = False,
    colour: float = 0.0,
) -> dict[str, np.ndarray] | None:
    """One batch's random draws, or None when augmentation is off (nothing is drawn).

    {"dy", "dx": int32 [B] pixels in [-shift, shift]; "mirror": bool [B] (half the frames when
    flip); "gain": float32 [B, C] in [1 - colour, 1 + colour]}; a disabled part keeps its
    neutral value (0, False, 1) and draws nothing, so each part's stream does not depend on the
    others being on."""
    if shift <= 0 and not flip and colour <= 0:
        return None
    dy = dx = np.zeros(batch, np.int32)
    mirror = np.zeros(batch, bool)
    gain = np.ones((batch, channels), np.float32)
    if shift > 0:
        dy, dx = rng.integers(-shift, shift + 1, (2, batch)).astype(np.int32)
    if flip:
        mirror = rng.random(batch) < 0.5
    if colour > 0:
        gain = rng.uniform(1 - colour, 1 + colour, (batch, channels)).astype(np.float32)
    return {"dy": dy, "dx": dx, "mirror": mirror, "gain": gain}


def check_shift(shift: int, h: int, w: int) -> None:
    if shift >= min(h, w):
        raise ConfigError(f"augment_shift={shift} px must be smaller than the frame ({h}x{w})")


def shift_frames(frames: np.ndarray, dy: np.ndarray, dx: np.ndarray, pad: int) -> np.ndarray:
    """uint8 [B, H, W, C] with frame i moved by (dy[i], dx[i]) pixels, |d| <= pad, the border
    filled by reflecting the picture (no black edges the tokenizer would learn to draw)."""
    b, h, w, _ = frames.shape
    padded = np.pad(frames, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="reflect")
    rows = pad - dy[:, None] + np.arange(h)[None, :]  # [B, H]
    cols = pad - dx[:, None] + np.arange(w)[None, :]  # [B, W]
    return padded[np.arange(b)[:, None, None], rows[:, :, None], cols[:, None, :]]


def _recolour(frames, gain, xp):
    """uint8 frames times per-frame, per-channel gains, rounded half up and clipped."""
    x = frames.astype(xp.float32) * gain[:, None, None, :] + xp.float32(0.5)
    return xp.clip(x, 0, 255).astype(xp.uint8)


def augment_frames(
    frames: np.ndarray,
    rng: np.random.Generator,
    *,
    shift: int = 0,
    flip: bool = False,
    colour: float = 0.0,
) -> np.ndarray:
    """uint8 [B, H, W, C] -> augmented uint8 [B, H, W, C], each frame on its own draw (numpy,
    on the host: the reference for `apply_augment`).

    shift: largest translation in pixels (uniform in [-shift, shift] per axis);
    flip: mirror half the frames left to right;
    colour: per-channel gains uniform in [1 - colour, 1 + colour].
    """
    b, h, w, c = frames.shape
    check_shift(shift, h, w)
    aug = draw_augment(rng, b, c, shift=shift, flip=flip, colour=colour)
    if aug is None:
        return frames
    out = shift_frames(frames, aug["dy"], aug["dx"], shift) if shift > 0 else frames
    out = np.where(aug["mirror"][:, None, None, None], out[:, :, ::-1], out)
    return _recolour(out, aug["gain"], np) if colour > 0 else out


def apply_augment(frames: jax.Array, aug: dict, pad: int) -> jax.Array:
    """The draws of `draw_augment` applied to uint8 [B, H, W, C] in JAX (jittable; pad = the
    configured largest shift, static): the same pictures as `augment_frames`."""
    b, h, w, c = frames.shape
    out = frames
    if pad > 0:
        padded = jnp.pad(out, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="reflect")
        cut = lambda f, oy, ox: jax.lax.dynamic_slice(f, (oy, ox, 0), (h, w, c))  # noqa: E731
        out = jax.vmap(cut)(padded, pad - aug["dy"], pad - aug["dx"])
    out = jnp.where(aug["mirror"][:, None, None, None], out[:, :, ::-1], out)
    return _recolour(out, aug["gain"], jnp)  # gains of 1 (colour off) change no pixel
