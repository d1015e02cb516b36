"""A training step does not depend on the number of devices it is split over: 1 vs 2 simulated
CPU devices (conftest) give the same fine-tuning loss and parameters within fp32 rounding.

Fine-tuning samples the cVAE posterior, so this holds only because the step hands the loss one
PRNG key per sample derived from the global sample index (`steps.sample_keys`), not one key per
device."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny_gr2 import CFG, window_batch

from gr2jax import optim
from gr2jax.model import finetune_loss, init_params
from gr2jax.model.gr2 import per_sample_keys
from gr2jax.parallel import DATA_AXIS, cached_data_parallel, make_mesh
from gr2jax.train.steps import init_train_state, make_train_step, sample_keys

pytestmark = pytest.mark.skipif(jax.device_count() < 2, reason="needs 2 (simulated) devices")

# Plain SGD: Adam's first steps move every weight by about lr x sign(gradient), which turns
# the rounding of near-zero gradients into lr-sized parameter differences; SGD keeps them at
# rounding size, so the comparison can be tight (and a wrong gradient scale cannot hide).
OPT = optim.sgd(0.5)


@functools.cache
def _initial_state():
    return jax.device_get(init_train_state(init_params(jax.random.key(0), CFG), OPT))


@functools.cache
def _step():
    return make_train_step(finetune_loss, CFG, OPT, axis_name=DATA_AXIS)


def _run(num_devices, backend="shard_map", steps=2, padded=False):
    """Per-step losses and final parameters of `steps` fine-tuning steps on num_devices."""
    state = _initial_state()
    dp = cached_data_parallel(_step(), make_mesh(num_devices), backend)  # compiled once per mesh
    state, losses = dp.put_state(state), []
    for s in range(steps):
        state, m = dp.step(state, dp.put_batch(window_batch(s, padded=padded)))
        losses.append(float(m["loss"]))
    return np.array(losses), jax.device_get(dp.get_state(state)["params"])


@pytest.mark.parametrize(
    "backend, padded",
    [
        ("shard_map", False),
        # pmap's equality with one device is also checked on a small model in test_parallel.py
        # (slow here: ~17 s of compiles of its own on a 2-core CPU).
        pytest.param("pmap", False, marks=pytest.mark.slow),
        ("shard_map", True),
    ],
)
def test_finetune_step_is_the_same_on_one_and_two_devices(backend, padded):
    losses_1, params_1 = _run(1, backend, padded=padded)
    losses_2, params_2 = _run(2, backend, padded=padded)
    np.testing.assert_allclose(losses_2, losses_1, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(params_2), jax.tree.leaves(params_1), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_per_shard_means_would_differ_on_the_padded_batch():
    """The padded case has teeth: the mean of the two shards' own masked means (what the step
    computed before its losses took axis_name) is not the global batch's loss."""
    params, batch = _initial_state()["params"], window_batch(0, padded=True)
    keys = sample_keys(jax.random.key(5), batch)
    loss = jax.jit(lambda b, k: finetune_loss(params, CFG, b, k)[0])
    halves = [jax.tree.map(lambda x, i=i: x[2 * i : 2 * i + 2], batch) for i in range(2)]
    per_shard = np.mean([float(loss(h, keys[2 * i : 2 * i + 2])) for i, h in enumerate(halves)])
    assert abs(per_shard - float(loss(batch, keys))) > 1e-3


def test_the_noise_is_live():
    """Other keys draw another z and give another loss: the equality above is not that of a
    loss without noise."""
    params, batch = _initial_state()["params"], window_batch(0)
    loss = jax.jit(lambda k: finetune_loss(params, CFG, batch, k)[0])
    assert abs(float(loss(jax.random.key(0))) - float(loss(jax.random.key(1)))) > 1e-4


def test_sample_keys_follow_the_global_index_on_every_device():
    batch = {"x": jnp.zeros((4, 3))}
    key = jax.random.key(7)
    want = jax.random.key_data(sample_keys(key, batch))  # one device: indices 0..3
    mesh = make_mesh(2)
    spec = jax.sharding.PartitionSpec(DATA_AXIS)
    per_device = jax.shard_map(
        lambda b: jax.random.key_data(sample_keys(key, b, DATA_AXIS)),
        mesh=mesh,
        in_specs=(spec,),
        out_specs=spec,
        check_vma=False,
    )
    np.testing.assert_array_equal(np.asarray(per_device(batch)), np.asarray(want))


def test_per_sample_keys_of_a_scalar_key_and_refusal_of_a_wrong_count():
    key = jax.random.key(3)
    keys = per_sample_keys(key, 3)
    assert keys.shape == (3,)
    np.testing.assert_array_equal(
        jax.random.key_data(keys[1]), jax.random.key_data(jax.random.fold_in(key, 1))
    )
    assert per_sample_keys(keys, 3) is keys
    with pytest.raises(ValueError, match="scalar key or 4 per-sample keys"):
        per_sample_keys(keys, 4)
