"""The refilling rollout engine's host loop (gr2jax/rollout/engine.py run_rollouts) on a fake
runner: every planned rollout runs exactly once, on one world, with all of its steps in order,
finished worlds are refilled between chunks, and the records reach each track while the next
chunk is already dispatched. The MJX Runner itself is exercised by tests/data/test_generate.py.
"""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.rollout import engine
from gr2jax.rollout.policy import expert_policy, tree_where


class FakeSlots(NamedTuple):
    rid: jnp.ndarray  # int32 [B], -1 = empty
    t: jnp.ndarray  # int32 [B] steps run
    length: jnp.ndarray  # int32 [B] steps the rollout takes
    done: jnp.ndarray  # bool [B]


class FakeRunner:
    """Rollout r takes plan[r] steps; a chunk records (rid, t, live) per world and step."""

    def __init__(self, batch, chunk):
        self.shape = engine.EngineShape(8, batch, chunk, 1)
        self.resets = 0
        self.refilled = []

    def reset(self, rid, length):
        self.resets += 1
        rid, length = jnp.asarray(rid), jnp.asarray(length)
        return FakeSlots(rid, jnp.zeros_like(rid), length, rid < 0)

    def begin(self, slots):
        return engine.Worlds(slots, jnp.zeros(self.shape.batch, bool))

    done = staticmethod(engine.Runner.done)

    def refill(self, mask, fresh, worlds):
        self.refilled.append(np.asarray(mask).copy())
        return engine.Worlds(tree_where(mask, fresh, worlds.slots), worlds.policy | mask)

    def chunk(self, worlds):
        s, recs = worlds.slots, {"rid": [], "t": [], "live": [], "done": []}
        for _ in range(self.shape.chunk):
            live = ~s.done
            t = s.t + live.astype(jnp.int32)
            done = s.done | (t >= s.length)
            for k, v in (("rid", s.rid), ("t", s.t), ("live", live), ("done", done)):
                recs[k].append(v)
            s = s._replace(t=t, done=done)
        rec = {k: jnp.stack(v, 1) for k, v in recs.items()}  # [B, chunk]
        rec["rgb"] = {"view": rec["rid"][..., None].astype(jnp.float32)}  # a world's "frame"
        return worlds._replace(slots=s), rec


class Track(NamedTuple):
    rollout: int
    steps: list

    def add(self, rec, b):
        live = np.asarray(rec["live"][b])
        n = int(live.sum())
        assert live[:n].all(), "live steps are a prefix of the chunk"
        assert (np.asarray(rec["rid"][b, :n]) == self.rollout).all()
        self.steps.extend(np.asarray(rec["t"][b, :n]).tolist())
        return n == 0 or bool(rec["done"][b, n - 1])


class CodedTrack(Track):
    """Also checks that each of its steps' codes are its own frames encoded."""

    def add(self, rec, b):
        n = int(np.asarray(rec["live"][b]).sum())
        codes = np.asarray(rec["codes"][b, :n, 0])
        assert (codes == 10 * self.rollout + 1).all()
        return super().add(rec, b)


def run(plan_lengths, batch, chunk, on_device=None, track=Track, timing=None, packs=4):
    runner = FakeRunner(batch, chunk)

    def inputs(entries):
        rid = np.array([-1 if e is None else e for e in entries], np.int32)
        length = np.array([0 if e is None else plan_lengths[e] for e in entries], np.int32)
        return rid, length

    finished, chunks = [], []
    engine.run_rollouts(
        runner,
        list(range(len(plan_lengths))),
        inputs,
        lambda r: track(r, []),
        finished.append,
        on_chunk=lambda: chunks.append(len(finished)),
        on_device=on_device,
        on_device_packs=packs,
        timing=timing,
    )
    return runner, finished, chunks


@pytest.mark.parametrize("batch,chunk", [(1, 4), (3, 5), (8, 2)])
def test_every_rollout_runs_once_with_all_its_steps(batch, chunk):
    lengths = [7, 1, 12, 3, 3, 9, 2, 5, 11, 4]
    runner, finished, chunks = run(lengths, batch, chunk)
    assert sorted(t.rollout for t in finished) == list(range(len(lengths)))
    for track in finished:
        assert track.steps == list(range(lengths[track.rollout]))
    assert chunks == sorted(chunks) and chunks[-1] == len(lengths)
    # The policy's history is cleared exactly where a world was refilled.
    assert all(m.sum() >= 1 for m in runner.refilled)
    assert sum(int(m.sum()) for m in runner.refilled) == len(lengths) - min(batch, len(lengths))


def test_short_rollouts_finish_first_and_worlds_never_idle_past_a_chunk():
    runner, finished, _ = run([30, 2, 2, 2, 2], batch=2, chunk=4)
    assert [t.rollout for t in finished] == [1, 2, 3, 4, 0]
    assert runner.resets == 1 + 3  # the first fill, then a refill per chunk that freed a world
    # for a queued rollout (the last one frees world 1 with nothing left to run)


def test_only_live_steps_are_encoded_in_packs_of_one_shape():
    """on_device sees the live steps' frames only, gathered in packs of B x chunk / packs
    steps (one shape: one compile): a world that finished early in a chunk, or an empty one in
    the tail, costs nothing, and each track still finds its own codes at its own steps."""
    seen = []  # (pack shape, real frames in it)

    def encode(frames):
        f = np.asarray(frames["view"])
        seen.append(f.shape)
        return {"codes": 10 * frames["view"] + 1}

    lengths = [40] + [3] * 40 + [5, 6, 7]
    timing, batch, chunk, packs = {}, 8, 4, 4
    _, finished, _ = run(lengths, batch, chunk, encode, CodedTrack, timing, packs)
    assert sorted(t.rollout for t in finished) == list(range(len(lengths)))
    size = batch * chunk // packs
    assert set(seen) == {(size, 1)}
    # As many packs per chunk as its live steps fill: sum(lengths) steps, not chunks x B x chunk.
    assert timing["live_steps"] == sum(lengths)
    assert sum(lengths) / size <= len(seen) < sum(lengths) / size + timing["chunks"]
    assert len(seen) < timing["chunks"] * packs
    assert min(timing[k] for k in ("wait_s", "prepare_s", "cut_s")) >= 0


def test_an_empty_plan_runs_nothing():
    runner, finished, chunks = run([], batch=4, chunk=4)
    assert finished == [] and chunks == [] and runner.resets == 0


def test_expert_adapter_reports_finished_only_after_it_acted():
    """The data engine's stall check reads `finished` after the act: a world whose expert was
    just reset is not finished, whatever its stale state says."""

    class Env:
        def reset(self, key, spec):
            return jnp.float32(0)

    experts = type(
        "Experts",
        (),
        {
            "expert_init": staticmethod(lambda env, s, t: jnp.int32(5)),
            "expert_act": staticmethod(lambda env, s, es, t: (jnp.zeros(7), es - 1)),
            "expert_done": staticmethod(lambda es: es <= 0),
        },
    )
    pol = expert_policy(Env(), experts=experts, name="test")
    carry = pol.init(None, 3)
    carry = carry._replace(state=jnp.zeros(3, jnp.int32), fresh=jnp.array([True, False, False]))
    np.testing.assert_array_equal(pol.finished(carry), [False, True, True])
    _, carry = pol.act(None, carry, jnp.zeros(3), None, jnp.zeros(3, jnp.int32), None)
    np.testing.assert_array_equal(carry.state, [4, -1, -1])  # world 0 started fresh at 5
    np.testing.assert_array_equal(pol.finished(carry), [False, True, True])
