"""FSQ index <-> code maps, straight-through rounding, and the VQ EMA codebook update."""

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.tokenizer import quantizers as q

LEVELS = (8, 5, 5, 5)


def test_fsq_index_code_round_trip_over_all_1000_codes():
    idx = jnp.arange(1000)
    codes = q.fsq_indices_to_codes(idx, LEVELS)
    assert codes.shape == (1000, 4)
    assert len({tuple(c) for c in np.asarray(codes)}) == 1000  # a bijection, not just a round trip
    np.testing.assert_array_equal(
        np.asarray(q.fsq_codes_to_indices(codes, LEVELS)), np.arange(1000)
    )
    # every code is a fixed point of the quantiser's grid, within [-1, 1]
    assert float(jnp.max(jnp.abs(codes))) <= 1.0


def test_fsq_quantize_hits_exactly_the_levels_per_channel():
    z = jnp.linspace(-20, 20, 4001)[:, None] * jnp.ones((1, 4))
    codes = np.asarray(q.fsq_quantize(z, LEVELS))
    for d, n in enumerate(LEVELS):
        assert len(np.unique(codes[:, d])) == n
    idx = np.asarray(q.fsq_codes_to_indices(jnp.asarray(codes), LEVELS))
    assert idx.min() >= 0 and idx.max() < 1000
    np.testing.assert_allclose(np.asarray(q.fsq_indices_to_codes(idx, LEVELS)), codes, atol=1e-6)


def test_fsq_zero_maps_to_the_centre_code():
    assert np.all(np.asarray(q.fsq_quantize(jnp.zeros((1, 4)), LEVELS)) == 0.0)


def test_fsq_straight_through_gradient_is_nonzero():
    z = jax.random.normal(jax.random.PRNGKey(0), (16, 4))
    g = jax.grad(lambda z: jnp.sum(q.fsq_quantize(z, LEVELS) * jnp.arange(4.0)))(z)
    assert np.all(np.abs(np.asarray(g)[:, 1:]) > 0)  # plain jnp.round would give exactly 0


def _vq_state():
    codebook = q.l2_normalize(jnp.array([[1.0, 0.2], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]))
    return {"codebook": codebook, "ema_count": jnp.ones(4), "ema_sum": codebook}


def test_vq_ema_moves_used_codes_toward_their_inputs():
    state = _vq_state()
    target = q.l2_normalize(jnp.array([1.0, -0.3]))
    z = q.l2_normalize(target + 0.01 * jax.random.normal(jax.random.PRNGKey(1), (32, 2)))
    idx = q.vq_assign(state["codebook"], z)
    assert np.all(np.asarray(idx) == 0)
    new = q.vq_ema_update(state, z, idx, jax.random.PRNGKey(2), decay=0.9, dead_threshold=0.01)
    before = float(state["codebook"][0] @ target)
    after = float(new["codebook"][0] @ target)
    assert after > before + 0.01
    # the EMA in closed form (NumPy): code 0 = unit(0.9 * old sum + 0.1 * sum of its latents)
    ema_sum = 0.9 * np.asarray(state["ema_sum"][0]) + 0.1 * np.asarray(z).sum(0)
    np.testing.assert_allclose(
        np.asarray(new["codebook"][0]), ema_sum / np.linalg.norm(ema_sum), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(float(jnp.linalg.norm(new["codebook"][0])), 1.0, rtol=1e-5)
    # unused but alive codes only decay their count; their direction stays
    np.testing.assert_allclose(np.asarray(new["codebook"][1:]), np.asarray(state["codebook"][1:]))
    np.testing.assert_allclose(np.asarray(new["ema_count"]), [0.9 + 0.1 * 32, 0.9, 0.9, 0.9])


def test_vq_dead_codes_restart_at_batch_latents():
    state = {**_vq_state(), "ema_count": jnp.array([1.0, 1.0, 0.0, 0.0])}  # codes 2, 3 dead
    z = q.l2_normalize(jax.random.normal(jax.random.PRNGKey(3), (8, 2)) + jnp.array([3.0, 0.0]))
    idx = jnp.zeros(8, jnp.int32)
    new = q.vq_ema_update(state, z, idx, jax.random.PRNGKey(4), decay=0.99, dead_threshold=0.01)
    zs = np.asarray(z)
    for k in (2, 3):
        code = np.asarray(new["codebook"][k])
        assert np.min(np.linalg.norm(zs - code, axis=1)) < 1e-6, f"code {k} not restarted at a z"
        assert float(new["ema_count"][k]) > 0.01  # not dead again at the next step
    np.testing.assert_allclose(np.asarray(new["codebook"][1]), np.asarray(state["codebook"][1]))


def test_vq_quantize_straight_through_and_commitment():
    state = _vq_state()
    z = jax.random.normal(jax.random.PRNGKey(5), (4, 3, 2))
    zq, idx, aux = q.vq_quantize(state, z, commitment=0.25)
    np.testing.assert_allclose(np.asarray(zq), np.asarray(state["codebook"][idx]), atol=1e-6)
    # commitment in closed form (NumPy): 0.25 * mean squared distance of unit z to its code
    zn = np.asarray(z) / np.linalg.norm(np.asarray(z), axis=-1, keepdims=True)
    book = np.asarray(state["codebook"])
    nearest = book[np.argmax(zn @ book.T, -1)]  # unit vectors: nearest = largest dot product
    np.testing.assert_array_equal(np.asarray(idx), np.argmax(zn @ book.T, -1))
    np.testing.assert_allclose(
        float(aux["commit"]), 0.25 * np.mean(np.sum((zn - nearest) ** 2, -1)), rtol=1e-5
    )
    # straight through: the gradient is that of the unit latents, as if z_q were l2n(z)
    g = jax.grad(lambda z: jnp.sum(q.vq_quantize(state, z, commitment=0.0)[0] * 3.0))(z)
    want = jax.grad(lambda z: jnp.sum(q.l2_normalize(z) * 3.0))(z)
    np.testing.assert_allclose(np.asarray(g), np.asarray(want), rtol=1e-5, atol=1e-6)
    assert float(jnp.sum(jnp.abs(g))) > 0
