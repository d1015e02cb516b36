"""Dense, embedding, norms and the GELU MLP as pure `init_*` / apply function pairs.

Conventions: parameters are fp32 nested dicts; `dtype` is the compute dtype (inputs and weights
are cast to it); norms compute their statistics in fp32 and return the compute dtype.
Weight leaves that AdamW should decay are named "w"; norms use "scale"/"bias", embeddings
"table" (see `gr2jax.optim.default_decay_mask`).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

Array = jax.Array
Params = dict


def truncated_normal(key: Array, shape: tuple[int, ...], std: float) -> Array:
    """N(0, std^2) truncated at +-2 std, fp32 (the usual transformer initialiser).

    Drawn as a flat vector whose length is rounded up to a power of two, then cut to `shape`:
    eagerly, every distinct draw shape is its own XLA compile (~0.4 s each on the CPU, which
    made model initialisation compile-bound), and buckets share them. JAX's partitionable
    threefry gives element i the same value whatever the length, so the numbers are those of
    a draw of `shape` (exactly eagerly, to an ulp where XLA fuses the scaling; tested)."""
    n = math.prod(shape)
    bucket = 1 << max(n - 1, 0).bit_length()
    flat = jax.random.truncated_normal(key, -2.0, 2.0, (bucket,), jnp.float32)
    return std * flat[:n].reshape(shape)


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


def dense(params: Params, x: Array, *, dtype=None, out_dtype=None) -> Array:
    """x [..., d_in] -> [..., d_out], multiplied in `dtype` (default: x's dtype) and returned in
    `out_dtype` (default: `dtype`). Output heads pass out_dtype=float32: bf16 operands, fp32
    accumulation and result, so logits are not rounded to bf16 before the loss."""
    dtype = x.dtype if dtype is None else dtype
    out_dtype = dtype if out_dtype is None else out_dtype
    y = jnp.dot(x.astype(dtype), params["w"].astype(dtype), preferred_element_type=out_dtype)
    if "b" in params:
        y = y + params["b"].astype(out_dtype)
    return y


# --- embedding -----------------------------------------------------------------------------------
def init_embedding(key: Array, vocab: int, width: int, *, std: float = 0.02) -> Params:
    return {"table": truncated_normal(key, (vocab, width), std)}


def embedding(params: Params, ids: Array, *, dtype=jnp.float32) -> Array:
    """ids [...] (int) -> [..., width]."""
    return jnp.take(params["table"], ids, axis=0).astype(dtype)


def stats_dtype(x: Array):
    """Norm statistics, softmax and output heads run in at least fp32 (fp64 stays fp64 for
    gradient checks)."""
    return jnp.promote_types(x.dtype, jnp.float32)


# --- norms ---------------------------------------------------------------------------------------
def init_layernorm(width: int, *, bias: bool = True) -> Params:
    params = {"scale": jnp.ones((width,), jnp.float32)}
    if bias:
        params["bias"] = jnp.zeros((width,), jnp.float32)
    return params


def layernorm(params: Params, x: Array, *, eps: float = 1e-5) -> Array:
    """LayerNorm over the last axis; statistics in fp32, output in x's dtype.

    Its backward pass keeps only x (in x's dtype) and the per-row mean and 1/std for the
    backward pass (a custom VJP): plain autodiff would keep three fp32 copies of x's size per
    call, which in a deep transformer's scan are stacked over layers and dominate its memory.
    """
    return _layernorm(params, x, eps)


def _layernorm_parts(params, x, eps):
    xf = x.astype(stats_dtype(x))
    mean = jnp.mean(xf, axis=-1, keepdims=True)
    rstd = jax.lax.rsqrt(jnp.mean(jnp.square(xf - mean), axis=-1, keepdims=True) + eps)
    xhat = (xf - mean) * rstd
    y = xhat * params["scale"]
    if "bias" in params:
        y = y + params["bias"]
    return y.astype(x.dtype), (mean, rstd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _layernorm(params, x, eps):
    return _layernorm_parts(params, x, eps)[0]


def _layernorm_fwd(params, x, eps):
    y, (mean, rstd) = _layernorm_parts(params, x, eps)
    return y, (params, x, mean, rstd)


def _layernorm_bwd(eps, res, dy):
    params, x, mean, rstd = res
    xhat = (x.astype(mean.dtype) - mean) * rstd
    dy = dy.astype(mean.dtype)
    lead = tuple(range(x.ndim - 1))
    grads = {"scale": jnp.sum(dy * xhat, axis=lead).astype(params["scale"].dtype)}
    if "bias" in params:
        grads["bias"] = jnp.sum(dy, axis=lead).astype(params["bias"].dtype)
    g = dy * params["scale"]
    dx = rstd * (
        g - jnp.mean(g, axis=-1, keepdims=True) - xhat * jnp.mean(g * xhat, axis=-1, keepdims=True)
    )
    return grads, dx.astype(x.dtype)


_layernorm.defvjp(_layernorm_fwd, _layernorm_bwd)


def init_rmsnorm(width: int) -> Params:
    return {"scale": jnp.ones((width,), jnp.float32)}


def rmsnorm(params: Params, x: Array, *, eps: float = 1e-6) -> Array:
    """RMSNorm over the last axis; statistics in fp32, output in x's dtype."""
    xf = x.astype(stats_dtype(x))
    y = xf * jax.lax.rsqrt(jnp.mean(jnp.square(xf), axis=-1, keepdims=True) + eps)
    return (y * params["scale"]).astype(x.dtype)


# --- MLP -----------------------------------------------------------------------------------------
def gelu(x: Array, *, approximate: bool = True) -> Array:
    """GELU (tanh approximation by default). Its backward pass keeps only x (a custom VJP;
    autodiff of the tanh form would keep about five intermediates of x's size)."""
    return _gelu(x, approximate)


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def _gelu(x, approximate):
    return jax.nn.gelu(x, approximate=approximate)


def _gelu_fwd(x, approximate):
    return jax.nn.gelu(x, approximate=approximate), x


def _gelu_bwd(approximate, x, dy):
    xf = x.astype(stats_dtype(x))
    if approximate:  # d/dx of 0.5 x (1 + tanh(c (x + a x^3)))
        c, a = math.sqrt(2.0 / math.pi), 0.044715
        t = jnp.tanh(c * (xf + a * xf**3))
        d = 0.5 * (1.0 + t) + 0.5 * xf * (1.0 - t * t) * c * (1.0 + 3.0 * a * xf * xf)
    else:  # d/dx of x Phi(x) = Phi(x) + x phi(x)
        d = 0.5 * (1.0 + jax.lax.erf(xf / math.sqrt(2.0)))
        d = d + xf * jnp.exp(-0.5 * xf * xf) / math.sqrt(2.0 * math.pi)
    return ((dy.astype(xf.dtype) * d).astype(x.dtype),)


_gelu.defvjp(_gelu_fwd, _gelu_bwd)


def init_mlp(key: Array, width: int, hidden: int, *, out_std: float | None = None) -> Params:
    """Two dense layers; `out_std` lets a residual stack shrink the output projection (GPT-2)."""
    k1, k2 = jax.random.split(key)
    return {"fc": init_dense(k1, width, hidden), "proj": init_dense(k2, hidden, width, std=out_std)}


def mlp(params: Params, x: Array, *, dtype=None, approximate_gelu: bool = True) -> Array:
    """x [..., width] -> dense -> GELU -> dense -> [..., width]."""
    h = gelu(dense(params["fc"], x, dtype=dtype), approximate=approximate_gelu)
    return dense(params["proj"], h, dtype=dtype)
