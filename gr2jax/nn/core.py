"""Dense, embedding, norms and the GELU MLP as pure `init_*` / apply function pairs.

Conventions: parameters are fp32 nested dicts; `dtype` is the compute dtype (inputs and weights
are cast to it); norms compute their statistics in fp32 and return the compute dtype.
Weight leaves that AdamW should decay are named "w"; norms use "scale"/"bias", embeddings
"table" (see `gr2jax.optim.default_decay_mask`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

Array = jax.Array
Params = dict


def truncated_normal(key: Array, shape: tuple[int, ...], std: float) -> Array:
    """N(0, std^2) truncated at +-2 std, fp32 (the usual transformer initialiser)."""
    return std * jax.random.truncated_normal(key, -2.0, 2.0, shape, jnp.float32)


# --- dense ---------------------------------------------------------------------------------------
def init_dense(
    key: Array, d_in: int, d_out: int, *, bias: bool = True, std: float | None = None
) -> Params:
    """{"w": [d_in, d_out], "b": [d_out]}; default std 1/sqrt(d_in) keeps activations O(1)."""
    std = 1.0 / math.sqrt(d_in) if std is None else std
    params = {"w": truncated_normal(key, (d_in, d_out), std)}
    if bias:
        params["b"] = jnp.zeros((d_out,), jnp.float32)
    return params


def dense(params: Params, x: Array, *, dtype=None) -> Array:
    """x [..., d_in] -> [..., d_out] in `dtype` (default: x's dtype)."""
    dtype = x.dtype if dtype is None else dtype
    y = jnp.dot(x.astype(dtype), params["w"].astype(dtype))
    if "b" in params:
        y = y + params["b"].astype(dtype)
    return y


# --- embedding -----------------------------------------------------------------------------------
def init_embedding(key: Array, vocab: int, width: int, *, std: float = 0.02) -> Params:
    return {"table": truncated_normal(key, (vocab, width), std)}


def embedding(params: Params, ids: Array, *, dtype=jnp.float32) -> Array:
    """ids [...] (int) -> [..., width]."""
    return jnp.take(params["table"], ids, axis=0).astype(dtype)


def stats_dtype(x: Array):
    """Norm statistics and softmax run in at least fp32 (fp64 stays fp64 for gradient checks)."""
    return jnp.promote_types(x.dtype, jnp.float32)


# --- norms ---------------------------------------------------------------------------------------
def init_layernorm(width: int, *, bias: bool = True) -> Params:
    params = {"scale": jnp.ones((width,), jnp.float32)}
    if bias:
        params["bias"] = jnp.zeros((width,), jnp.float32)
    return params


def layernorm(params: Params, x: Array, *, eps: float = 1e-5) -> Array:
    """LayerNorm over the last axis; statistics in fp32, output in x's dtype."""
    xf = x.astype(stats_dtype(x))
    mean = jnp.mean(xf, axis=-1, keepdims=True)
    var = jnp.mean(jnp.square(xf - mean), axis=-1, keepdims=True)
    y = (xf - mean) * jax.lax.rsqrt(var + eps) * params["scale"]
    if "bias" in params:
        y = y + params["bias"]
    return y.astype(x.dtype)


def init_rmsnorm(width: int) -> Params:
    return {"scale": jnp.ones((width,), jnp.float32)}


def rmsnorm(params: Params, x: Array, *, eps: float = 1e-6) -> Array:
    """RMSNorm over the last axis; statistics in fp32, output in x's dtype."""
    xf = x.astype(stats_dtype(x))
    y = xf * jax.lax.rsqrt(jnp.mean(jnp.square(xf), axis=-1, keepdims=True) + eps)
    return (y * params["scale"]).astype(x.dtype)


# --- MLP -----------------------------------------------------------------------------------------
def gelu(x: Array, *, approximate: bool = True) -> Array:
    return jax.nn.gelu(x, approximate=approximate)


def init_mlp(key: Array, width: int, hidden: int, *, out_std: float | None = None) -> Params:
    """Two dense layers; `out_std` lets a residual stack shrink the output projection (GPT-2)."""
    k1, k2 = jax.random.split(key)
    return {"fc": init_dense(k1, width, hidden), "proj": init_dense(k2, hidden, width, std=out_std)}


def mlp(params: Params, x: Array, *, dtype=None, approximate_gelu: bool = True) -> Array:
    """x [..., width] -> dense -> GELU -> dense -> [..., width]."""
    h = gelu(dense(params["fc"], x, dtype=dtype), approximate=approximate_gelu)
    return dense(params["proj"], h, dtype=dtype)
