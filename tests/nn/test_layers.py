"""Each layer against a NumPy reference on random inputs, plus gradient checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from gr2jax import nn
from gr2jax.nn.attention import pad_to_even

RTOL = 1e-5
ATOL = 1e-5


def _rng(seed=0):
    return np.random.default_rng(seed)


def _np_layernorm(x, scale, bias, eps=1e-5):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * scale + bias


def _np_gelu_tanh(x):
    return 0.5 * x * (1 + np.tanh(np.sqrt(2 / np.pi) * (x + 0.044715 * x**3)))


def _np_softmax(z):
    z = z - z.max(-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(-1, keepdims=True)


def _np_attention(x, wqkv, bqkv, wo, bo, heads, mask):
    b, t, d = x.shape
    qkv = (x @ wqkv + bqkv).reshape(b, t, 3, heads, d // heads)
    q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
    logits = np.einsum("bthd,bshd->bhts", q, k) / np.sqrt(d // heads)
    logits = np.where(mask, logits, -1e30)
    y = np.einsum("bhts,bshd->bthd", _np_softmax(logits), v).reshape(b, t, d)
    return y @ wo + bo


def _np_conv_same(x, w, b, stride=1):
    kh, kw, _, c_out = w.shape
    ph, pw = (kh - 1) // 2, (kw - 1) // 2
    xp = np.pad(x, ((0, 0), (ph, kh - 1 - ph), (pw, kw - 1 - pw), (0, 0)))
    bsz, h, wd, _ = x.shape
    out = np.zeros((bsz, h, wd, c_out))
    for i in range(h):
        for j in range(wd):
            patch = xp[:, i : i + kh, j : j + kw, :]
            out[:, i, j] = np.einsum("bhwc,hwco->bo", patch, w)
    return (out + b)[:, ::stride, ::stride]


def _np_groupnorm(x, groups, scale, bias, eps=1e-6):
    b, h, w, c = x.shape
    xg = x.reshape(b, h, w, groups, c // groups)
    mu = xg.mean(axis=(1, 2, 4), keepdims=True)
    var = xg.var(axis=(1, 2, 4), keepdims=True)
    return ((xg - mu) / np.sqrt(var + eps)).reshape(b, h, w, c) * scale + bias


def test_dense_matches_numpy():
    params = nn.init_dense(jax.random.key(0), 5, 7)
    x = _rng().normal(size=(3, 4, 5)).astype(np.float32)
    want = x @ np.asarray(params["w"]) + np.asarray(params["b"])
    np.testing.assert_allclose(nn.dense(params, jnp.asarray(x)), want, rtol=RTOL, atol=ATOL)


def test_dense_compute_dtype_bf16_keeps_fp32_params():
    params = nn.init_dense(jax.random.key(0), 8, 8)
    y = nn.dense(params, jnp.ones((2, 8)), dtype=jnp.bfloat16)
    assert y.dtype == jnp.bfloat16 and params["w"].dtype == jnp.float32


def test_embedding_lookup():
    params = nn.init_embedding(jax.random.key(1), 11, 4)
    ids = np.array([[0, 3], [10, 3]])
    np.testing.assert_array_equal(nn.embedding(params, ids), np.asarray(params["table"])[ids])


def test_layernorm_and_rmsnorm_match_numpy():
    x = _rng(1).normal(size=(2, 3, 6)).astype(np.float32) * 3 + 1
    params = {
        "scale": jnp.asarray(_rng(2).normal(size=6), jnp.float32),
        "bias": jnp.asarray(_rng(3).normal(size=6), jnp.float32),
    }
    want = _np_layernorm(x, np.asarray(params["scale"]), np.asarray(params["bias"]))
    np.testing.assert_allclose(nn.layernorm(params, jnp.asarray(x)), want, rtol=1e-4, atol=1e-5)
    rms = x / np.sqrt((x**2).mean(-1, keepdims=True) + 1e-6) * np.asarray(params["scale"])
    got = nn.rmsnorm({"scale": params["scale"]}, jnp.asarray(x))
    np.testing.assert_allclose(got, rms, rtol=1e-4, atol=1e-5)


def test_norms_compute_in_fp32_for_bf16_inputs():
    # Large offset: a bf16 mean/variance would lose the signal entirely.
    x = (jnp.arange(8, dtype=jnp.float32) + 1000.0).astype(jnp.bfloat16)[None]
    y = nn.layernorm(nn.init_layernorm(8), x)
    assert y.dtype == jnp.bfloat16
    assert float(jnp.std(y.astype(jnp.float32))) > 0.9


def test_mlp_matches_numpy():
    params = nn.init_mlp(jax.random.key(2), 6, 12)
    x = _rng(4).normal(size=(2, 6)).astype(np.float32)
    p = jax.tree.map(np.asarray, params)
    h = _np_gelu_tanh(x @ p["fc"]["w"] + p["fc"]["b"])
    want = h @ p["proj"]["w"] + p["proj"]["b"]
    np.testing.assert_allclose(nn.mlp(params, jnp.asarray(x)), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("causal", [False, True])
def test_attention_matches_numpy(causal):
    b, t, d, heads = 2, 5, 8, 2
    params = nn.init_attention(jax.random.key(3), d)
    x = _rng(5).normal(size=(b, t, d)).astype(np.float32)
    mask = _rng(6).random((b, t, t)) > 0.3
    mask[:, :, 0] = True  # every query sees at least one key
    full = mask[:, None] & (np.tril(np.ones((t, t), bool)) if causal else True)
    p = jax.tree.map(np.asarray, params)
    want = _np_attention(x, p["qkv"]["w"], p["qkv"]["b"], p["out"]["w"], p["out"]["b"], heads, full)
    got = nn.attention(params, jnp.asarray(x), heads=heads, mask=mask, causal=causal)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_attention_rejects_bad_arguments():
    params = nn.init_attention(jax.random.key(0), 8)
    with pytest.raises(ValueError, match="implementation"):
        nn.attention(params, jnp.ones((1, 2, 8)), heads=2, implementation="flash")
    with pytest.raises(ValueError, match="divisible"):
        nn.attention(params, jnp.ones((1, 2, 8)), heads=3)
    if jax.default_backend() != "gpu":  # one line at the command line, not jax's RuntimeError
        from gr2jax.config import ConfigError

        with pytest.raises(ConfigError, match="attention=cudnn needs a CUDA GPU"):
            nn.attention(params, jnp.ones((1, 2, 8), jnp.bfloat16), heads=2, implementation="cudnn")
    from gr2jax.config import ConfigError

    with pytest.raises(ConfigError, match="runs in bfloat16 or float16, not float32"):
        nn.attention(params, jnp.ones((1, 2, 8)), heads=2, implementation="cudnn")


def test_kv_cache_decoding_equals_full_causal_pass():
    b, t, d, heads = 2, 6, 8, 2
    params = nn.init_attention(jax.random.key(4), d)
    x = jnp.asarray(_rng(7).normal(size=(b, t, d)), jnp.float32)
    full = nn.attention(params, x, heads=heads, causal=True)
    cache = nn.init_kv_cache(b, 8, heads, d // heads)
    # Prefill 3 positions, then decode one at a time.
    y0, cache = nn.attention(params, x[:, :3], heads=heads, causal=True, cache=cache)
    outs = [y0]
    for i in range(3, t):
        yi, cache = nn.attention(params, x[:, i : i + 1], heads=heads, causal=True, cache=cache)
        outs.append(yi)
    np.testing.assert_allclose(jnp.concatenate(outs, 1), full, rtol=1e-5, atol=1e-5)
    assert int(cache["length"]) == t


def test_conv2d_matches_numpy_same_and_strided():
    params = nn.init_conv2d(jax.random.key(5), 3, 4, kernel=3)
    x = _rng(8).normal(size=(2, 6, 6, 3)).astype(np.float32)
    p = jax.tree.map(np.asarray, params)
    want = _np_conv_same(x, p["w"], p["b"])
    np.testing.assert_allclose(nn.conv2d(params, jnp.asarray(x)), want, rtol=1e-4, atol=1e-5)
    # Stride 2 with SAME padding on an even size samples pixels 0, 2, 4 with padding (0, 1): the
    # NumPy reference pads (1, 1) so compare against an explicit-padding conv instead.
    y = nn.conv2d(params, jnp.asarray(x), stride=2, padding=((1, 1), (1, 1)))
    np.testing.assert_allclose(y, want[:, ::2, ::2], rtol=1e-4, atol=1e-5)


def test_groupnorm_matches_numpy():
    x = _rng(9).normal(size=(2, 4, 4, 8)).astype(np.float32) * 2 + 3
    params = {
        "scale": jnp.asarray(_rng(10).normal(size=8), jnp.float32),
        "bias": jnp.asarray(_rng(11).normal(size=8), jnp.float32),
    }
    want = _np_groupnorm(x, 4, np.asarray(params["scale"]), np.asarray(params["bias"]))
    got = nn.groupnorm(params, jnp.asarray(x), groups=4)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="divisible"):
        nn.groupnorm(params, jnp.asarray(x), groups=3)


def test_resblock_is_identity_at_init_and_projects_width():
    x = jnp.asarray(_rng(12).normal(size=(1, 4, 4, 8)), jnp.float32)
    same = nn.init_resblock(jax.random.key(6), 8, 8)
    np.testing.assert_allclose(nn.resblock(same, x, groups=4), x, atol=1e-5)
    wider = nn.init_resblock(jax.random.key(7), 8, 16)
    assert nn.resblock(wider, x, groups=4).shape == (1, 4, 4, 16)
    # Trained (a random second conv), the whole block against NumPy: GN-swish-conv twice plus
    # the 1x1 skip projection.
    wider["conv2"]["w"] = jax.random.normal(jax.random.key(8), wider["conv2"]["w"].shape) * 0.1
    p = jax.tree.map(np.asarray, wider)

    def swish(v):
        return v / (1 + np.exp(-v))

    xn = np.asarray(x, np.float64)
    norm1, norm2 = p["norm1"], p["norm2"]
    h = _np_conv_same(swish(_np_groupnorm(xn, 4, norm1["scale"], norm1["bias"])), *_wb(p["conv1"]))
    h = _np_conv_same(swish(_np_groupnorm(h, 4, norm2["scale"], norm2["bias"])), *_wb(p["conv2"]))
    want = _np_conv_same(xn, *_wb(p["skip"])) + h
    np.testing.assert_allclose(nn.resblock(wider, x, groups=4), want, rtol=1e-4, atol=1e-4)


def _wb(conv):
    return conv["w"], conv.get("b", 0.0)


def test_upsample_nearest():
    x = jnp.arange(4.0).reshape(1, 2, 2, 1)
    y = nn.upsample_nearest(x)
    assert y.shape == (1, 4, 4, 1)
    np.testing.assert_array_equal(y, np.repeat(np.repeat(np.asarray(x), 2, 1), 2, 2))


def test_stack_scan_equals_python_loop_and_remat_policies():
    depth, d, heads = 3, 8, 2
    params = nn.init_stack(jax.random.key(8), depth, d)
    x = jnp.asarray(_rng(13).normal(size=(2, 5, d)), jnp.float32)
    h = x
    for i in range(depth):
        h = nn.block(jax.tree.map(lambda p, i=i: p[i], params), h, heads=heads, causal=True)
    for remat in ("none", "full", "dots"):
        for unroll in (0, 1, 2, depth):  # 2: a partial unroll with a remainder layer
            y = nn.stack(params, x, heads=heads, causal=True, remat=remat, unroll=unroll)
            np.testing.assert_allclose(y, h, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="remat"):
        nn.stack(params, x, heads=heads, remat="sometimes")
    with pytest.raises(ValueError, match="unroll must be >= 0"):
        nn.stack(params, x, heads=heads, unroll=-1)


def test_unrolled_stack_gives_the_scans_gradients_and_auto_unroll_follows_the_backend():
    depth, d, heads = 3, 8, 2
    params = nn.init_stack(jax.random.key(8), depth, d)
    x = jnp.asarray(_rng(14).normal(size=(2, 5, d)), jnp.float32)
    loss = lambda p, u: jnp.sum(nn.stack(p, x, heads=heads, causal=True, unroll=u) ** 2)  # noqa: E731
    g_scan, g_unrolled = jax.grad(loss)(params, 1), jax.grad(loss)(params, depth)
    for a, b in zip(jax.tree.leaves(g_scan), jax.tree.leaves(g_unrolled), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert nn.effective_unroll(0, 13) == (13 if jax.default_backend() == "gpu" else 1)
    assert nn.effective_unroll(20, 13) == 13 and nn.effective_unroll(4, 13) == 4


def test_stack_with_cache_matches_full_pass():
    depth, d, heads, t = 2, 8, 2, 4
    params = nn.init_stack(jax.random.key(9), depth, d)
    x = jnp.asarray(_rng(14).normal(size=(1, t, d)), jnp.float32)
    full = nn.stack(params, x, heads=heads, causal=True)
    cache = nn.init_stack_cache(params, 1, t, heads)
    y1, cache = nn.stack(params, x[:, :2], heads=heads, causal=True, cache=cache)
    y2, cache = nn.stack(params, x[:, 2:], heads=heads, causal=True, cache=cache)
    np.testing.assert_allclose(jnp.concatenate([y1, y2], 1), full, rtol=1e-5, atol=1e-5)


# --- gradients of the layers we write by hand (attention, norms, conv, resblock) ------------------
def test_gradients_layernorm_rmsnorm_groupnorm():
    with jax.enable_x64():
        x = jnp.asarray(_rng(15).normal(size=(2, 2, 2, 4)), jnp.float64)
        ln = jax.tree.map(lambda a: a.astype(jnp.float64) + 0.1, nn.init_layernorm(4))
        check_grads(lambda p, x: nn.layernorm(p, x), (ln, x), order=1, modes=["rev"], eps=1e-4)
        check_grads(
            lambda p, x: nn.rmsnorm(p, x), ({"scale": ln["scale"]}, x), order=1, modes=["rev"]
        )
        check_grads(lambda p, x: nn.groupnorm(p, x, groups=2), (ln, x), order=1, modes=["rev"])


def _plain_layernorm(params, x, eps=1e-5):  # autodiff's reference for the custom VJP
    xf = x.astype(jnp.promote_types(x.dtype, jnp.float32))
    mean = xf.mean(-1, keepdims=True)
    y = (xf - mean) * jax.lax.rsqrt(((xf - mean) ** 2).mean(-1, keepdims=True) + eps)
    y = y * params["scale"]
    return (y + params["bias"] if "bias" in params else y).astype(x.dtype)


@pytest.mark.parametrize("bias", [True, False])
def test_layernorm_custom_vjp_equals_autodiff(bias):
    x = jnp.asarray(_rng(30).normal(size=(3, 5, 8)) * 2 + 0.5, jnp.float32)
    params = {"scale": jnp.asarray(_rng(31).normal(size=8), jnp.float32)}
    if bias:
        params["bias"] = jnp.asarray(_rng(32).normal(size=8), jnp.float32)
    w = jnp.asarray(_rng(33).normal(size=x.shape), jnp.float32)  # a non-trivial cotangent
    got = jax.grad(lambda p, x: jnp.sum(nn.layernorm(p, x) * w), argnums=(0, 1))(params, x)
    want = jax.grad(lambda p, x: jnp.sum(_plain_layernorm(p, x) * w), argnums=(0, 1))(params, x)
    for g, r in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("approximate", [True, False])
def test_gelu_custom_vjp_equals_autodiff(approximate):
    x = jnp.linspace(-6.0, 6.0, 241)
    got = jax.grad(lambda x: jnp.sum(nn.gelu(x, approximate=approximate) * x))(x)
    want = jax.grad(lambda x: jnp.sum(jax.nn.gelu(x, approximate=approximate) * x))(x)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)  # fp32 rounding near 0
    with jax.enable_x64():
        x64 = jnp.linspace(-3.0, 3.0, 13, dtype=jnp.float64)
        check_grads(lambda x: nn.gelu(x, approximate=approximate), (x64,), 1, modes=["rev"])
    xb = x.astype(jnp.bfloat16)
    assert jax.grad(lambda x: jnp.sum(nn.gelu(x).astype(jnp.float32)))(xb).dtype == jnp.bfloat16


def test_norm_and_gelu_backward_keep_only_their_input():
    from jax._src.ad_checkpoint import saved_residuals

    x = jnp.zeros((4, 16, 32), jnp.bfloat16)
    params = nn.init_layernorm(32)

    def big(residuals):  # residuals of x's size or larger (not the [.., 1] row statistics)
        return [(a.dtype, a.shape) for a, _ in residuals if a.size >= x.size]

    ln = saved_residuals(lambda x: jnp.sum(nn.layernorm(params, x).astype(jnp.float32)), x)
    assert big(ln) == [(jnp.bfloat16, x.shape)]  # x itself, no fp32 copies
    ge = saved_residuals(lambda x: jnp.sum(nn.gelu(x).astype(jnp.float32)), x)
    assert big(ge) == [(jnp.bfloat16, x.shape)]


def test_gradients_attention_and_resblock():
    with jax.enable_x64():
        params = jax.tree.map(
            lambda a: a.astype(jnp.float64), nn.init_attention(jax.random.key(10), 4)
        )
        x = jnp.asarray(_rng(16).normal(size=(1, 3, 4)), jnp.float64)
        check_grads(
            lambda p, x: nn.attention(p, x, heads=2, causal=True),
            (params, x),
            order=1,
            modes=["rev"],
            atol=1e-4,
            rtol=1e-4,
        )
        res = jax.tree.map(
            lambda a: a.astype(jnp.float64) + 0.01, nn.init_resblock(jax.random.key(11), 4, 4)
        )
        xi = jnp.asarray(_rng(17).normal(size=(1, 3, 3, 4)), jnp.float64)
        check_grads(
            lambda p, x: nn.resblock(p, x, groups=2),
            (res, xi),
            order=1,
            modes=["rev"],
            atol=1e-4,
            rtol=1e-4,
        )


def _step_causal_case(
    first_valid, steps=4, step_len=5, key_slots=(0, 1, 3), b=3, heads=2, schedule="loop"
):
    rng = np.random.default_rng(3)
    width = 8
    params = nn.init_attention(jax.random.key(4), width)
    x = jnp.asarray(rng.normal(size=(b, steps * step_len, width)).astype(np.float32))
    fv = None if first_valid is None else jnp.asarray(first_valid, jnp.int32)
    pattern = nn.StepCausal(steps, step_len, key_slots, fv, schedule)
    return params, x, pattern, heads


@pytest.mark.parametrize("schedule", nn.STEP_SCHEDULES)
@pytest.mark.parametrize("first_valid", [None, [0, 2, 3]])
def test_step_causal_attention_equals_its_dense_mask_on_real_rows(first_valid, schedule):
    params, x, pattern, heads = _step_causal_case(first_valid, schedule=schedule)
    got = nn.attention(params, x, heads=heads, mask=pattern)
    want = nn.attention(params, x, heads=heads, mask=pattern.dense())
    # NumPy check of the dense pattern itself: step(j) <= step(i), j a key slot, j real.
    t = np.repeat(np.arange(4), 5)
    slot = np.tile(np.arange(5), 4)
    fv = np.zeros(3, int) if first_valid is None else np.asarray(first_valid)
    ref = (t[None, :] <= t[:, None]) & np.isin(slot, (0, 1, 3))[None, :]
    ref = ref[None] & (t[None, None, :] >= fv[:, None, None])
    np.testing.assert_array_equal(
        np.broadcast_to(np.asarray(pattern.dense())[:, 0], (3, 20, 20)), ref
    )
    real_rows = t[None, :] >= fv[:, None]  # [B, L]
    np.testing.assert_allclose(np.asarray(got)[real_rows], np.asarray(want)[real_rows], atol=1e-5)
    assert np.isfinite(np.asarray(got)).all()  # padded rows too


def test_step_causal_from_step_mask_finds_the_first_real_step():
    step_mask = jnp.asarray([[False, False, True, True], [True, True, True, False], [True] * 4])
    pattern = nn.StepCausal.from_step_mask(4, 2, [0], step_mask)
    assert pattern.first_valid.tolist() == [2, 0, 0]


@pytest.mark.parametrize("schedule", nn.STEP_SCHEDULES)
def test_step_causal_gradients_equal_the_dense_mask(schedule):
    params, x, pattern, heads = _step_causal_case([1, 0, 2], schedule=schedule)
    real = jnp.asarray(np.repeat(np.arange(4), 5)[None, :] >= np.array([1, 0, 2])[:, None])

    def loss(p, mask):
        y = nn.attention(p, x, heads=heads, mask=mask)
        return jnp.sum(jnp.where(real[..., None], y, 0.0) ** 2)

    g1 = jax.jit(jax.grad(loss))(params, pattern)  # jitted: much faster than op by op
    g2 = jax.jit(jax.grad(loss))(params, pattern.dense())
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)


def test_step_causal_crosses_jit_as_a_pytree_and_refuses_bad_slots():
    params, x, pattern, heads = _step_causal_case([1, 0, 2])
    run = jax.jit(lambda p, x, m: nn.attention(p, x, heads=heads, mask=m))
    np.testing.assert_allclose(
        np.asarray(run(params, x, pattern)),
        np.asarray(nn.attention(params, x, heads=heads, mask=pattern)),
        atol=1e-6,
    )
    for bad in ((), (5,), (-1, 0)):
        with pytest.raises(ValueError, match="key_slots"):
            nn.StepCausal(4, 5, bad)
    with pytest.raises(ValueError, match="schedule must be one of"):
        nn.StepCausal(4, 5, (0,), schedule="unrolled")


def test_step_causal_refuses_a_cache_and_a_wrong_length():
    params, x, pattern, heads = _step_causal_case(None)
    cache = nn.init_kv_cache(3, 20, heads, 4)
    with pytest.raises(ValueError, match="no KV cache"):
        nn.attention(params, x, heads=heads, mask=pattern, cache=cache)
    with pytest.raises(ValueError, match="4 x 5 tokens"):
        nn.attention(params, x[:, :15], heads=heads, mask=pattern)


def _xla_with_lengths(q, k, v, lengths, bias):
    """The XLA kernel given what cuDNN is given: a per-sample key count and an additive bias."""
    s = k.shape[1]
    mask = None
    if lengths is not None:
        mask = (jnp.arange(s)[None, :] < lengths[:, None])[:, None, None, :]
    scale = q.shape[-1] ** -0.5
    logits = jnp.einsum("bthd,bshd->bhts", q, k) * scale
    if bias is not None:
        logits = logits + bias
    if mask is not None:
        logits = jnp.where(mask, logits, -1e30)
    return jnp.einsum("bhts,bshd->bthd", jax.nn.softmax(logits, -1), v)


@pytest.mark.parametrize(
    "t,s,with_lengths,with_bias",
    [
        (67, 34, True, False),  # GR-2 S: a 67-token step over the first step's 34 keys
        (257, 129, False, False),  # GR-2 B at full history: both odd, no lengths given
        (9, 7, True, True),
        (8, 6, False, True),  # already even: untouched
        (1, 5, True, True),  # one query (a decoding step): its bias row is real, not broadcast
    ],
)
def test_pad_to_even_is_exact_for_the_real_rows(t, s, with_lengths, with_bias):
    """cuDNN trains only even lengths; the padded call must equal the unpadded one, grads too."""
    rng = _rng(3)
    q, k, v = (jnp.asarray(rng.normal(size=(2, n, 2, 8)), jnp.float32) for n in (t, s, s))
    lengths = jnp.asarray([s, max(1, s // 2)], jnp.int32) if with_lengths else None
    bias = jnp.asarray(rng.normal(size=(2, 1, t, s)), jnp.float32) if with_bias else None

    def padded(q, k, v):
        qp, kp, vp, lp, bp = pad_to_even(q, k, v, lengths, bias)
        assert qp.shape[1] % 2 == 0 and kp.shape[1] % 2 == 0
        assert bp is None or bp.shape[-2:] == (qp.shape[1], kp.shape[1])
        return _xla_with_lengths(qp, kp, vp, lp, bp)[:, :t]

    def plain(q, k, v):
        return _xla_with_lengths(q, k, v, lengths, bias)

    # Jitted: op by op, these small attention graphs took seconds each on a 2-core CPU.
    np.testing.assert_allclose(
        jax.jit(padded)(q, k, v), jax.jit(plain)(q, k, v), rtol=1e-5, atol=1e-6
    )
    w = jnp.asarray(rng.normal(size=(2, t, 2, 8)), jnp.float32)  # a generic cotangent
    g_pad = jax.jit(jax.grad(lambda *a: (padded(*a) * w).sum(), argnums=(0, 1, 2)))(q, k, v)
    g_ref = jax.jit(jax.grad(lambda *a: (plain(*a) * w).sum(), argnums=(0, 1, 2)))(q, k, v)
    for a, b in zip(g_pad, g_ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    if t % 2 == 0 and s % 2 == 0:
        qp, kp, _, lp, _ = pad_to_even(q, k, v, lengths, bias)
        assert qp is q and kp is k and lp is lengths


@pytest.mark.parametrize("shape", [(1,), (5, 64), (3, 7, 11), (64, 256)])
def test_truncated_normal_is_the_plain_draw_of_its_shape(shape):
    # The draw is bucketed to a power-of-two length (fewer eager compiles): the numbers must
    # still be jax.random.truncated_normal's for `shape`, scaled.
    key = jax.random.key(7)
    want = 0.02 * jax.random.truncated_normal(key, -2.0, 2.0, shape, jnp.float32)
    got = nn.truncated_normal(key, shape, 0.02)
    assert got.shape == shape and got.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    # Vmapped (as init_stack draws its layers), XLA fuses the scaling: equal to an ulp.
    keys = jax.random.split(key, 3)
    batched = jax.vmap(lambda k: nn.truncated_normal(k, shape, 0.02))(keys)
    plain = jax.vmap(lambda k: 0.02 * jax.random.truncated_normal(k, -2.0, 2.0, shape))(keys)
    np.testing.assert_allclose(np.asarray(batched), np.asarray(plain), rtol=1e-6, atol=1e-9)
    assert float(jnp.abs(got).max()) <= 0.04
