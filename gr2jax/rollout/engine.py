"""The refilling rollout engine: planned rollouts on a fixed batch of worlds, chunk by chunk.

    runner = Runner(EngineShape(image_size=64, batch=2048, chunk=32, chain_length=5), policy)
    run_rollouts(runner, plan, inputs, new_track, on_done)

Per world the carry (`Slot`) holds the env state, the subtask being attempted (`j`), the
TaskState it began from, the clip or video segment's first TaskState, step counters and the
rollout's own parameters (`SlotParams`: its task list, action noise, perturbations, limits);
the policy's carry rides beside the slots, batched over worlds (`Worlds`). One control step:

1. per world: observe (render both cameras), check the current subtask's oracle against its
   start, time out an attempt (step limit, or the policy finished without success for a grace
   period), move on to the next subtask;
2. for the whole batch: the policy's history is cleared where a subtask begins, then it acts
   (the first action of its chunk is executed);
3. per world: action noise and random perturbation segments (video rollouts), the env steps;
   the step's record (frames, robot and scene state, executed action, oracle bits) is kept.

`Runner.chunk` is one jitted `lax.scan` of `chunk` such steps, vmapped over `batch` worlds,
compiled once per shape. `run_rollouts` refills finished worlds with the next planned rollouts
between chunks (continuous batching: no world idles longer than a chunk) and hands each chunk's
records to per-rollout tracks on the host while the device runs the next chunk.
"""

from __future__ import annotations

import functools
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.rollout.policy import Policy, expert_policy, tree_where

ON_DEVICE_PACKS = 16  # a chunk's B x chunk step slots split into this many packs for on_device


class EngineShape(NamedTuple):
    """What a compiled Runner is built for: one compile serves every plan of these shapes."""

    image_size: int  # both cameras render image_size x image_size
    batch: int  # worlds stepped together
    chunk: int  # control steps per jitted call
    chain_length: int  # subtasks per rollout (SlotParams.tasks is padded to it)
    setting: str = "simple"  # the world's setting (gr2jax/sim/settings.py; augmented for data)


class SlotParams(NamedTuple):
    tasks: jax.Array  # int32 [chain_length] task ids (padded by repeating the last)
    n_tasks: jax.Array  # int32
    action_noise: jax.Array  # float32
    perturb_prob: jax.Array  # float32
    max_total_steps: jax.Array  # int32
    stop_on_fail: jax.Array  # bool: a failed subtask ends the rollout (else: go to the next)
    clip_len: jax.Array  # int32, 0 = no fixed-length clips
    cut_on_achievement: jax.Array  # bool: a video segment restarts after each achievement
    max_steps_per_task: jax.Array  # int32
    done_grace: jax.Array  # int32
    perturb_len: jax.Array  # int32
    active: jax.Array  # bool: False for an empty world slot


class Slot(NamedTuple):
    """One world's rollout state (batched over worlds in the scan carry)."""

    env: Any  # env.EnvState
    start: Any  # tasks.TaskState at the current subtask's start
    clip_start: Any  # tasks.TaskState at the current clip's (or video segment's) first step
    new_segment: jax.Array  # bool: a task was achieved at the previous step (segment restarts)
    j: jax.Array  # current subtask
    t: jax.Array  # control steps since reset
    t_task: jax.Array  # steps since the current subtask started
    stall: jax.Array  # consecutive steps the policy reported finished without success
    perturb_left: jax.Array
    perturb_dir: jax.Array  # [3]
    done: jax.Array
    key: jax.Array
    params: SlotParams


class Worlds(NamedTuple):
    """The engine's carry: every world's slot [B] and the policy's carry (batched over B)."""

    slots: Slot
    policy: Any


class Checked(NamedTuple):
    """One world's step before the policy acts: what it sees and what its oracle said."""

    obs: Any
    now: Any  # TaskState now
    clip_start: Any
    clip_ok: jax.Array  # bool [num_tasks]: achieved relative to the clip's first step
    live: jax.Array
    ok: jax.Array  # the current subtask succeeded
    fail: jax.Array  # the current subtask timed out
    advance: jax.Array  # a subtask begins at this step
    j: jax.Array
    task: jax.Array  # the subtask the policy attempts from this step
    start: Any


