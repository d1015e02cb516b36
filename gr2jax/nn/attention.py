"""Multi-head self-attention with a boolean mask, a causal flag, XLA/cuDNN kernels and a KV cache.

Shapes: x [B, T, D]; heads H, head width Dh = D / H; keys S (= T, or the cache length).
Masks are boolean, True = may attend, broadcastable to [B, H, T, S] (a [T, S] or [B, T, S] mask
is accepted and broadcast over heads). Softmax runs in fp32 whatever the compute dtype.

`implementation="xla"` is our own einsum path (runs everywhere, fp32 logits); `"cudnn"` calls
`jax.nn.dot_product_attention(implementation="cudnn")`, the fused kernel that is the largest
single win on an H100 (measured with jax 0.11.2); it needs bf16/fp16 and Dh % 8 == 0.

`StepCausal` describes a step-causal ("block-causal") pattern without a mask tensor: the tokens
come in T steps of S, a query sees the key slots of its own and earlier valid steps. Every query
step attends a key prefix with per-sample lengths: no [B, H, L, L] bias (cuDNN would otherwise
read, and XLA materialise, one per layer), and no work on the masked half of the L x L square.
Two schedules give the same values: "loop" makes T attention calls, one per query step, each
over its own copied key prefix; "batched" folds the steps into the batch and makes one call over
the whole key set with per-(sample, step) lengths (one kernel instead of T, fewer launches, at
the price of a T-fold broadcast of the keys).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.nn.core import Array, Params, dense, init_dense, stats_dtype

IMPLEMENTATIONS = ("xla", "cudnn")
STEP_SCHEDULES = ("loop", "batched")
_MASKED = -1e30  # finite, so a fully masked row gives a uniform softmax instead of NaN


def init_attention(key: Array, width: int, *, out_std: float | None = None) -> Params:
    """{"qkv": dense(D -> 3D), "out": dense(D -> D)}."""
    k1, k2 = jax.random.split(key)
    return {
        "qkv": init_dense(k1, width, 3 * width),
        "out": init_dense(k2, width, width, std=out_std),
    }


def init_kv_cache(batch: int, max_len: int, heads: int, head_dim: int, dtype=jnp.float32) -> dict:
    """An empty decoding cache: keys/values [B, S_max, H, Dh] and the number of filled slots."""
    zeros = jnp.zeros((batch, max_len, heads, head_dim), dtype)
    return {"k": zeros, "v": zeros, "length": jnp.zeros((), jnp.int32)}


@dataclasses.dataclass(frozen=True)
class StepCausal:
    """Step-causal attention over `steps` x `step_len` tokens.

    Query token i (step t_i) may attend key token j (step t_j, slot s_j within its step) iff
    t_j <= t_i, s_j is in `key_slots`, and t_j >= first_valid[b]. first_valid [B] int32 is the
    first real step of each sample when the real steps form one contiguous run (right-aligned
    histories: padding first; left-aligned: padding last, which no real query can see); None =
    all steps real. Query rows of padded steps get finite values that no real row depends on.
    """

    steps: int
    step_len: int
    key_slots: tuple[int, ...]
    first_valid: Array | None = None
    schedule: str = "loop"  # "loop" | "batched": how the kernels run, not what they compute

    def __post_init__(self):
        if not self.key_slots or not all(0 <= s < self.step_len for s in self.key_slots):
            raise ValueError(
                f"StepCausal.key_slots={self.key_slots}: need at least one slot in "
                f"[0, {self.step_len})"
            )
        if self.schedule not in STEP_SCHEDULES:
            raise ValueError(
                f"StepCausal.schedule must be one of {STEP_SCHEDULES}, got {self.schedule!r}"
            )

    @staticmethod
    def from_step_mask(
        steps, step_len, key_slots, step_mask: Array, schedule: str = "loop"
    ) -> StepCausal:
        """step_mask [B, T] bool, True on one contiguous run of real steps."""
        first = jnp.argmax(step_mask.astype(jnp.int32), axis=1).astype(jnp.int32)
        return StepCausal(steps, step_len, tuple(int(s) for s in key_slots), first, schedule)

    def dense(self) -> Array:
        """The same pattern as a boolean mask [B|1, 1, L, L] (for tests and references)."""
        t = np.repeat(np.arange(self.steps), self.step_len)
        is_key = np.isin(np.tile(np.arange(self.step_len), self.steps), self.key_slots)
        base = jnp.asarray((t[None, :] <= t[:, None]) & is_key[None, :])[None, None]
        if self.first_valid is None:
            return base
        real_key = jnp.asarray(t)[None, :] >= self.first_valid[:, None]  # [B, L]
        return base & real_key[:, None, None, :]


# A pytree (first_valid is the only array), so a StepCausal can cross jit / scan boundaries.
jax.tree_util.register_dataclass(
    StepCausal,
    data_fields=["first_valid"],
    meta_fields=["steps", "step_len", "key_slots", "schedule"],
)


def _step_causal_attention(q: Array, k: Array, v: Array, m: StepCausal, implementation: str):
    """q/k/v [B, L, H, Dh] with L = steps * step_len -> [B, L, H, Dh]."""
    b, length, h, dh = q.shape
    if length != m.steps * m.step_len:
        raise ValueError(f"StepCausal: {m.steps} x {m.step_len} tokens, got a sequence of {length}")
    slots = np.asarray(m.key_slots)
    n = len(slots)
    # A run of consecutive slots (GR-2: the observation tokens lead each step) is a slice;
    # anything else a gather (whose gradient is a scatter-add).
    pick = slice(slots[0], slots[0] + n) if (np.diff(slots) == 1).all() else slots
    q = q.reshape(b, m.steps, m.step_len, h, dh)
    k = k.reshape(b, m.steps, m.step_len, h, dh)[:, :, pick]  # [B, T, n, H, Dh]
    v = v.reshape(b, m.steps, m.step_len, h, dh)[:, :, pick]
    if m.schedule == "batched":
        y = _step_causal_batched(q, k, v, m.first_valid, implementation)
        return y.reshape(b, length, h, dh)
    outs = []
    for t in range(m.steps):
        # Steps t, t-1, ..., 0: the keys a step-t query may see are then a prefix, so padding
        # (steps before first_valid) is cut by a per-sample length, which cuDNN takes natively.
        kt = k[:, t::-1].reshape(b, (t + 1) * n, h, dh)
        vt = v[:, t::-1].reshape(b, (t + 1) * n, h, dh)
        if m.first_valid is None:
            lengths = None
        else:
            lengths = jnp.clip((t + 1 - m.first_valid) * n, n, (t + 1) * n).astype(jnp.int32)
        if implementation == "cudnn":
            y = _cudnn_attention(q[:, t], kt, vt, lengths=lengths)
        else:
            mask = None
            if lengths is not None:
                mask = (jnp.arange((t + 1) * n)[None, :] < lengths[:, None])[:, None, None, :]
            y = dot_product_attention_xla(q[:, t], kt, vt, mask)
        outs.append(y)
    return jnp.stack(outs, axis=1).reshape(b, length, h, dh)


def _step_causal_batched(q: Array, k: Array, v: Array, first_valid, implementation: str) -> Array:
    """q [B, T, S, H, Dh], obs keys/values k/v [B, T, n, H, Dh] -> [B * T, S, H, Dh].

    The T query steps become T * B rows of one attention call. Each row sees the whole key set
    [T * n], cut by a per-row length to the steps it may attend. Lengths cut the end of the key
    set, so padding steps (before first_valid) are first rolled to the end, per sample; the
    real steps then start at key 0 and step t's keys are the prefix (t + 1 - first_valid) * n.
    """
    b, t, s, h, dh = q.shape
    n = k.shape[2]
    steps = jnp.arange(t, dtype=jnp.int32)
    if first_valid is None:
        first_valid = jnp.zeros((b,), jnp.int32)
    else:  # roll each sample's steps left by first_valid: [fv, ..., T-1, 0, ..., fv-1]
        order = (steps[None, :] + first_valid[:, None]) % t  # [B, T]
        k = jnp.take_along_axis(k, order[:, :, None, None, None], axis=1)
        v = jnp.take_along_axis(v, order[:, :, None, None, None], axis=1)
    # Rows of padded steps (t < first_valid) get the first real step's keys: finite, unused.
    lengths = jnp.clip(steps[None, :] + 1 - first_valid[:, None], 1, t) * n  # [B, T]
    kb = jnp.broadcast_to(k.reshape(b, 1, t * n, h, dh), (b, t, t * n, h, dh))
    vb = jnp.broadcast_to(v.reshape(b, 1, t * n, h, dh), (b, t, t * n, h, dh))
    qb, kb, vb = (a.reshape(b * t, *a.shape[2:]) for a in (q, kb, vb))
    lengths = lengths.reshape(b * t).astype(jnp.int32)
    if implementation == "cudnn":
        return _cudnn_attention(qb, kb, vb, lengths=lengths)
    mask = (jnp.arange(t * n)[None, :] < lengths[:, None])[:, None, None, :]
    return dot_product_attention_xla(qb, kb, vb, mask)


def _as_4d_mask(mask: Array | None) -> Array | None:
    if mask is None:
        return None
    mask = jnp.asarray(mask, bool)
    if mask.ndim == 2:
        return mask[None, None]
    if mask.ndim == 3:
        return mask[:, None]
    if mask.ndim == 4:
        return mask
    raise ValueError(
        f"attention mask must have 2, 3 or 4 dims ([T,S], [B,T,S], [B,H,T,S]), got {mask.shape}"
    )


def _combine(a: Array | None, b: Array | None) -> Array | None:
    if a is None:
        return b
    if b is None:
        return a
    return jnp.logical_and(a, b)


def causal_mask(t: int, s: int | None = None, offset: int | Array = 0) -> Array:
    """[T, S] bool: query t (at absolute position offset + t) may see keys at positions <= it."""
    s = t if s is None else s
    q_pos = jnp.arange(t)[:, None] + offset
    return jnp.arange(s)[None, :] <= q_pos


def dot_product_attention_xla(q: Array, k: Array, v: Array, mask: Array | None) -> Array:
    """q [B, T, H, Dh], k/v [B, S, H, Dh], mask [B|1, H|1, T, S] -> [B, T, H, Dh]."""
    scale = q.shape[-1] ** -0.5
    acc = stats_dtype(q)
    logits = jnp.einsum("bthd,bshd->bhts", q, k, preferred_element_type=acc) * scale
    if mask is not None:
        logits = jnp.where(mask, logits, _MASKED)
    probs = jax.nn.softmax(logits, axis=-1)
    return jnp.einsum("bhts,bshd->bthd", probs.astype(v.dtype), v)


def pad_to_even(q: Array, k: Array, v: Array, lengths: Array | None, bias: Array | None):
    """Pads an odd query length T and an odd key length S to even ones, exactly.

    cuDNN's fused kernel has no backward pass for an odd T or S under a padding mask or bias
    (jax raises "Unsupported sequence length Q .., KV .." at the first training step; GR-2's
    steps are odd: 67 tokens for S, 257 for B). A zero query row is added (its output is
    sliced off by the caller) and a zero key that `lengths` (the real key count per sample,
    [B] int32) and a masked bias column hide, so every real query sees exactly its own keys.
    bias: [B|1, H|1, T, S], whole in its last two dims as cuDNN requires (T = 1 is a real
    length there, not a broadcast). Returns (q, k, v, lengths, bias) with T and S even;
    lengths is None only when nothing was padded and none was given.
    """
    b, t, _, _ = q.shape
    s = k.shape[1]
    if t % 2:
        q = jnp.pad(q, ((0, 0), (0, 1), (0, 0), (0, 0)))
        if bias is not None:
            bias = jnp.pad(bias, ((0, 0), (0, 0), (0, 1), (0, 0)))
    if s % 2:
        k = jnp.pad(k, ((0, 0), (0, 1), (0, 0), (0, 0)))
        v = jnp.pad(v, ((0, 0), (0, 1), (0, 0), (0, 0)))
        if lengths is None:
            lengths = jnp.full((b,), s, jnp.int32)
        if bias is not None:
            bias = jnp.pad(bias, ((0, 0), (0, 0), (0, 0), (0, 1)), constant_values=_MASKED)
    return q, k, v, lengths, bias


def check_cudnn(dtype) -> None:
    """cuDNN's fused kernel needs a CUDA GPU and fp16 / bf16 inputs: refused as a ConfigError
    (one line at the command line) instead of jax's RuntimeError / NotImplementedError from
    deep inside the first traced step."""
    from gr2jax.config import ConfigError

    if jnp.dtype(dtype) not in (jnp.bfloat16, jnp.float16):
        raise ConfigError(
            f"attention=cudnn runs in bfloat16 or float16, not {jnp.dtype(dtype).name}; "
            "add dtype=bfloat16"
        )
    if jax.default_backend() != "gpu":
        raise ConfigError(
            f"attention=cudnn needs a CUDA GPU (this backend is {jax.default_backend()}); "
            "use attention=xla"
        )


def _cudnn_attention(
    q: Array, k: Array, v: Array, *, lengths=None, bias=None, causal: bool = False
) -> Array:
    """jax's fused cuDNN kernel at any T and S (see pad_to_even) -> [B, T, H, Dh]."""
    check_cudnn(q.dtype)
    t = q.shape[1]
    q, k, v, lengths, bias = pad_to_even(q, k, v, lengths, bias)
    y = jax.nn.dot_product_attention(
        q,
        k,
        v,
        bias=bias,
        key_value_seq_lengths=lengths,
        is_causal=causal,
        implementation="cudnn",
    )
    return y[:, :t]


