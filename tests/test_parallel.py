"""One data-parallel step on 2 simulated CPU devices equals one single-device step (conftest
sets jax_num_cpu_devices=2), for both the shard_map and the pmap path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gr2jax import nn, optim
from gr2jax.parallel import DATA_AXIS, DataParallel, check_divisible, make_mesh

pytestmark = pytest.mark.skipif(jax.device_count() < 2, reason="needs 2 (simulated) devices")

OPT = optim.adamw(1e-2, weight_decay=0.01, max_grad_norm=1.0)


def _loss(params, batch):
    h = jax.nn.gelu(nn.dense(params["l1"], batch["x"]))
    pred = nn.dense(params["l2"], h)[..., 0]
    return jnp.mean(jnp.square(pred - batch["y"]))


def _make_step(axis_name):
    def step(state, batch):
        loss, grads = jax.value_and_grad(_loss)(state["params"], batch)
        if axis_name is not None:
            grads = jax.lax.pmean(grads, axis_name)
            loss = jax.lax.pmean(loss, axis_name)
        updates, opt_state = OPT.update(grads, state["opt"], state["params"])
        return {"params": optim.apply_updates(state["params"], updates), "opt": opt_state}, {
            "loss": loss
        }

    return step


def _setup():
    k1, k2, k3 = jax.random.split(jax.random.key(0), 3)
    params = {"l1": nn.init_dense(k1, 6, 16), "l2": nn.init_dense(k2, 16, 1)}
    x = jax.random.normal(k3, (8, 6))
    batch = {"x": x, "y": jnp.sin(x.sum(-1))}
    return {"params": params, "opt": OPT.init(params)}, batch


@pytest.mark.parametrize("backend", ["shard_map", "pmap"])
def test_data_parallel_step_equals_single_device_step(backend):
    state, batch = _setup()
    want_state, want_metrics = jax.jit(_make_step(None))(state, batch)
    dp = DataParallel(_make_step(DATA_AXIS), mesh=make_mesh(2), backend=backend)
    got_state, got_metrics = dp.step(dp.put_state(state), dp.put_batch(batch))
    got_state, got_metrics = dp.step(
        got_state, dp.put_batch(batch)
    )  # a second step from the DP state
    want_state, want_metrics = jax.jit(_make_step(None))(want_state, batch)
    np.testing.assert_allclose(got_metrics["loss"], want_metrics["loss"], rtol=1e-6)
    for a, b in zip(
        jax.tree.leaves(dp.get_state(got_state)), jax.tree.leaves(want_state), strict=True
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("backend", ["shard_map", "pmap"])
def test_data_parallel_gradient_is_the_global_mean(backend):
    """Plain SGD and the gradient itself: no optimiser whose scale invariance (Adam, clipping)
    would hide a gradient that is n x too large."""
    sgd = optim.sgd(0.1)
    state, batch = _setup()
    params = state["params"]

    def step(axis_name):
        def fn(state, batch):
            grads = jax.grad(_loss)(state["params"], batch)
            if axis_name is not None:
                grads = jax.lax.pmean(grads, axis_name)
            updates, opt = sgd.update(grads, state["opt"], state["params"])
            new = {"params": optim.apply_updates(state["params"], updates), "opt": opt}
            return new, {"grad_norm": optim.global_norm(grads)}

        return fn

    sgd_state = {"params": params, "opt": sgd.init(params)}
    want_state, want = jax.jit(step(None))(sgd_state, batch)
    dp = DataParallel(step(DATA_AXIS), mesh=make_mesh(2), backend=backend)
    got_state, got = dp.step(dp.put_state(sgd_state), dp.put_batch(batch))
    np.testing.assert_allclose(float(got["grad_norm"]), float(want["grad_norm"]), rtol=1e-5)
    for a, b in zip(
        jax.tree.leaves(dp.get_state(got_state)), jax.tree.leaves(want_state), strict=True
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_indivisible_batch_is_refused_clearly():
    with pytest.raises(ValueError, match="global batch 7 does not divide by the 2 devices"):
        check_divisible(7, 2)
    state, batch = _setup()
    dp = DataParallel(_make_step(DATA_AXIS), mesh=make_mesh(2))
    odd = jax.tree.map(lambda x: x[:7], batch)
    with pytest.raises(ValueError, match="does not divide"):
        dp.put_batch(odd)


def test_mesh_and_backend_validation():
    with pytest.raises(ValueError, match="only"):
        make_mesh(jax.device_count() + 1)
    with pytest.raises(ValueError, match="backend"):
        DataParallel(_make_step(DATA_AXIS), backend="mpi")


def test_cached_data_parallel_is_built_once_per_step_mesh_and_backend():
    from gr2jax.parallel import cached_data_parallel

    step, mesh = _make_step(DATA_AXIS), make_mesh(2)
    dp = cached_data_parallel(step, mesh, "shard_map", True)
    assert cached_data_parallel(step, mesh, "shard_map", True) is dp  # same compiled step
    assert cached_data_parallel(step, mesh, "pmap", True) is not dp
    assert cached_data_parallel(step, make_mesh(1), "shard_map", True) is not dp
    assert cached_data_parallel(_make_step(DATA_AXIS), mesh, "shard_map", True) is not dp
    state, batch = _setup()
    _, metrics = dp.step(dp.put_state(state), dp.put_batch(batch))
    assert np.isfinite(float(metrics["loss"]))