class Runner:
    """One compiled env + rollout for an EngineShape and a policy.

    policy: a rollout Policy, or a function of the env that builds one (default: the scripted
    expert, named `expert_name`); `params` and
    `instruction_table` [num_tasks, D] are what it acts with (a learned policy's weights and
    its instruction embeddings; the expert needs neither). Build it once and reuse it: MJX
    compiles take ~30 s on a CPU.
    """

    def __init__(
        self,
        shape: EngineShape,
        policy: Policy | Callable[[Any], Policy] | None = None,
        *,
        params=None,
        instruction_table=None,
        expert_name: str = "expert",
    ):
        from gr2jax.sim import env as sim_env
        from gr2jax.sim import render, tasks
        from gr2jax.sim.task_catalog import TASK_NAMES

        self.shape = shape
        size = shape.image_size
        self.env_config = sim_env.EnvConfig(
            cameras=(
                render.CameraSpec("static", size, size),
                render.CameraSpec("wrist", size, size),
            ),
            setting=shape.setting,
        )
        self.env = sim_env.make_env(self.env_config)
        if policy is None:
            policy = expert_policy(self.env, name=expert_name)
        elif not isinstance(policy, Policy):
            policy = policy(self.env)  # built from the env (a scripted policy needs it)
        self.policy = policy
        self.params = params
        if instruction_table is None:
            instruction_table = np.zeros((len(TASK_NAMES), 1), np.float32)
        self.instruction_table = jnp.asarray(instruction_table, jnp.float32)
        self.cameras = {c.name: [c.height, c.width] for c in self.env_config.cameras}
        self._sim_env, self._render, self._tasks = sim_env, render, tasks
        self.reset = jax.jit(jax.vmap(self._reset_one))
        self.begin = jax.jit(self._begin)
        self.refill = jax.jit(self._refill)
        donate = (2,) if jax.default_backend() != "cpu" else ()  # CPU cannot donate buffers
        self._chunk_fn = jax.jit(self._chunk, donate_argnums=donate)

    def chunk(self, worlds: Worlds) -> tuple[Worlds, dict]:
        """`shape.chunk` control steps of every world -> (worlds, records [B, chunk, ...])."""
        return self._chunk_fn(self.params, self.instruction_table, worlds)

    @staticmethod
    def done(worlds: Worlds) -> jax.Array:
        """bool [B]: the worlds whose rollout is over."""
        return worlds.slots.done

    # -- per world ------------------------------------------------------------------------
    def _reset_one(self, spec, rid, seed, params: SlotParams, dr):
        """dr: float32 [5] = colour, light, cam_pos, cam_rot jitter, use (> 0 = randomise)."""
        env = self.env
        key = jax.random.fold_in(jax.random.PRNGKey(seed), rid)
        k_env, k_dr, k_run = jax.random.split(key, 3)
        state = env.reset(k_env, spec)
        rp = self._render.randomize_render_params(
            k_dr, env.model.ngeom, env.model.ncam, dr[0], dr[1], dr[2], dr[3]
        )
        rp = self._render.with_jitter(state.render_params, rp)
        state = state._replace(render_params=tree_where(dr[4] > 0, rp, state.render_params))
        ts = self._tasks.task_state(env, state)
        z = jnp.int32(0)
        return Slot(
            env=state,
            start=ts,
            clip_start=ts,
            new_segment=jnp.bool_(False),
            j=z,
            t=z,
            t_task=z,
            stall=z,
            perturb_left=z,
            perturb_dir=jnp.zeros(3, jnp.float32),
            done=~params.active,
            key=k_run,
            params=params,
        )

    def _check(self, s: Slot) -> Checked:
        """Observe, check the oracle, decide whether the current subtask ends here."""
        env, p, tasks = self.env, s.params, self._tasks
        live = ~s.done
        obs = env.observe(s.env)
        now = tasks.task_state(env, s.env)
        clip_len = jnp.maximum(p.clip_len, 1)
        fixed_cut = (p.clip_len > 0) & (s.t % clip_len == 0)
        new_clip = jnp.where(p.cut_on_achievement, s.new_segment | (s.t == 0), fixed_cut)
        clip_start = tree_where(new_clip, now, s.clip_start)
        # Relative to the clip's (segment's) first step; that step itself achieves nothing.
        clip_ok = tasks.success_all(clip_start, now) & ~new_clip
        last = p.tasks.shape[0] - 1
        task = p.tasks[jnp.minimum(s.j, last)]
        pending = live & (s.j < p.n_tasks)
        ok = pending & (s.t_task > 0) & tasks.success_all(s.start, now)[task]
        timeout = (s.t_task >= p.max_steps_per_task) | (s.stall > p.done_grace)
        fail = pending & ~ok & timeout
        advance = ok | (fail & ~p.stop_on_fail)
        j = s.j + advance.astype(jnp.int32)
        return Checked(
            obs=obs,
            now=now,
            clip_start=clip_start,
            clip_ok=clip_ok,
            live=live,
            ok=ok,
            fail=fail,
            advance=advance,
            j=j,
            task=p.tasks[jnp.minimum(j, last)],
            start=tree_where(advance, now, s.start),
        )

    def _move(self, s: Slot, c: Checked, action, finished):
        """Noise and perturbations, the env step and the step's record, for one world."""
        env, p = self.env, s.params
        action = jnp.asarray(action, jnp.float32)
        stall = jnp.where(~c.advance & finished, s.stall + 1, 0)
        key, k_noise, k_start, k_dir = jax.random.split(s.key, 4)
        action = action.at[:6].add(p.action_noise * jax.random.normal(k_noise, (6,)))
        begin = (s.perturb_left == 0) & (jax.random.uniform(k_start) < p.perturb_prob)
        perturb_dir = jnp.where(
            begin, jax.random.uniform(k_dir, (3,), minval=-1.0, maxval=1.0), s.perturb_dir
        )
        perturb_left = jnp.where(begin, p.perturb_len, s.perturb_left)
        perturbed = jnp.concatenate([perturb_dir, jnp.zeros(3), action[6:]])
        action = jnp.where(perturb_left > 0, perturbed, action)
        clean, gripper, _ = self._sim_env.sanitize_action(action, s.env.gripper_action)
        executed = jnp.concatenate([clean[:6], gripper[None]])
        env_state = env.step(s.env, action)

        t = s.t + 1
        done = s.done | (c.j >= p.n_tasks) | (c.fail & p.stop_on_fail) | (t >= p.max_total_steps)
        slot = Slot(
            env=env_state,
            start=c.start,
            clip_start=c.clip_start,
            new_segment=c.live & jnp.any(c.clip_ok),
            j=c.j,
            t=t,
            t_task=jnp.where(c.advance, 1, s.t_task + 1),
            stall=stall,
            perturb_left=jnp.maximum(perturb_left - 1, 0),
            perturb_dir=perturb_dir,
            done=done,
            key=key,
            params=p,
        )
        record = {
            "rgb": c.obs.rgb,
            "robot_obs": c.obs.robot_obs,
            "scene_obs": c.obs.scene_obs,
            "actions": executed,
            "live": c.live,
            "ok": c.ok,
            "fail": c.fail,
            "j": s.j,
            "t": s.t,
            "clip_ok": c.clip_ok,
            "done": done,
        }
        return slot, record

    # -- batched --------------------------------------------------------------------------
    def _begin(self, slots: Slot) -> Worlds:
        batch = jax.tree_util.tree_leaves(slots)[0].shape[0]
        return Worlds(slots, self.policy.init(jax.random.PRNGKey(0), batch))

    def _refill(self, mask, fresh: Slot, worlds: Worlds) -> Worlds:
        """Worlds in `mask` start their fresh rollout (the policy's history of them cleared)."""
        return Worlds(tree_where(mask, fresh, worlds.slots), self.policy.reset(worlds.policy, mask))

    def _step(self, params, table, worlds: Worlds):
        policy, s = self.policy, worlds.slots
        c = jax.vmap(self._check)(s)
        carry = policy.reset(worlds.policy, c.advance)
        chunk, carry = policy.act(params, carry, s.env, c.obs, c.task, table[c.task])
        finished = (
            policy.finished(carry) if policy.finished is not None else jnp.zeros_like(c.advance)
        )
        slots, record = jax.vmap(self._move)(s, c, chunk[:, 0], finished)
        return Worlds(slots, carry), record

    def _chunk(self, params, table, worlds: Worlds):
        def body(carry, _):
            return self._step(params, table, carry)

        worlds, records = jax.lax.scan(body, worlds, None, length=self.shape.chunk)
        return worlds, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), records)  # [B, chunk, ...]


