"""Functional layers: `init_x(key, ...) -> params` and `x(params, inputs, ...) -> outputs`."""

from gr2jax.nn.attention import (
    IMPLEMENTATIONS,
    attention,
    causal_mask,
    dot_product_attention_xla,
    init_attention,
    init_kv_cache,
)
from gr2jax.nn.conv import (
    conv2d,
    groupnorm,
    init_conv2d,
    init_groupnorm,
    init_resblock,
    resblock,
    swish,
    upsample_nearest,
)
from gr2jax.nn.core import (
    dense,
    embedding,
    gelu,
    init_dense,
    init_embedding,
    init_layernorm,
    init_mlp,
    init_rmsnorm,
    layernorm,
    mlp,
    rmsnorm,
    truncated_normal,
)
from gr2jax.nn.transformer import (
    REMAT_POLICIES,
    block,
    init_block,
    init_stack,
    init_stack_cache,
    stack,
    stack_depth,
)

__all__ = [
    "IMPLEMENTATIONS", "REMAT_POLICIES", "attention", "block", "causal_mask", "conv2d", "dense",
    "dot_product_attention_xla", "embedding", "gelu", "groupnorm", "init_attention", "init_block",
    "init_conv2d", "init_dense", "init_embedding", "init_groupnorm", "init_kv_cache",
    "init_layernorm", "init_mlp", "init_resblock", "init_rmsnorm", "init_stack", "init_stack_cache",
    "layernorm", "mlp", "resblock", "rmsnorm", "stack", "stack_depth", "swish", "truncated_normal",
    "upsample_nearest",
]
