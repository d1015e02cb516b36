"""Generation rollouts on the engine (gr2jax/rollout/engine.py): the engine built for a
config, each world's reset inputs, the host-side tracks that cut a chunk's recorded steps into
episodes, and the on-device encoder that turns a chunk's frames into tokenizer codes."""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.data.datagen_config import EXPERT_NAME, DataConfig, GenerationError, VideoConfig
from gr2jax.data.hindsight import achievement_clips, achievement_cuts
from gr2jax.data.plan import BLOCK_KEYS, Rollout
from gr2jax.rollout.engine import EngineShape, Runner, SlotParams, run_rollouts
from gr2jax.rollout.policy import Policy
from gr2jax.sim.task_catalog import TASK_INDEX, TASK_NAMES

# ------------------------------------------------------------------------------------------
# Policies


def engine_shape(cfg: DataConfig) -> EngineShape:
    return EngineShape(cfg.image_size, cfg.batch, cfg.chunk, cfg.chain_length, cfg.setting)


def runner_for(cfg: DataConfig, policy: Policy | Callable[[Any], Policy] | None = None) -> Runner:
    """The rollout engine for a config's shapes. policy: a rollout Policy, or a function of the
    env that builds one (a scripted policy needs the env); default the scripted expert.
    Build it once and pass it to generate_demos and generate_video: they share its compile."""
    return Runner(engine_shape(cfg), policy, expert_name=EXPERT_NAME)


def check_runner(runner: Runner, cfg: DataConfig) -> None:
    """A Runner serves every config with its shapes (image_size, batch, chunk, chain_length)
    and world setting."""
    if tuple(runner.shape) != tuple(engine_shape(cfg)):
        raise GenerationError(
            f"the Runner was built for (image_size, batch, chunk, chain_length, setting) = "
            f"{tuple(runner.shape)}, the config has {tuple(engine_shape(cfg))}"
        )


def reset_inputs(cfg: DataConfig, rollouts: Sequence[Rollout | None]) -> tuple:
    """Batched arguments of `reset` for one rollout (or None = empty slot) per world."""
    from gr2jax.sim import env as sim_env

    n = len(rollouts)
    places = {
        "table": sim_env.PLACE_TABLE,
        "slider_right": sim_env.PLACE_SLIDER_RIGHT,
        "slider_left": sim_env.PLACE_SLIDER_LEFT,
        "drawer": sim_env.PLACE_DRAWER,
    }
    a = {k: np.zeros(n, np.int32) for k in ("variant", "led", "lightbulb", "slider", "drawer")}
    block_place = np.zeros((n, 3), np.int32)
    yaw_seed, rid = np.zeros(n, np.int32), np.zeros(n, np.int32)
    length = cfg.chain_length
    tasks, n_tasks = np.zeros((n, length), np.int32), np.ones(n, np.int32)
    noise, pprob = np.zeros(n, np.float32), np.zeros(n, np.float32)
    max_total, stop = np.ones(n, np.int32), np.ones(n, bool)
    clip_len, active = np.zeros(n, np.int32), np.zeros(n, bool)
    cut_on_achievement = np.zeros(n, bool)
    dr = np.zeros((n, 5), np.float32)
    v = cfg.video
    for b, r in enumerate(rollouts):
        if r is None:
            continue
        st = r.state
        a["variant"][b] = "ABCD".index(r.variant)
        a["led"][b], a["lightbulb"][b] = int(st["led"]), int(st["lightbulb"])
        a["slider"][b] = st["slider"] == "left"
        a["drawer"][b] = st["drawer"] == "open"
        block_place[b] = [places[st[k]] for k in BLOCK_KEYS]
        yaw_seed[b], rid[b] = r.yaw_seed, r.rid
        ids = [TASK_INDEX[t] for t in r.tasks]
        tasks[b] = ids + [ids[-1]] * (length - len(ids))
        n_tasks[b], active[b] = len(ids), True
        if r.kind == "video":
            noise[b], pprob[b] = v.action_noise, v.perturb_prob
            max_total[b], stop[b] = v.steps, False
            if v.segment == "fixed":
                clip_len[b] = v.clip_len
            else:
                cut_on_achievement[b] = True
            dr[b] = (v.colour_jitter, v.light_jitter, v.cam_pos_jitter, v.cam_rot_jitter, 1)
        else:
            noise[b], pprob[b] = cfg.demos.action_noise, cfg.demos.perturb_prob
            max_total[b] = len(ids) * cfg.max_steps_per_task + 2
    spec = sim_env.ResetSpec(
        variant=a["variant"],
        led=a["led"],
        lightbulb=a["lightbulb"],
        slider_left=a["slider"],
        drawer_open=a["drawer"],
        block_place=block_place,
        seed=yaw_seed,
    )
    params = SlotParams(
        tasks=tasks,
        n_tasks=n_tasks,
        action_noise=noise,
        perturb_prob=pprob,
        max_total_steps=max_total,
        stop_on_fail=stop,
        clip_len=clip_len,
        cut_on_achievement=cut_on_achievement,
        max_steps_per_task=np.full(n, cfg.max_steps_per_task, np.int32),
        done_grace=np.full(n, cfg.expert_done_grace, np.int32),
        perturb_len=np.full(n, cfg.perturb_len, np.int32),
        active=active,
    )
    seed = np.full(n, cfg.seed, np.int32)
    return spec, rid, seed, params, dr


