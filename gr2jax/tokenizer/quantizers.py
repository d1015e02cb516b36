"""Quantisers between encoder and decoder: FSQ (no parameters) and EMA-codebook VQ.

Both map a latent z [..., D] to (z_q [..., D], indices [...] int32, aux) with a straight-through
gradient (d z_q / d z = identity), so the reconstruction loss trains the encoder.

FSQ (Mentzer et al. 2023): each of D channels is squashed to its own number of levels L_d and
rounded; the code is the mixed-radix number of the rounded digits, prod(L_d) codes in all.
VQ: l2-normalised latents pick the nearest of K l2-normalised codes (max cosine). The codebook is
not trained by gradients but by EMA of the assigned latents; codes whose EMA assignment count
falls below a threshold restart at random latents of the current batch.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.tokenizer.config import TokenizerConfig

Array = jax.Array
_FSQ_EPS = 1e-3  # keeps tanh's range strictly inside the outer rounding boundaries


def round_ste(x: Array) -> Array:
    """round(x) forward, identity backward."""
    return x + jax.lax.stop_gradient(jnp.round(x) - x)


# --- FSQ -----------------------------------------------------------------------------------------
def _fsq_consts(levels: tuple[int, ...]):
    lv = np.asarray(levels, np.float64)
    half_width = np.floor(lv / 2)  # digits run over [-half_width, L - 1 - half_width]
    basis = np.concatenate([[1], np.cumprod(levels[:-1])]).astype(np.int64)
    return lv, half_width, basis


def fsq_bound(z: Array, levels: tuple[int, ...]) -> Array:
    """z [..., D] -> values in (-half_width - 0.5, L - half_width - 0.5) per channel.

    Even L needs a half-step offset so that rounding yields exactly L integers.
    """
    lv, _, _ = _fsq_consts(levels)
    half_l = (lv - 1) * (1 - _FSQ_EPS) / 2
    offset = np.where(lv % 2 == 1, 0.0, 0.5)
    shift = np.arctanh(offset / half_l)  # bound(0) = 0
    return (jnp.tanh(z + shift.astype(np.float32)) * half_l - offset).astype(z.dtype)


def fsq_quantize(z: Array, levels: tuple[int, ...]) -> Array:
    """z [..., D] -> codes [..., D] on the grid digit / half_width in [-1, 1], straight-through."""
    _, half_width, _ = _fsq_consts(levels)
    return round_ste(fsq_bound(z, levels)) / half_width.astype(np.float32)


def fsq_codes_to_indices(codes: Array, levels: tuple[int, ...]) -> Array:
    """codes [..., D] (on the grid) -> indices [...] int32 in [0, prod(levels))."""
    _, half_width, basis = _fsq_consts(levels)
    digits = jnp.round(codes * half_width + half_width).astype(jnp.int32)
    return jnp.sum(digits * basis.astype(np.int32), axis=-1)


def fsq_indices_to_codes(indices: Array, levels: tuple[int, ...]) -> Array:
    """indices [...] -> codes [..., D] float32."""
    lv, half_width, basis = _fsq_consts(levels)
    idx = jnp.asarray(indices).astype(jnp.int32)[..., None]
    digits = (idx // basis.astype(np.int32)) % lv.astype(np.int32)
    return (digits.astype(jnp.float32) - half_width) / half_width


# --- VQ ------------------------------------------------------------------------------------------
def l2_normalize(x: Array, axis: int = -1, eps: float = 1e-6) -> Array:
    return x * jax.lax.rsqrt(jnp.maximum(jnp.sum(jnp.square(x), axis, keepdims=True), eps * eps))


def init_vq(key: Array, codebook_size: int, dim: int) -> dict:
    """{"codebook": [K, D] unit rows, "ema_count": [K], "ema_sum": [K, D]}.

    ema_count starts at 0, so every code not picked in the first step restarts at a batch latent:
    a data-dependent initialisation for free.
    """
    codebook = l2_normalize(jax.random.normal(key, (codebook_size, dim), jnp.float32))
    return {
        "codebook": codebook,
        "ema_count": jnp.zeros((codebook_size,), jnp.float32),
        "ema_sum": codebook,
    }


def vq_assign(codebook: Array, z: Array) -> Array:
    """z [..., D] unit rows -> nearest code index [...] int32 (max cosine = min l2)."""
    return jnp.argmax(jnp.einsum("...d,kd->...k", z, codebook), axis=-1).astype(jnp.int32)


def vq_quantize(state: dict, z: Array, *, commitment: float) -> tuple[Array, Array, dict]:
    """z [..., D] -> (z_q [..., D] unit, indices [...], {"commit": scalar, "z": unit latents})."""
    z = l2_normalize(z.astype(jnp.float32))
    codebook = jax.lax.stop_gradient(state["codebook"])
    idx = vq_assign(codebook, z)
    q = jnp.take(codebook, idx, axis=0)
    commit = commitment * jnp.mean(jnp.sum(jnp.square(z - q), axis=-1))
    return z + jax.lax.stop_gradient(q - z), idx, {"commit": commit, "z": z}


def vq_ema_update(
    state: dict, z: Array, idx: Array, key: Array, *, decay: float, dead_threshold: float
) -> dict:
    """One EMA step of the codebook statistics from latents z [N, D] assigned to idx [N].

    Used codes move toward the mean of their latents; codes whose EMA count is below
    `dead_threshold` restart at random latents of z. A restarted code gets count e * threshold:
    left unused, it is restarted again after about 1 / (1 - decay) steps, not thousands.
    """
    z = jax.lax.stop_gradient(z.astype(jnp.float32))
    k = state["codebook"].shape[0]
    counts = jax.ops.segment_sum(jnp.ones_like(idx, jnp.float32), idx, num_segments=k)
    sums = jax.ops.segment_sum(z, idx, num_segments=k)
    ema_count = decay * state["ema_count"] + (1 - decay) * counts
    ema_sum = decay * state["ema_sum"] + (1 - decay) * sums
    codebook = l2_normalize(ema_sum)
    dead = ema_count < dead_threshold
    fresh = z[jax.random.randint(key, (k,), 0, z.shape[0])]
    restart_count = math.e * dead_threshold
    return {
        "codebook": jnp.where(dead[:, None], fresh, codebook),
        "ema_count": jnp.where(dead, restart_count, ema_count),
        # sum = count * mean, so the next assigned latents move a fresh code quickly
        "ema_sum": jnp.where(dead[:, None], fresh * restart_count, ema_sum),
    }


# --- dispatch on the config ----------------------------------------------------------------------
def init_quantizer(key: Array, cfg: TokenizerConfig) -> dict:
    return init_vq(key, cfg.vq_codebook_size, cfg.vq_dim) if cfg.quantizer == "vq" else {}


def quantize(state: dict, z: Array, cfg: TokenizerConfig) -> tuple[Array, Array, dict]:
    """z [..., D] -> (z_q [..., D] float32, indices [...] int32, aux with "commit" (and "z"))."""
    if cfg.quantizer == "vq":
        return vq_quantize(state, z, commitment=cfg.vq_commitment)
    zq = fsq_quantize(z.astype(jnp.float32), cfg.fsq_levels)
    return zq, fsq_codes_to_indices(zq, cfg.fsq_levels), {"commit": jnp.zeros((), jnp.float32)}


def indices_to_codes(state: dict, indices: Array, cfg: TokenizerConfig) -> Array:
    """indices [...] -> code vectors [..., D] float32 (what the decoder consumes)."""
    if cfg.quantizer == "vq":
        return jnp.take(state["codebook"], jnp.asarray(indices).astype(jnp.int32), axis=0)
    return fsq_indices_to_codes(indices, cfg.fsq_levels)


def codebook_size(cfg: TokenizerConfig) -> int:
    return math.prod(cfg.fsq_levels) if cfg.quantizer == "fsq" else cfg.vq_codebook_size
