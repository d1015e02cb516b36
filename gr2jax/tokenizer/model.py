"""The conv autoencoder and the jitted `encode` / `decode` of the image tokenizer.

Encoder: conv_in -> per resolution [encoder_res_blocks (default num_res_blocks) resblocks,
stride-2 conv] -> 2 mid resblocks
-> GN, swish, conv to code_dim. Decoder mirrors it with nearest upsampling + conv. No attention:
an 8x8 or 16x16 latent of a 64x64 frame is covered by the receptive field of the conv stack.

Parameters: {group: {"encoder", "quantizer", "decoder"}} with group "shared" (all views share one
tokenizer) or one group per view (cfg.shared_views=False). The "quantizer" subtree holds the VQ
codebook and its EMA statistics; it is updated by EMA, never by the optimizer.

Pixels: uint8 [0, 255] in, [-1, 1] inside the network.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from gr2jax import nn
from gr2jax.tokenizer import quantizers
from gr2jax.tokenizer.config import TokenizerConfig
from gr2jax.tokenizer.data import DataError

Array = jax.Array


def _dtype(cfg: TokenizerConfig):
    return jnp.dtype(cfg.dtype)


def _widths(cfg: TokenizerConfig) -> list[int]:
    return [cfg.channels * m for m in cfg.channel_mult]


# --- encoder -------------------------------------------------------------------------------------
def _encoder_blocks(cfg: TokenizerConfig) -> int:
    return cfg.encoder_res_blocks or cfg.num_res_blocks


def init_encoder(key: Array, cfg: TokenizerConfig) -> dict:
    widths = _widths(cfg)
    keys = iter(jax.random.split(key, 4 + len(widths) * (_encoder_blocks(cfg) + 1)))
    levels, c = [], widths[0]
    for i, w in enumerate(widths):
        blocks = []
        for _ in range(_encoder_blocks(cfg)):
            blocks.append(nn.init_resblock(next(keys), c, w))
            c = w
        level = {"blocks": blocks}
        if i < len(widths) - 1:
            level["down"] = nn.init_conv2d(next(keys), c, c)
        levels.append(level)
    return {
        "conv_in": nn.init_conv2d(next(keys), 3, widths[0]),
        "levels": levels,
        "mid": [nn.init_resblock(next(keys), c, c) for _ in range(2)],
        "norm_out": nn.init_groupnorm(c),
        "conv_out": nn.init_conv2d(next(keys), c, cfg.code_dim),
    }


def encoder(params: dict, x: Array, cfg: TokenizerConfig) -> Array:
    """x [B, H, W, 3] in [-1, 1] -> z [B, H/ds, W/ds, code_dim] float32."""
    dt, g = _dtype(cfg), cfg.groups
    h = nn.conv2d(params["conv_in"], x.astype(dt), dtype=dt)
    for level in params["levels"]:
        for block in level["blocks"]:
            h = nn.resblock(block, h, groups=g, dtype=dt)
        if "down" in level:
            h = nn.conv2d(level["down"], h, stride=2, dtype=dt)
    for block in params["mid"]:
        h = nn.resblock(block, h, groups=g, dtype=dt)
    h = nn.swish(nn.groupnorm(params["norm_out"], h, groups=g))
    return nn.conv2d(params["conv_out"], h, dtype=dt).astype(jnp.float32)


# --- decoder -------------------------------------------------------------------------------------
def init_decoder(key: Array, cfg: TokenizerConfig) -> dict:
    widths = _widths(cfg)[::-1]  # coarse to fine
    keys = iter(jax.random.split(key, 4 + len(widths) * (cfg.num_res_blocks + 2)))
    c = widths[0]
    params = {
        "conv_in": nn.init_conv2d(next(keys), cfg.code_dim, c),
        "mid": [nn.init_resblock(next(keys), c, c) for _ in range(2)],
    }
    levels = []
    for i, w in enumerate(widths):
        blocks = []
        for _ in range(cfg.num_res_blocks + 1):  # one more than the encoder, as in VQGAN
            blocks.append(nn.init_resblock(next(keys), c, w))
            c = w
        level = {"blocks": blocks}
        if i < len(widths) - 1:
            level["up"] = nn.init_conv2d(next(keys), c, c)
        levels.append(level)
    params["levels"] = levels
    params["norm_out"] = nn.init_groupnorm(c)
    params["conv_out"] = nn.init_conv2d(next(keys), c, 3)
    return params


def decoder(params: dict, zq: Array, cfg: TokenizerConfig) -> Array:
    """zq [B, h, w, code_dim] -> x [B, h*ds, w*ds, 3] float32 (unbounded; ~[-1, 1])."""
    dt, g = _dtype(cfg), cfg.groups
    h = nn.conv2d(params["conv_in"], zq.astype(dt), dtype=dt)
    for block in params["mid"]:
        h = nn.resblock(block, h, groups=g, dtype=dt)
    for level in params["levels"]:
        for block in level["blocks"]:
            h = nn.resblock(block, h, groups=g, dtype=dt)
        if "up" in level:
            h = nn.conv2d(level["up"], nn.upsample_nearest(h, 2), dtype=dt)
    h = nn.swish(nn.groupnorm(params["norm_out"], h, groups=g))
    return nn.conv2d(params["conv_out"], h, dtype=dt).astype(jnp.float32)


# --- the whole tokenizer -------------------------------------------------------------------------
def init_autoencoder(key: Array, cfg: TokenizerConfig) -> dict:
    ke, kq, kd = jax.random.split(key, 3)
    return {
        "encoder": init_encoder(ke, cfg),
        "quantizer": quantizers.init_quantizer(kq, cfg),
        "decoder": init_decoder(kd, cfg),
    }


def init_tokenizer(key: Array, cfg: TokenizerConfig) -> dict:
    """{group: autoencoder params} for every group of cfg.param_groups()."""
    if not cfg.shared_views and not cfg.views:
        raise ValueError("TokenizerConfig.shared_views=False needs the view names in cfg.views")
    groups = cfg.param_groups()
    keys = jax.random.split(key, len(groups))
    return {g: init_autoencoder(k, cfg) for g, k in zip(groups, keys, strict=True)}


def group_params(params: dict, cfg: TokenizerConfig, view: str | None) -> dict:
    """The autoencoder params that serve `view` (any view, or None, when shared)."""
    if cfg.shared_views:
        return params["shared"]
    if view not in params:
        raise ValueError(f"tokenizer has one model per view {sorted(params)}; got view={view!r}")
    return params[view]


def frames_to_float(frames: Array) -> Array:
    """uint8 [..., 3] in [0, 255] -> float32 in [-1, 1]."""
    return frames.astype(jnp.float32) * (2.0 / 255.0) - 1.0


def float_to_frames(x: Array) -> Array:
    """float [-1, 1] -> uint8 [0, 255] (clipped, rounded)."""
    return jnp.round(jnp.clip((x + 1.0) * 127.5, 0.0, 255.0)).astype(jnp.uint8)


def check_frame_shape(shape: tuple[int, ...], cfg: TokenizerConfig) -> None:
    if len(shape) < 3 or shape[-1] != 3:
        raise DataError(f"frames must be [..., H, W, 3], got shape {shape}")
    h, w = shape[-3], shape[-2]
    if h % cfg.downsample or w % cfg.downsample:
        raise DataError(
            f"frame size {h}x{w} is not divisible by the tokenizer's downsample={cfg.downsample}"
        )


def autoencode(ae: dict, x: Array, cfg: TokenizerConfig) -> tuple[Array, Array, dict]:
    """x [B, H, W, 3] in [-1, 1] -> (reconstruction [B, H, W, 3], indices [B, h, w], aux)."""
    z = encoder(ae["encoder"], x, cfg)
    zq, idx, aux = quantizers.quantize(ae["quantizer"], z, cfg)
    return decoder(ae["decoder"], zq, cfg), idx, aux


def _served_view(cfg: TokenizerConfig, view: str | None) -> str | None:
    """The static `view` the jitted encode/decode are keyed on: None for a shared tokenizer,
    whose views all use the same params, so the views share one compilation."""
    return view if not cfg.shared_views else None


def encode(params: dict, frames: Array, cfg: TokenizerConfig, view: str | None = None) -> Array:
    """frames uint8 [..., H, W, 3] -> codes uint16 [..., H/ds, W/ds] (jitted)."""
    return _encode(params, frames, cfg, _served_view(cfg, view))


def decode(
    params: dict,
    codes: Array,
    cfg: TokenizerConfig,
    view: str | None = None,
    output: str = "uint8",
) -> Array:
    """codes [..., h, w] (any int dtype) -> frames [..., h*ds, w*ds, 3] (jitted).

    output="uint8": uint8 in [0, 255]; output="float": float32 in [0, 1] (clipped).
    """
    return _decode(params, codes, cfg, _served_view(cfg, view), output)


@functools.partial(jax.jit, static_argnames=("cfg", "view"))
def _encode(params: dict, frames: Array, cfg: TokenizerConfig, view: str | None) -> Array:
    check_frame_shape(frames.shape, cfg)
    ae = group_params(params, cfg, view)
    lead, (h, w) = frames.shape[:-3], frames.shape[-3:-1]
    x = frames_to_float(frames.reshape((-1, h, w, 3)))
    z = encoder(ae["encoder"], x, cfg)
    _, idx, _ = quantizers.quantize(ae["quantizer"], z, cfg)
    return idx.astype(jnp.uint16).reshape(lead + idx.shape[1:])


@functools.partial(jax.jit, static_argnames=("cfg", "view", "output"))
def _decode(params: dict, codes: Array, cfg: TokenizerConfig, view: str | None, output: str):
    if output not in ("uint8", "float"):
        raise ValueError(f"decode: output must be 'uint8' or 'float', got {output!r}")
    ae = group_params(params, cfg, view)
    lead, (h, w) = codes.shape[:-2], codes.shape[-2:]
    zq = quantizers.indices_to_codes(ae["quantizer"], codes.reshape((-1, h, w)), cfg)
    x = decoder(ae["decoder"], zq, cfg)
    x = x.reshape(lead + x.shape[1:])
    if output == "uint8":
        return float_to_frames(x)
    return jnp.clip((x + 1.0) * 0.5, 0.0, 1.0)