def run_rollouts(
    runner: Runner,
    plan: Sequence[Any],
    inputs: Callable[[list], tuple],
    new_track: Callable[[Any], Any],
    on_done: Callable[[Any], None],
    *,
    progress: Callable[[], None] | None = None,
    on_chunk: Callable[[], None] | None = None,
    on_device: Callable[[dict], dict] | None = None,
    timing: dict | None = None,
    keep_first: Sequence[int] = (),
    max_chunks: int | None = None,
    on_device_packs: int = ON_DEVICE_PACKS,
) -> list:
    """Roll out every plan entry on `runner.shape.batch` worlds.

    inputs(entries) -> the batched arguments of `runner.reset` for one plan entry (or None, an
    empty world) per world; new_track(entry) -> a host-side track with `.add(records, b)`
    (takes world b's steps of a chunk, True when its rollout finished). `on_done(track)` runs
    per rollout in completion order, then `on_chunk()` once per chunk that finished any.

    The host's work overlaps the device's: after a chunk only its worlds' `done` flags (a few
    bytes) are read on the main thread, which refills the finished worlds and dispatches the
    next chunk; the chunk's own device work after it (`on_device`, the frames' gather) is
    dispatched behind that next chunk, and a worker thread copies the chunk's records and cuts
    them into episodes (`on_done` and `on_chunk` run there, one chunk at a time, in order).

    Frames are most of those bytes (4,096 worlds x 32 steps x two 64x64 cameras: 3.2 GB a
    chunk). `on_device(frames {view: [P, ...]}) -> {name: tree of [P, ...]}` runs on the
    device before anything is copied (a tokenizer's encoder turning frames into codes, 24x
    fewer bytes), on the live steps' frames only, gathered in packs of P = B x chunk /
    `on_device_packs` (a finished or empty world's steps are not encoded); its outputs join the
    records as [B, chunk, ...] (zeros where a step was not live). A track whose `wants_frames`
    is False gets no frames: only the frames of the worlds that want them leave the device,
    and `records["rgb_row"][b]` is world b's row in `records["rgb"]` (-1: none).

    The runner: `shape.batch`, `reset(*inputs)` -> fresh worlds, `begin(fresh)` -> the carry,
    `refill(mask, fresh, carry)`, `chunk(carry)` -> (carry, records) and `done(carry)` -> bool
    [B] (this module's Runner for demonstrations and video; gr2jax/eval/stream.py's for
    CALVIN's evaluation). keep_first: worlds that run only their first rollout (recorded
    worlds). max_chunks: stop after that many chunks; returns the tracks still running then
    (none when every rollout ended).

    timing: a dict that receives where the host's time went (seconds): `wait_s` blocked on the
    device, `prepare_s` refilling and dispatching, `cut_s` cutting and writing (a worker
    thread's, overlapped with the device), `host_wait_s` the main thread waiting for that
    worker (host-bound), plus `chunks`, `world_chunks` (worlds holding a rollout, summed over
    chunks; `busy_per_chunk` lists them: the tail's shape) and `live_steps`."""
    batch = runner.shape.batch
    queue = deque(plan)
    tracks: list[Any] = [None] * batch
    worlds = None

    keep, started = set(keep_first), [False] * batch
    clock = {"wait_s": 0.0, "prepare_s": 0.0, "cut_s": 0.0, "host_wait_s": 0.0}
    busy: list[int] = []  # worlds holding a rollout, per chunk dispatched
    clock["live_steps"] = 0

    def cut(rec, chunk_tracks, done) -> None:
        t0 = time.perf_counter()
        rec = jax.device_get(rec)
        if "live" in rec:
            clock["live_steps"] += int(np.asarray(rec["live"]).sum())
        finished = 0
        for b, track in enumerate(chunk_tracks):
            if track is None:
                continue
            if track.add(rec, b) != bool(done[b]):
                raise RuntimeError(f"world {b}: the records and the done flags disagree")
            if done[b]:
                on_done(track)
                finished += 1
                if progress is not None:
                    progress()
        if finished and on_chunk is not None:
            on_chunk()
        clock["cut_s"] += time.perf_counter() - t0

    # The host's cutting and writing of a chunk runs on a worker thread while the main one
    # dispatches the next chunk and waits for it: on an H200 the dispatch itself blocked for
    # most of a chunk, so a cut run after it did not overlap the device (35 of 184 s for
    # 20,000 demonstrations). One cut at a time, in chunk order: the callbacks see the same
    # sequence as before, and at most two chunks' records are on the host.
    # Each chunk's device work after the chunk itself (the encoder, the frames' gather, the
    # copies) is dispatched one chunk late, behind the next chunk: while the device encodes chunk
    # k-1, the host reads chunk k's done flags and refills its worlds, so the device never waits
    # for the host's Python between chunks. The host's cutting and writing runs on a worker
    # thread (on an H200 a cut on the main thread did not overlap the device: 35 of 184 s for
    # 20,000 demonstrations). One cut at a time, in chunk order: the callbacks see the same
    # sequence as before, and at most two chunks' records are on the host.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="rollout-cut") as pool:
        previous = None  # the last chunk's cut
        pending = None  # the last chunk: (records, its tracks, done flags, live steps)

        def finish(chunk) -> None:  # the chunk's on-device work, its copy and its cut
            nonlocal previous
            rec, chunk_tracks, done, n_live = chunk
            if on_device is not None:
                rec = _with_on_device(rec, on_device, n_live, on_device_packs)
            if "rgb" in rec:
                rec = _with_wanted_frames(rec, [_wants_frames(t) for t in chunk_tracks])
            for leaf in jax.tree.leaves(rec):
                if isinstance(leaf, jax.Array):
                    leaf.copy_to_host_async()
            t0 = time.perf_counter()
            if previous is not None:
                previous.result()  # the chunk before's cut (and its errors)
            clock["host_wait_s"] += time.perf_counter() - t0
            previous = pool.submit(cut, rec, chunk_tracks, done)

        while True:
            t0 = time.perf_counter()
            fill = []
            for b in range(batch):
                if tracks[b] is None and queue and not (started[b] and b in keep):
                    tracks[b] = new_track(queue.popleft())
                    fill.append(b)
                    started[b] = True
            if all(t is None for t in tracks) or len(busy) == max_chunks:
                break
            if fill or worlds is None:
                filled = set(fill)  # the others keep their state: empty slots to reset
                entries = [t.rollout if b in filled else None for b, t in enumerate(tracks)]
                fresh = runner.reset(*inputs(entries))
                if worlds is None:
                    worlds = runner.begin(fresh)
                else:
                    mask = np.zeros(batch, bool)
                    mask[fill] = True
                    worlds = runner.refill(jnp.asarray(mask), fresh, worlds)
            worlds, rec = runner.chunk(worlds)
            flags = (runner.done(worlds), _live_count(rec["live"]) if "live" in rec else 0)
            busy.append(sum(t is not None for t in tracks))
            if pending is not None:
                finish(pending)
            clock["prepare_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            done, n_live = jax.device_get(flags)
            done = np.asarray(done)
            clock["wait_s"] += time.perf_counter() - t0
            pending = (rec, list(tracks), done, int(n_live))
            for b in np.nonzero(done)[0]:
                tracks[b] = None
        if pending is not None:
            finish(pending)
        if previous is not None:
            previous.result()
    if timing is not None:
        timing.update(clock, chunks=len(busy), world_chunks=sum(busy), busy_per_chunk=busy)
    return [t for t in tracks if t is not None]


@jax.jit
def _rows(tree, index):
    return jax.tree.map(lambda x: x[index], tree)


def _wants_frames(track) -> bool | None:
    return None if track is None else bool(getattr(track, "wants_frames", True))


@jax.jit
def _live_count(live):
    return jnp.sum(live, dtype=jnp.int32)


@jax.jit
def _live_first(live):
    """bool [B, chunk] -> int32 [B * chunk]: the flat (world, step) indices of the live steps
    in order, then B * chunk (out of range) for the rest."""
    flat = live.reshape(-1)
    return jnp.nonzero(flat, size=flat.size, fill_value=flat.size)[0].astype(jnp.int32)


@functools.partial(jax.jit, static_argnames="size")
def _gather_pack(frames, index, start, size: int):
    """frames {view: [B, chunk, ...]} -> {view: [size, ...]}, the steps index[start:start+size]
    (past the live ones: step 0 again, encoded and dropped)."""
    rows = jax.lax.dynamic_slice_in_dim(index, start, size)
    return jax.tree.map(
        lambda x: jnp.take(x.reshape((-1, *x.shape[2:])), rows, axis=0, mode="clip"), frames
    )


@functools.partial(jax.jit, static_argnames="size")
def _scatter_pack(acc, out, index, start, size: int):
    rows = jax.lax.dynamic_slice_in_dim(index, start, size)
    return jax.tree.map(lambda a, o: a.at[rows].set(o, mode="drop"), acc, out)


def _with_on_device(
    rec: dict, on_device: Callable[[dict], dict], n_live: int, packs: int = ON_DEVICE_PACKS
) -> dict:
    """rec plus on_device's outputs for the live steps' frames, [B, chunk, ...] (zeros at the
    steps of finished or empty worlds, which no track reads).

    on_device(frames {view: [P, ...]}) -> {name: tree of [P, ...]} runs on packs of P = B x
    chunk / packs live steps gathered from the chunk, as many packs as the live steps fill: a
    world that finishes early in a chunk, or an empty one in the tail, costs no encoding, and
    one pack shape serves every chunk (one compile)."""
    live = rec["live"]
    b, t = live.shape
    size = -(-(b * t) // packs)
    index = _live_first(live)
    frames = rec["rgb"]
    acc = None
    for start in range(0, max(n_live, 1), size):
        out = on_device(_gather_pack(frames, index, start, size=size))
        if acc is None:
            acc = jax.tree.map(lambda o: jnp.zeros((b * t, *o.shape[1:]), o.dtype), out)
        acc = _scatter_pack(acc, out, index, start, size=size)
    out = jax.tree.map(lambda a: a.reshape((b, t, *a.shape[1:])), acc)
    return {**rec, **{k: v for k, v in out.items() if k != "rgb"}}


def _row_index(keep: Sequence[bool]) -> tuple[np.ndarray | None, np.ndarray]:
    """(index, row_of) for gathering the rows in `keep`: index int32 [R], padded to a power of
    two (a few gather programs serve every count; None where every row is kept), and row_of
    int32 [B], each world's row in the gathered array (-1 for none)."""
    keep = np.asarray(keep, bool)
    if keep.all():
        return None, np.arange(len(keep), dtype=np.int32)
    rows = np.nonzero(keep)[0]
    row_of = np.full(len(keep), -1, np.int32)
    row_of[rows] = np.arange(len(rows), dtype=np.int32)
    index = np.zeros(1 << max(len(rows) - 1, 0).bit_length(), np.int32)
    index[: len(rows)] = rows
    return index, row_of


def _with_wanted_frames(rec: dict, wants: Sequence[bool | None]) -> dict:
    """rec with `rgb` cut to the rows of the worlds that want frames (`rgb_row`: world -> row,
    -1 for none; None: an empty world)."""
    if all(w is not False for w in wants):  # every rollout keeps its frames: no gather
        return {**rec, "rgb_row": np.arange(len(wants), dtype=np.int32)}
    index, row_of = _row_index([bool(w) for w in wants])
    if not (row_of >= 0).any():
        return {**{k: v for k, v in rec.items() if k != "rgb"}, "rgb": {}, "rgb_row": row_of}
    return {**rec, "rgb": _rows(rec["rgb"], jnp.asarray(index)), "rgb_row": row_of}
