import jax.numpy as jnp
import numpy as np

from gr2jax.angles import wrap_pi


def test_wrap_pi_range_and_equivalence_numpy_and_jax():
    a = np.linspace(-20.0, 20.0, 4001)
    for w in (wrap_pi(a), np.asarray(wrap_pi(jnp.asarray(a, jnp.float32)), np.float64)):
        assert w.min() >= -np.pi - 1e-6 and w.max() < np.pi + 1e-6
        # the same angle: sin and cos unchanged
        np.testing.assert_allclose(np.sin(w), np.sin(a), atol=2e-5)
        np.testing.assert_allclose(np.cos(w), np.cos(a), atol=2e-5)
    # inside the range it is the identity; pi itself maps to -pi (the half-open interval)
    inside = np.array([-3.0, -0.5, 0.0, 1.0, 3.1])
    np.testing.assert_allclose(wrap_pi(inside), inside, atol=1e-12)
    assert np.isclose(wrap_pi(np.pi), -np.pi)
    assert np.isclose(wrap_pi(-np.pi), -np.pi)
    # a small turn across the +-pi seam is small
    assert abs(wrap_pi((-np.pi + 0.01) - (np.pi - 0.01)) - 0.02) < 1e-12
