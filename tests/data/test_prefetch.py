"""Host->device prefetch: same batches in order, worker errors re-raised, clean close."""

import time

import jax
import numpy as np
import pytest
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gr2jax.data.prefetch import Prefetcher


def _batches(n, fail_at=None):
    for i in range(n):
        if i == fail_at:
            raise KeyError(f"bad batch {i}")
        yield {"x": np.full((4, 3), i, np.float32), "nested": {"m": np.arange(4) + i}}


def test_same_batches_in_order():
    with Prefetcher(_batches(7), size=2) as it:
        got = list(it)
    want = list(_batches(7))
    assert len(got) == 7
    for g, w in zip(got, want, strict=True):
        assert isinstance(g["x"], jax.Array)
        np.testing.assert_array_equal(g["x"], w["x"])
        np.testing.assert_array_equal(g["nested"]["m"], w["nested"]["m"])
    with pytest.raises(StopIteration):
        next(it)


def test_worker_exception_is_reraised():
    it = Prefetcher(_batches(10, fail_at=3), size=1)
    for i in range(3):
        assert float(next(it)["x"][0, 0]) == i
    with pytest.raises(KeyError, match="bad batch 3"):
        next(it)
    assert not it._thread.is_alive()
    with pytest.raises(StopIteration):
        next(it)


def test_sharding_over_the_data_axis():
    mesh = Mesh(np.array(jax.devices()[:2]), ("data",))
    sharding = NamedSharding(mesh, PartitionSpec("data"))
    with Prefetcher(_batches(2), sharding=sharding) as it:
        b = next(it)
    assert b["x"].sharding == sharding
    assert len(b["x"].addressable_shards) == len(mesh.devices.ravel())


def test_close_stops_a_blocked_worker():
    produced = []

    def endless():
        i = 0
        while True:
            produced.append(i)
            yield np.full(2, i)
            i += 1

    it = Prefetcher(endless(), size=2)
    np.testing.assert_array_equal(next(it), [0, 0])
    time.sleep(0.3)  # the worker fills the queue, then blocks on it
    assert len(produced) <= 2 + 2  # bounded: the queue, plus one batch in hand
    it.close()
    assert not it._thread.is_alive()
    it.close()  # twice is fine


def test_prefetches_window_batches_in_order(episodes):
    from gr2jax.data.windows import WindowConfig, WindowSampler

    eps = [{"views": e["frames"], "actions": e["actions"]} for e in episodes]
    sampler = WindowSampler(eps, WindowConfig(history=3, delta_t=2, chunk=4), 5, seed=7)
    with Prefetcher(sampler.batches(stop=6), size=3) as it:
        for n, got in enumerate(it):
            want = sampler.sample(n)
            for path, leaf in jax.tree_util.tree_leaves_with_path(want):
                got_leaf = got
                for key in path:
                    got_leaf = got_leaf[key.key]
                np.testing.assert_array_equal(np.asarray(got_leaf), leaf)
    assert n == 5
