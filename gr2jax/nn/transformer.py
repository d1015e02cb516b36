"""Pre-LN GPT blocks and a stack of them run with `lax.scan` over stacked layer parameters.

Stacking layer parameters along a leading [L] axis and scanning keeps compile time flat in depth
(5-13 s on an H100 whatever the layer count, measured with jax 0.11.2); `remat` picks a
`jax.checkpoint` policy that trades recompute for activation memory (it pays when it buys a
larger batch).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gr2jax.nn.attention import attention, init_attention
from gr2jax.nn.core import Array, Params, init_layernorm, init_mlp, layernorm, mlp

REMAT_POLICIES = {
    "none": None,
    "full": jax.checkpoint_policies.nothing_saveable,
    "dots": jax.checkpoint_policies.dots_saveable,
    "dots_no_batch": jax.checkpoint_policies.dots_with_no_batch_dims_saveable,
}


def init_block(key: Array, width: int, *, mlp_ratio: int = 4, depth: int = 1) -> Params:
    """One pre-LN block; residual projections scaled by 1/sqrt(2 * depth) as in GPT-2."""
    k1, k2 = jax.random.split(key)
    out_std = (1.0 / width**0.5) / (2 * depth) ** 0.5
    return {
        "ln1": init_layernorm(width),
        "attn": init_attention(k1, width, out_std=out_std),
        "ln2": init_layernorm(width),
        "mlp": init_mlp(k2, width, mlp_ratio * width, out_std=out_std),
    }


def block(
    params: Params,
    x: Array,
    *,
    heads: int,
    mask=None,
    causal=False,
    implementation="xla",
    dtype=None,
    cache=None,
):
    """x [B, T, D] -> [B, T, D] (and the new cache when one is given)."""
    h = attention(
        params["attn"],
        layernorm(params["ln1"], x),
        heads=heads,
        mask=mask,
        causal=causal,
        implementation=implementation,
        dtype=dtype,
        cache=cache,
    )
    if cache is not None:
        h, cache = h
    x = x + h.astype(x.dtype)
    x = x + mlp(params["mlp"], layernorm(params["ln2"], x), dtype=dtype).astype(x.dtype)
    return x if cache is None else (x, cache)


def init_stack(key: Array, depth: int, width: int, *, mlp_ratio: int = 4) -> Params:
    """Parameters of `depth` blocks stacked along a leading [L] axis."""
    keys = jax.random.split(key, depth)
    return jax.vmap(lambda k: init_block(k, width, mlp_ratio=mlp_ratio, depth=depth))(keys)


def effective_unroll(unroll: int, depth: int) -> int:
    """Layers per scan iteration: `unroll`, or for 0 (auto) every layer on a GPU and one
    elsewhere. On an H100/H200 the loop costs B about 5 MFU points (the while loop's control
    and no fusion across layers); on the CPU unrolling gains nothing and compiles longer."""
    if unroll < 0:
        raise ValueError(f"unroll must be >= 0 (0 = auto), got {unroll}")
    if unroll == 0:
        return depth if jax.default_backend() == "gpu" else 1
    return min(unroll, depth)


def stack_depth(params: Params) -> int:
    return jax.tree_util.tree_leaves(params)[0].shape[0]


def init_stack_cache(
    params: Params, batch: int, max_len: int, heads: int, dtype=jnp.float32
) -> dict:
    """A KV cache per layer, stacked along [L] like the parameters."""
    depth = stack_depth(params)
    width = params["ln1"]["scale"].shape[-1]
    zeros = jnp.zeros((depth, batch, max_len, heads, width // heads), dtype)
    return {"k": zeros, "v": zeros, "length": jnp.zeros((depth,), jnp.int32)}


def stack(
    params: Params,
    x: Array,
    *,
    heads: int,
    mask=None,
    causal=False,
    implementation="xla",
    dtype=None,
    remat: str = "none",
    cache=None,
    unroll: int = 0,
):
    """Run all stacked blocks over x [B, T, D] with `lax.scan`; returns y (and the new cache).

    unroll: layers per loop iteration (0 = auto, see `effective_unroll`); unrolling trades
    compile time for no loop control between layers and fusion across their boundaries."""
    if remat not in REMAT_POLICIES:
        raise ValueError(f"remat must be one of {sorted(REMAT_POLICIES)}, got {remat!r}")

    def one_layer(h, layer):
        layer_params, layer_cache = layer
        out = block(
            layer_params,
            h,
            heads=heads,
            mask=mask,
            causal=causal,
            implementation=implementation,
            dtype=dtype,
            cache=layer_cache,
        )
        return (out, None) if layer_cache is None else out

    if remat != "none":
        one_layer = jax.checkpoint(one_layer, policy=REMAT_POLICIES[remat])
    unroll = effective_unroll(unroll, stack_depth(params))
    y, new_cache = jax.lax.scan(one_layer, x, (params, cache), unroll=unroll)
    return y if cache is None else (y, new_cache)
