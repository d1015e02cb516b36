"""2-D convolution, GroupNorm and the conv residual block (NHWC), for the image tokenizer.

Shapes: x [B, H, W, C]; kernels [kh, kw, C_in, C_out] (HWIO). GroupNorm statistics in fp32.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from gr2jax.nn.core import Array, Params, stats_dtype, truncated_normal


def init_conv2d(
    key: Array,
    c_in: int,
    c_out: int,
    *,
    kernel: int = 3,
    bias: bool = True,
    std: float | None = None,
) -> Params:
    std = 1.0 / math.sqrt(kernel * kernel * c_in) if std is None else std
    params = {"w": truncated_normal(key, (kernel, kernel, c_in, c_out), std)}
    if bias:
        params["b"] = jnp.zeros((c_out,), jnp.float32)
    return params


def conv2d(
    params: Params, x: Array, *, stride: int = 1, padding: str = "SAME", dtype=None
) -> Array:
    """x [B, H, W, C_in] -> [B, H/stride, W/stride, C_out]."""
    dtype = x.dtype if dtype is None else dtype
    y = jax.lax.conv_general_dilated(
        x.astype(dtype),
        params["w"].astype(dtype),
        window_strides=(stride, stride),
        padding=padding,
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )
    if "b" in params:
        y = y + params["b"].astype(dtype)
    return y


def init_groupnorm(channels: int) -> Params:
    return {
        "scale": jnp.ones((channels,), jnp.float32),
        "bias": jnp.zeros((channels,), jnp.float32),
    }


def groupnorm(params: Params, x: Array, *, groups: int, eps: float = 1e-6) -> Array:
    """Normalise over (H, W, C/groups) per sample and group; fp32 statistics, x's dtype out."""
    b, h, w, c = x.shape
    if c % groups:
        raise ValueError(f"GroupNorm: channels {c} not divisible by groups={groups}")
    xf = x.astype(stats_dtype(x)).reshape(b, h, w, groups, c // groups)
    mean = jnp.mean(xf, axis=(1, 2, 4), keepdims=True)
    var = jnp.mean(jnp.square(xf - mean), axis=(1, 2, 4), keepdims=True)
    y = ((xf - mean) * jax.lax.rsqrt(var + eps)).reshape(b, h, w, c)
    return (y * params["scale"] + params["bias"]).astype(x.dtype)


def swish(x: Array) -> Array:
    return x * jax.nn.sigmoid(x)


def init_resblock(key: Array, c_in: int, c_out: int) -> Params:
    """GN-swish-conv-GN-swish-conv with a 1x1 skip projection when the width changes.

    The second conv starts at zero so a fresh block is the identity (stable deep stacks).
    """
    k1, k2, k3 = jax.random.split(key, 3)
    params = {
        "norm1": init_groupnorm(c_in),
        "conv1": init_conv2d(k1, c_in, c_out),
        "norm2": init_groupnorm(c_out),
        "conv2": init_conv2d(k2, c_out, c_out, std=1e-8),
    }
    if c_in != c_out:
        params["skip"] = init_conv2d(k3, c_in, c_out, kernel=1)
    return params


def resblock(params: Params, x: Array, *, groups: int = 8, dtype=None) -> Array:
    """x [B, H, W, C_in] -> [B, H, W, C_out]."""
    h = conv2d(params["conv1"], swish(groupnorm(params["norm1"], x, groups=groups)), dtype=dtype)
    h = conv2d(params["conv2"], swish(groupnorm(params["norm2"], h, groups=groups)), dtype=dtype)
    skip = conv2d(params["skip"], x, dtype=dtype) if "skip" in params else x.astype(h.dtype)
    return skip + h


def upsample_nearest(x: Array, factor: int = 2) -> Array:
    """[B, H, W, C] -> [B, H*f, W*f, C] by repetition (the decoder's upsampling before a conv)."""
    return jnp.repeat(jnp.repeat(x, factor, axis=1), factor, axis=2)