# ------------------------------------------------------------------------------------------
# Cutting recorded steps into episodes (host, NumPy)

_ARRAYS = ("robot_obs", "scene_obs", "actions")


def _take(rec: Mapping, b: int, lo: int, hi: int) -> dict:
    """Steps lo..hi-1 of world b of a chunk record, copied (frames where the world's were
    fetched, in row `rgb_row`; codes where the chunk was encoded; vectors, oracle bits)."""
    row = int(rec["rgb_row"][b]) if "rgb_row" in rec else b
    out = {f"rgb/{c}": np.array(v[row, lo:hi]) for c, v in rec["rgb"].items()} if row >= 0 else {}
    for v, codes in rec.get("codes", {}).items():
        out[f"codes/{v}"] = np.array(codes[b, lo:hi])
    for k in (*_ARRAYS, "clip_ok", "j", "t"):
        out[k] = np.array(rec[k][b, lo:hi])
    return out


def _concat(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


class _Track:
    """The host-side record of one world's rollout: finished episodes and the open segment."""

    def __init__(self, rollout: Rollout, video: VideoConfig, wants_frames: bool = True):
        self.rollout = rollout
        self.video = video
        self.wants_frames = wants_frames  # False: the engine keeps its frames on the device
        self.segment: list[dict] = []
        self.episodes: list[dict] = []  # {"steps": concatenated arrays, "task"/"achieved": ...}
        self.outcomes: list[tuple[str, bool]] = []  # (subtask, success) in order
        self.cuts = {"achievements": 0, "short": 0}  # video, segment=achievement
        self.finished = False
        self.steps = 0  # live steps recorded

    def add(self, rec: Mapping, b: int) -> bool:
        """Take world b's live steps of a chunk; True when the rollout has finished."""
        live = np.asarray(rec["live"][b])
        n = int(live.sum())  # live steps are a prefix: `done` only ever turns on
        done = n == 0 or bool(rec["done"][b, n - 1])
        self.steps += n
        if n and self.rollout.kind != "video":
            self._add_subtasks(rec, b, n)
        elif n and self.video.segment == "fixed":
            self._add_clips(rec, b, n)
        elif n:
            self.segment.append(_take(rec, b, 0, n))
        if done and self.rollout.kind == "video" and self.video.segment == "achievement":
            self._cut_achievements()
        return done

    def _cut_achievements(self):
        """The whole rollout is recorded: cut it at its achievements (hindsight.py)."""
        if self.finished or not self.segment:
            return
        self.finished = True
        steps, self.segment = _concat(self.segment), []
        v, tasks = self.video, self.rollout.tasks
        clips = achievement_clips(
            steps["clip_ok"],
            min_len=v.min_len,
            max_len=v.max_len,
            settle=v.settle,
            unachieved=v.unachieved,
        )
        n_cuts = len(achievement_cuts(steps["clip_ok"]))
        n_kept = sum(c.cut is not None for c in clips)
        self.cuts = {"achievements": n_cuts, "short": n_cuts - n_kept}
        for c in clips:
            part = {k: x[c.lo : c.hi] for k, x in steps.items()}
            upto = steps["j"][c.lo : (c.hi if c.cut is None else c.cut + 1)]
            self.episodes.append(
                {
                    "steps": part,
                    "achieved": [TASK_NAMES[i] for i in c.tasks],
                    "executing": {tasks[min(int(i), len(tasks) - 1)] for i in upto},
                }
            )

    def _add_subtasks(self, rec, b, n):
        pos = 0
        ok, fail, j = rec["ok"][b, :n], rec["fail"][b, :n], rec["j"][b, :n]
        for k in np.nonzero(ok | fail)[0]:
            task = self.rollout.tasks[int(j[k])]
            self.outcomes.append((task, bool(ok[k])))
            if ok[k]:  # the success step ends this episode and starts the next one
                steps = _concat([*self.segment, _take(rec, b, pos, k + 1)])
                self.episodes.append({"steps": steps, "task": task, "j": int(j[k])})
            self.segment, pos = [_take(rec, b, k, k + 1)], k + 1
        self.segment.append(_take(rec, b, pos, n))

    def _add_clips(self, rec, b, n):
        pos, clip_len = 0, self.video.clip_len
        t = rec["t"][b, :n]
        for k in np.nonzero((t + 1) % clip_len == 0)[0]:
            steps = _concat([*self.segment, _take(rec, b, pos, k + 1)])
            achieved = np.nonzero(steps["clip_ok"].any(axis=0))[0]
            executing = {
                self.rollout.tasks[min(int(i), len(self.rollout.tasks) - 1)] for i in steps["j"]
            }
            self.episodes.append(
                {
                    "steps": steps,
                    "achieved": [TASK_NAMES[i] for i in achieved],
                    "executing": executing,
                }
            )
            self.segment, pos = [], k + 1
        self.segment.append(_take(rec, b, pos, n))


def run_plan(
    runner: Runner,
    cfg: DataConfig,
    rollouts: Sequence[Rollout],
    on_done: Callable[[_Track], None],
    *,
    progress: Callable[[], None] | None = None,
    on_chunk: Callable[[], None] | None = None,
    encode: Callable[[dict], dict] | None = None,
    wants_frames: Callable[[Rollout], bool] = lambda r: True,
    timing: dict | None = None,
) -> None:
    """Roll out every plan entry on the engine (gr2jax/rollout/engine.py run_rollouts), each
    cut into episodes by its _Track; `on_done(track)` per rollout, in completion order.
    encode: run_rollouts' on_device, a pack of frames -> their `codes` (`frame_encoder`);
    wants_frames(rollout): whether its frames come to the host (else only its codes);
    timing: filled with where the host's time went (run_rollouts)."""
    check_runner(runner, cfg)
    run_rollouts(
        runner,
        rollouts,
        functools.partial(reset_inputs, cfg),
        lambda r: _Track(r, cfg.video, wants_frames(r)),
        on_done,
        progress=progress,
        on_chunk=on_chunk,
        on_device=encode,
        timing=timing,
    )


def frame_encoder(
    tok, views: Sequence[str], *, merge_views: bool = False
) -> Callable[[dict], dict]:
    """run_rollouts' on_device for a tokenizer: frames {view: uint8 [P, H, W, 3]} (a pack of
    live steps gathered from a chunk) -> {"codes": {view: uint16 [P, h, w]}}, encoded on the
    device where they were rendered, so frames need not leave it (20k episodes' frames are ~50
    GB, their codes ~2 GB). merge_views: with a tokenizer shared by the views, encode the views'
    frames in one call (one batch twice as large): only the batching changes, the codes are the
    same up to bf16 rounding at a quantiser's boundaries (benchmarks/profile_datagen.py times
    the batchings against each other)."""
    if merge_views and not tok.cfg.shared_views:
        raise ValueError("merge_views needs a tokenizer shared by the views (shared_views)")
    return functools.partial(
        _encode_frames, tok.params, cfg=tok.cfg, views=tuple(views), merge_views=merge_views
    )


@functools.partial(jax.jit, static_argnames=("cfg", "views", "merge_views"))
def _encode_frames(params, frames: dict, cfg, views: tuple[str, ...], merge_views=False) -> dict:
    from gr2jax.tokenizer.model import encode

    if not merge_views:
        return {"codes": {v: encode(params, frames[v], cfg, v) for v in views}}
    both = encode(params, jnp.concatenate([frames[v] for v in views]), cfg, views[0])
    return {"codes": dict(zip(views, jnp.split(both, len(views)), strict=True))}
