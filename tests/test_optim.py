"""Optimizers against a NumPy re-derivation, clipping exactness, frozen subtrees, schedules, EMA."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gr2jax import optim


def _params():
    k1, k2 = jax.random.split(jax.random.key(0))
    return {
        "dense": {"w": jax.random.normal(k1, (3, 4)), "b": jnp.zeros((4,))},
        "norm": {"scale": jnp.ones((4,))},
        "embed": {"table": jax.random.normal(k2, (5, 4))},
    }


def _grads(step, params):
    # Deterministic, step-dependent gradients.
    return jax.tree.map(lambda p: jnp.sin(p * (step + 1) + step), params)


def _numpy_adamw(params, steps, lr_fn, b1, b2, eps, wd, decay_keys):
    p = {k: {n: np.asarray(v, np.float64) for n, v in d.items()} for k, d in params.items()}
    m = jax.tree.map(np.zeros_like, p)
    v = jax.tree.map(np.zeros_like, p)
    for t in range(steps):
        g = jax.tree.map(
            lambda x: np.asarray(x, np.float64),
            _grads(t, jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), p)),
        )
        lr = lr_fn(t)
        for k in p:
            for n in p[k]:
                m[k][n] = b1 * m[k][n] + (1 - b1) * g[k][n]
                v[k][n] = b2 * v[k][n] + (1 - b2) * g[k][n] ** 2
                mh = m[k][n] / (1 - b1 ** (t + 1))
                vh = v[k][n] / (1 - b2 ** (t + 1))
                upd = mh / (np.sqrt(vh) + eps)
                if (k, n) in decay_keys:
                    upd = upd + wd * p[k][n]
                p[k][n] = p[k][n] - lr * upd
    return p


def test_adamw_matches_numpy_over_many_steps_with_schedule_and_decay_mask():
    params = _params()
    sched = optim.warmup_cosine(1e-2, warmup_steps=5, total_steps=40)
    opt = optim.adamw(sched, b1=0.9, b2=0.99, eps=1e-8, weight_decay=0.1)
    state = opt.init(params)

    @jax.jit
    def step(params, state, t):
        updates, state = opt.update(_grads(t, params), state, params)
        return optim.apply_updates(params, updates), state

    p = params
    for t in range(40):
        p, state = step(p, state, t)
    want = _numpy_adamw(
        params, 40, lambda t: float(sched(t)), 0.9, 0.99, 1e-8, 0.1, {("dense", "w")}
    )
    for k in want:
        for n in want[k]:
            np.testing.assert_allclose(
                p[k][n], want[k][n], rtol=2e-4, atol=2e-5, err_msg=f"{k}/{n}"
            )


def test_default_decay_mask_excludes_biases_norms_embeddings():
    mask = optim.default_decay_mask(_params())
    assert mask == {
        "dense": {"w": True, "b": False},
        "norm": {"scale": False},
        "embed": {"table": False},
    }


def test_clipping_leaves_small_gradients_and_scales_large_ones_exactly():
    small = {"a": jnp.array([0.3, 0.4])}  # norm 0.5
    clipped, norm = optim.clip_by_global_norm(small, 1.0)
    np.testing.assert_array_equal(clipped["a"], small["a"])
    assert float(norm) == pytest.approx(0.5)
    large = {"a": jnp.array([3.0, 4.0]), "b": jnp.array([[12.0]])}  # norm 13
    clipped, norm = optim.clip_by_global_norm(large, 1.0)
    assert float(norm) == pytest.approx(13.0)
    assert float(optim.global_norm(clipped)) == pytest.approx(1.0, rel=1e-6)
    np.testing.assert_allclose(clipped["a"], np.array([3.0, 4.0]) / 13.0, rtol=1e-6)


def test_frozen_subtrees_stay_bit_identical_and_hold_no_state():
    params = _params()
    trainable = optim.mask_by_prefix(params, ("embed", "norm/scale"))
    assert trainable["embed"]["table"] is False and trainable["dense"]["w"] is True
    opt = optim.adamw(1e-1, weight_decay=0.5, trainable=trainable, max_grad_norm=1.0)
    state = opt.init(params)
    assert state["mu"]["embed"]["table"] is None and state["nu"]["norm"]["scale"] is None
    p = params
    for t in range(3):
        updates, state = jax.jit(opt.update)(_grads(t, p), state, p)
        p = optim.apply_updates(p, updates)
    np.testing.assert_array_equal(
        np.asarray(p["embed"]["table"]).view(np.uint32),
        np.asarray(params["embed"]["table"]).view(np.uint32),
    )
    np.testing.assert_array_equal(p["norm"]["scale"], params["norm"]["scale"])
    assert not np.allclose(p["dense"]["w"], params["dense"]["w"])


def test_sgd_momentum_matches_numpy():
    params = {"w": jnp.array([1.0, -2.0])}
    opt = optim.sgd(0.1, momentum=0.9)
    state = opt.init(params)
    p, buf, want = params, np.zeros(2), np.array([1.0, -2.0])
    for t in range(10):
        g = np.cos(np.asarray(p["w"]) + t)
        updates, state = opt.update({"w": jnp.asarray(g, jnp.float32)}, state, p)
        p = optim.apply_updates(p, updates)
        buf = 0.9 * buf + g
        want = want - 0.1 * buf
        np.testing.assert_allclose(p["w"], want, rtol=1e-5)


def test_warmup_cosine_shape():
    sched = optim.warmup_cosine(1.0, warmup_steps=10, total_steps=110, final_fraction=0.1)
    assert float(sched(0)) == 0.0
    assert float(sched(5)) == pytest.approx(0.5)
    assert float(sched(10)) == pytest.approx(1.0)
    assert float(sched(60)) == pytest.approx(0.55)
    assert float(sched(110)) == pytest.approx(0.1)
    assert float(sched(500)) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="warmup_steps"):
        optim.warmup_cosine(1.0, warmup_steps=20, total_steps=10)


def test_ema_update():
    ema = optim.ema_init({"w": jnp.zeros(2)})
    for _ in range(3):
        ema = optim.ema_update(ema, {"w": jnp.ones(2)}, decay=0.5)
    np.testing.assert_allclose(ema["w"], 1 - 0.5**3)