def _dot_product_attention_cudnn(
    q: Array, k: Array, v: Array, mask: Array | None, causal: bool
) -> Array:
    # A boolean mask goes in as an additive bias so that any broadcastable block pattern works;
    # cuDNN wants its last two dims whole ([T, S]), batch and heads may stay broadcast.
    bias = None
    if mask is not None:
        bias = jnp.where(mask, 0.0, _MASKED).astype(q.dtype)
        bias = jnp.broadcast_to(bias, bias.shape[:2] + (q.shape[1], k.shape[1]))
    return _cudnn_attention(q, k, v, bias=bias, causal=causal)


def attention(
    params: Params,
    x: Array,
    *,
    heads: int,
    mask: Array | None = None,
    causal: bool = False,
    implementation: str = "xla",
    dtype=None,
    cache: dict | None = None,
):
    """Self-attention over x [B, T, D] -> [B, T, D].

    With `cache` (from `init_kv_cache`), the T new positions are written after the
    `cache["length"]` filled ones, attention runs over the whole cache (unfilled slots masked),
    `mask` (if any) is indexed [.., T, S_max], and the result is `(y, new_cache)`.
    """
    if implementation not in IMPLEMENTATIONS:
        raise ValueError(
            f"attention implementation must be one of {IMPLEMENTATIONS}, got {implementation!r}"
        )
    b, t, d = x.shape
    if d % heads:
        raise ValueError(f"width {d} is not divisible by heads={heads}")
    dtype = x.dtype if dtype is None else dtype
    qkv = dense(params["qkv"], x, dtype=dtype).reshape(b, t, 3, heads, d // heads)
    q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
    if isinstance(mask, StepCausal):
        if cache is not None or causal:
            raise ValueError("a StepCausal mask takes no KV cache and no causal flag")
        y = _step_causal_attention(q, k, v, mask, implementation)
        return dense(params["out"], y.reshape(b, t, d), dtype=dtype)
    mask = _as_4d_mask(mask)

    new_cache = None
    if cache is not None:
        start = cache["length"]
        k_all = jax.lax.dynamic_update_slice(
            cache["k"], k.astype(cache["k"].dtype), (0, start, 0, 0)
        )
        v_all = jax.lax.dynamic_update_slice(
            cache["v"], v.astype(cache["v"].dtype), (0, start, 0, 0)
        )
        new_cache = {"k": k_all, "v": v_all, "length": start + t}
        s_max = k_all.shape[1]
        filled = (jnp.arange(s_max) < start + t)[None, None, None, :]
        mask = _combine(mask, filled)
        if causal:
            mask = _combine(mask, causal_mask(t, s_max, offset=start)[None, None])
        k, v, causal = k_all.astype(dtype), v_all.astype(dtype), False

    if implementation == "cudnn":
        y = _dot_product_attention_cudnn(q, k, v, mask, causal)
    else:
        if causal:
            mask = _combine(mask, causal_mask(t, k.shape[1])[None, None])
        y = dot_product_attention_xla(q, k, v, mask)
    y = dense(params["out"], y.reshape(b, t, d), dtype=dtype)
    return y if cache is None else (y, new_cache)
