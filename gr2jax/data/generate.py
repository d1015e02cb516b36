"""Simulated datasets: labelled demonstrations and an action-free captioned video corpus.

    cfg = get_data_config("default", ["demos.singles_per_variant=4"])
    runner = runner_for(cfg)                      # one env + compiled rollout for both sets
    generate_demos(cfg, "data/demos_default", runner=runner)
    generate_video(cfg, "data/video_default", runner=runner)

The policy is the scripted expert (`gr2jax.sim.experts`) or any rollout `Policy`
(gr2jax/rollout/policy.py, the interface the evaluation takes too). Rollouts run on the rollout
engine (gr2jax/rollout/engine.py): one jitted `lax.scan` over `cfg.chunk` control steps,
vmapped over `cfg.batch` worlds; between chunks the host cuts the recorded steps into episodes
(`_Track`, here) and the engine refills finished worlds with the next planned rollouts
(continuous batching: one compile, no world idles longer than a chunk).

Demonstrations (kind "demonstrations"): per variant, single-task rollouts and 5-task chains,
success-filtered by the oracle (`tasks.success_all`); a chain keeps its successful prefix as
one episode per subtask, each with its own training paraphrase. Video (kind "video"): chains
from random resettable layouts with domain randomisation, action noise and random perturbation
segments, cut in hindsight at every step where the oracle reports a task newly achieved relative
to the segment's first state (`hindsight.achievement_clips`, as CALVIN labels its play data; or
into fixed-length clips with video.segment=fixed), each clip captioned with a training paraphrase
of its achieved task. docs/data_format.md ("Generated datasets") documents every choice.

Runs are resumable (a crash keeps every finished rollout) and skipped when a finalized dataset
with the same config hash exists.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import math
import shutil
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.config import ConfigError, apply_overrides, get_preset, register_preset, to_dict
from gr2jax.data.hindsight import achievement_clips, achievement_cuts
from gr2jax.data.store import (
    EPISODES,
    META,
    DatasetError,
    DatasetWriter,
    _episode_name,
    open_dataset,
    read_json_object,
)
from gr2jax.errors import JobFailed
from gr2jax.eval import sequences
from gr2jax.locks import exclusive
from gr2jax.rollout.engine import EngineShape, Runner, SlotParams, run_rollouts
from gr2jax.rollout.policy import Policy
from gr2jax.sim.instructions import TRAIN_INSTRUCTIONS, sample_train_instruction
from gr2jax.sim.task_catalog import TASK_INDEX, TASK_NAMES, task_category

# Enters each dataset's config hash and meta["info"]: bump a kind's version whenever its data
# changes for the same config. Video 2: achievement segmentation (VideoConfig.segment).
GENERATOR_VERSIONS = {"demos": 1, "video": 2}
PROGRESS_SUFFIX = ".progress.json"  # sibling of the dataset folder while a write is unfinished
PROGRESS_LINE_SECONDS = 30.0  # progress=false: a plain progress line at most this often
EXPERT_NAME = "sim.experts"
GENERIC_CAPTION = "the robot arm moves above the desk"
CAMERAS = ("static", "wrist")  # both rendered at image_size x image_size
# Independent RNG streams (numpy SeedSequence entropy), never CALVIN's legacy evaluation draw.
_STREAM_DEMOS, _STREAM_VIDEO, _STREAM_TEXT = 101, 202, 303
# Config fields that change how fast data is made, not what is made: left out of the hash.
_EXECUTION_FIELDS = ("batch", "chunk")
FRAME_CHOICES = ("all", "sample", "none")
FRAME_SAMPLE_EVERY = 64  # frames=sample: rollouts 0, 64, 128, ... keep their episodes' frames


class GenerationError(JobFailed):
    """Generation could not produce a dataset from a valid config (no successful episode, no
    captioned clip). A config that cannot work (an unreachable task, another dataset's path)
    is a ConfigError, raised before anything runs."""


# ------------------------------------------------------------------------------------------
# Configuration


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Labelled demonstrations. Counts are rollouts per variant; failures are filtered out."""

    singles_per_variant: int = 6
    chains_per_variant: int = 1
    tasks: tuple[str, ...] = ()  # single-task rollouts draw from these; () = every resettable one
    action_noise: float = 0.0  # std of Gaussian noise on the 6 motion components (action units)
    perturb_prob: float = 0.0  # per-step chance to start a random perturbation segment

    def __post_init__(self):
        if self.singles_per_variant < 0 or self.chains_per_variant < 0:
            raise ValueError("DemoConfig: rollout counts must be >= 0")
        unknown = [t for t in self.tasks if t not in TASK_INDEX]
        if unknown:
            raise ValueError(f"DemoConfig.tasks: unknown {unknown}; expected names of TASK_NAMES")
        if self.action_noise < 0 or not 0 <= self.perturb_prob <= 1:
            raise ValueError("DemoConfig: action_noise >= 0 and perturb_prob in [0, 1]")


@dataclasses.dataclass(frozen=True)
class VideoConfig:
    """The action-free captioned video corpus (domain randomisation on).

    Clips (`segment`):
    - "achievement" (default; CALVIN's hindsight labelling of play data): each rollout is cut at
      the steps where the oracle reports a task newly achieved relative to the state at the
      segment's start (the rollout's first step or the previous cut). Each achievement gives one
      clip, from the previous cut to the achievement step plus `settle` steps (never past the
      next cut), captioned with a training paraphrase of that task; at most `max_len` steps (the
      last ones before the achievement) and dropped when the segment up to the achievement has
      fewer than `min_len` steps. `gr2jax.data.hindsight.achievement_clips` does the cutting.
    - "fixed" (generator version 1's clips): consecutive, non-overlapping clips of `clip_len`
      steps, captioned with a task achieved anywhere inside, relative to the clip's first step.
    `unachieved` is what happens to footage in which nothing was achieved: "fixed" clips
    without an achievement, or ("achievement") the tail after the last achievement and the
    start of segments longer than `max_len` (cut into pieces of `min_len`..`max_len` steps).
    """

    rollouts: int = 12
    steps: int = 160  # control steps per rollout (fewer if its 5-task chain finishes earlier)
    segment: Literal["achievement", "fixed"] = "achievement"
    min_len: int = 16  # achievement: shorter segments (to the achievement step) are dropped
    max_len: int = 120  # achievement: clip length cap (settle steps included)
    settle: int = 4  # achievement: steps kept after the achievement step (the outcome)
    clip_len: int = 80  # fixed: clip length (a task takes the expert ~60-180 steps)
    unachieved: Literal["drop", "generic"] = "drop"  # footage in which no task was achieved
    # Per-step action noise stalls sim.experts (its waypoints need the target to arrive within
    # 0.1 mm), so diversity comes from perturbation segments, which it recovers from.
    action_noise: float = 0.0
    perturb_prob: float = 0.01
    colour_jitter: float = 0.15  # render.randomize_render_params, as EnvConfig's jitters
    light_jitter: float = 0.4
    cam_pos_jitter: float = 0.02
    cam_rot_jitter: float = 0.03

    def __post_init__(self):
        if self.rollouts < 0 or self.clip_len < 1 or self.steps < 1:
            raise ValueError("VideoConfig: rollouts >= 0, steps >= 1 and clip_len >= 1")
        if self.segment == "fixed" and self.steps < self.clip_len:
            raise ValueError("VideoConfig: segment=fixed needs steps >= clip_len")
        if not 1 <= self.min_len <= self.max_len or not 0 <= self.settle < self.max_len:
            raise ValueError("VideoConfig: 1 <= min_len <= max_len and 0 <= settle < max_len")
        if self.action_noise < 0 or not 0 <= self.perturb_prob <= 1:
            raise ValueError("VideoConfig: action_noise >= 0 and perturb_prob in [0, 1]")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Everything `make data` needs. `batch` and `chunk` only change speed (not in the hash)."""

    seed: int = 0
    variants: tuple[str, ...] = ("A", "B", "C", "D")
    image_size: int = 64  # static and wrist cameras, square
    chain_length: int = 5
    max_steps_per_task: int = 360  # a subtask not achieved by then fails (CALVIN's 360)
    expert_done_grace: int = 30  # steps a policy may report done without success before failing
    perturb_len: int = 10  # steps of one random perturbation segment
    batch: int = 8  # worlds stepped in parallel
    chunk: int = 16  # control steps per jitted scan call
    # Frames written to disk: "all"; with tokenizer= (every frame's codes in the token store,
    # encoded on the device) "sample" keeps those of every FRAME_SAMPLE_EVERY-th rollout's
    # episodes (to look at, or to train a tokenizer on) and "none" no frames; the others never
    # leave the device. 20k demonstrations' frames are ~50 GB, their codes ~2 GB: a lent
    # GPU's disk holds 64 GiB.
    frames: str = "all"
    demos: DemoConfig = DemoConfig()
    video: VideoConfig = VideoConfig()

    def __post_init__(self):
        if self.frames not in FRAME_CHOICES:
            raise ValueError(
                f"DataConfig.frames={self.frames!r}; expected one of {', '.join(FRAME_CHOICES)}"
            )
        bad = [v for v in self.variants if v not in ("A", "B", "C", "D")]
        if bad or not self.variants:
            raise ValueError(f"DataConfig.variants: {self.variants}; expected letters A-D")
        for name in ("image_size", "chain_length", "max_steps_per_task", "batch", "chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"DataConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.perturb_len < 1 or self.expert_done_grace < 0:
            raise ValueError("DataConfig: perturb_len >= 1 and expert_done_grace >= 0")


register_preset("data", "default", DataConfig())
register_preset(
    "data",
    "large",
    DataConfig(
        batch=1024,
        chunk=32,
        demos=DemoConfig(singles_per_variant=1000, chains_per_variant=250),
        video=VideoConfig(rollouts=8192, steps=240),
    ),
)


# Successful episodes per rollout, as the experts' 100% single-task and ~90% per-subtask chain
# success make them: a single gives ~1, a 5-task chain its successful prefix, ~4.
EPISODES_PER_CHAIN = 4
SINGLES_SHARE = 0.8


def demo_counts(demos: int, variants: int) -> tuple[int, int]:
    """(singles_per_variant, chains_per_variant) for about `demos` demonstrations over
    `variants` variants: SINGLES_SHARE of them from singles, the rest from chains."""
    if demos < 1 or variants < 1:
        raise ConfigError(f"demos={demos}: expected a number of demonstrations >= 1")
    singles = math.ceil(demos * SINGLES_SHARE / variants)
    chains = math.ceil(demos * (1 - SINGLES_SHARE) / (EPISODES_PER_CHAIN * variants))
    return singles, chains


def with_demo_count(cfg: DataConfig, demos: int) -> DataConfig:
    """`cfg` with rollout counts for about `demos` demonstrations over its variants
    (`demo_counts`): `make_data demos=N`."""
    singles, chains = demo_counts(demos, len(cfg.variants))
    counts = dict(singles_per_variant=singles, chains_per_variant=chains)
    return dataclasses.replace(cfg, demos=dataclasses.replace(cfg.demos, **counts))


def get_data_config(preset: str = "default", overrides: Sequence[str] = ()) -> DataConfig:
    """A preset ("default", "large") with `key=value` overrides (dotted for demos./video.)."""
    return apply_overrides(get_preset("data", preset), list(overrides))


def _hashed_config(cfg: DataConfig, what: str) -> dict:
    shared = {k: v for k, v in to_dict(cfg).items() if k not in ("demos", "video")}
    for k in _EXECUTION_FIELDS:
        shared.pop(k)
    if shared.get("frames") == "all":
        shared.pop("frames")  # the default: the hash of a dataset written before the option
    return {"what": what, **shared, what: to_dict(getattr(cfg, what))}


def config_hash(cfg: DataConfig, what: str, policy_name: str) -> str:
    """16 hex digits identifying what a dataset of `what` ("demos"/"video") will contain."""
    blob = {"generator_version": GENERATOR_VERSIONS[what], "policy": policy_name}
    blob.update(_hashed_config(cfg, what))
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------------------
# Symbolic planning: which layouts and tasks to roll out

BLOCK_KEYS = sequences.BLOCK_KEYS
_PLACES = ("table", "slider_right", "slider_left", "drawer")  # what env.make_spec can lay out


@functools.cache
def resettable_states() -> tuple[tuple[tuple[str, object], ...], ...]:
    """Every symbolic state env.reset can lay out (hand empty), frozen for caching.

    CALVIN's initial-state keys; blocks on the table (up to 3 slots), in either shelf spot (at
    most one each) or in the drawer (at most one, open or closed). A superset of CALVIN's 192.
    """
    keys = ("led", "lightbulb", "slider", "drawer", *BLOCK_KEYS)
    out = []
    for values in itertools.product(
        (0, 1), (0, 1), ("right", "left"), ("closed", "open"), _PLACES, _PLACES, _PLACES
    ):
        blocks = values[4:]
        if any(blocks.count(p) > 1 for p in ("slider_right", "slider_left", "drawer")):
            continue
        out.append(tuple(zip(keys, values, strict=True)) + (("grasped", 0),))
    return tuple(out)


def _applicable(state: Mapping[str, object], task: str) -> bool:
    return len(sequences.matching_branches(state, task)) == 1


@functools.cache
def single_task_names() -> tuple[str, ...]:
    """Tasks that some resettable layout allows (all but place_*, stack and unstack, which need
    a grasped block or a stack: those are demonstrated inside chains)."""
    return tuple(t for t in TASK_NAMES if any(_applicable(dict(s), t) for s in resettable_states()))


@functools.cache
def _states_for_task(task: str) -> tuple[tuple[tuple[str, object], ...], ...]:
    return tuple(s for s in resettable_states() if _applicable(dict(s), task))


@functools.cache
def valid_chains(frozen_state: tuple, length: int) -> tuple[tuple[str, ...], ...]:
    """Every valid `length`-task sequence from a state under sequences.py's rules (each step has
    exactly one matching precondition branch; no category twice), in TASK_NAMES order."""
    out: list[tuple[str, ...]] = []

    def extend(state, prefix, used):
        if len(prefix) == length:
            out.append(tuple(prefix))
            return
        for task in TASK_NAMES:
            if task_category(task) in used:
                continue
            branches = sequences.matching_branches(state, task)
            if len(branches) == 1:
                extend({**state, **branches[0][1]}, [*prefix, task], used | {task_category(task)})

    extend(dict(frozen_state), [], frozenset())
    return tuple(out)


def sample_chain(
    rng: np.random.Generator, states: Sequence[tuple], length: int
) -> tuple[dict, tuple[str, ...]]:
    """(state, tasks): a uniform state of `states`, then a uniform valid chain from it.

    Uniform over valid sequences is the distribution of CALVIN's rejection sampler; the draw
    uses a numpy Generator (PCG64) seeded from our config, not the evaluation's legacy RNG.
    """
    for _ in range(1000):
        state = states[int(rng.integers(len(states)))]
        chains = valid_chains(state, length)
        if chains:
            return dict(state), chains[int(rng.integers(len(chains)))]
    raise GenerationError(f"no valid {length}-task chain from the sampled layouts")


class Rollout(NamedTuple):
    """One planned rollout: a layout, the tasks to perform in order, and its noise settings."""

    rid: int  # index in the plan: seeds every random draw of this rollout
    kind: str  # "single", "chain" or "video"
    variant: str
    state: dict  # symbolic layout (sequences.py keys)
    tasks: tuple[str, ...]
    yaw_seed: int  # ResetSpec.seed (block yaws)


def plan_demos(cfg: DataConfig) -> list[Rollout]:
    """Singles first (variants interleaved), then chains; a pure function of the config."""
    rng = np.random.default_rng([cfg.seed, _STREAM_DEMOS])
    allowed = cfg.demos.tasks or single_task_names()
    unreachable = [t for t in allowed if t not in single_task_names()]
    if unreachable:
        raise ConfigError(
            f"demos.tasks {unreachable} cannot start from a reset layout (they need a grasped "
            "block or a stack); they are demonstrated inside chains"
        )
    out: list[Rollout] = []
    for _ in range(cfg.demos.singles_per_variant):
        for v in cfg.variants:
            task = allowed[int(rng.integers(len(allowed)))]
            states = _states_for_task(task)
            state = dict(states[int(rng.integers(len(states)))])
            out.append(Rollout(len(out), "single", v, state, (task,), int(rng.integers(2**31))))
    initial = sequences._initial_states()  # CALVIN's 192 evaluation layouts, hashable
    for _ in range(cfg.demos.chains_per_variant):
        for v in cfg.variants:
            state, tasks = sample_chain(rng, initial, cfg.chain_length)
            out.append(Rollout(len(out), "chain", v, state, tasks, int(rng.integers(2**31))))
    return out


def longest_first(rollouts: Sequence[Rollout]) -> list[Rollout]:
    """The rollouts in the order they start on the engine: most subtasks first (stable).

    The worlds run in one batch of fixed shape, so the last rollouts to start set the tail,
    where most worlds idle. In plan order the 5-task chains came last: on an H100, 12,000
    demonstrations at 4,096 worlds spent 130 of 345 s on their last 600 rollouts, mostly
    chains. Started first, they run beside the singles; there the stage was not measurably
    shorter (272 s after the compile), since a step's cost grows with the episodes being cut
    and encoded (datagen_h100_12k_longest_first.log), but no world idles behind a late chain."""
    return sorted(rollouts, key=lambda r: -len(r.tasks))


def plan_video(cfg: DataConfig) -> list[Rollout]:
    """Chains from any resettable layout, variants in turn."""
    rng = np.random.default_rng([cfg.seed, _STREAM_VIDEO])
    out: list[Rollout] = []
    for i in range(cfg.video.rollouts):
        v = cfg.variants[i % len(cfg.variants)]
        state, tasks = sample_chain(rng, resettable_states(), cfg.chain_length)
        out.append(Rollout(i, "video", v, state, tasks, int(rng.integers(2**31))))
    return out


# ------------------------------------------------------------------------------------------
# Policies


def engine_shape(cfg: DataConfig) -> EngineShape:
    return EngineShape(cfg.image_size, cfg.batch, cfg.chunk, cfg.chain_length)


def runner_for(cfg: DataConfig, policy: Policy | Callable[[Any], Policy] | None = None) -> Runner:
    """The rollout engine for a config's shapes. policy: a rollout Policy, or a function of the
    env that builds one (a scripted policy needs the env); default the scripted expert.
    Build it once and pass it to generate_demos and generate_video: they share its compile."""
    return Runner(engine_shape(cfg), policy, expert_name=EXPERT_NAME)


def check_runner(runner: Runner, cfg: DataConfig) -> None:
    """A Runner serves every config with its shapes (image_size, batch, chunk, chain_length)."""
    if tuple(runner.shape) != tuple(engine_shape(cfg)):
        raise GenerationError(
            f"the Runner was built for (image_size, batch, chunk, chain_length) = "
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
    fetched, codes where the chunk was encoded, vectors, oracle bits)."""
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
) -> None:
    """Roll out every plan entry on the engine (gr2jax/rollout/engine.py run_rollouts), each
    cut into episodes by its _Track; `on_done(track)` per rollout, in completion order.
    encode: a chunk's records -> the same with `codes` (`chunk_encoder`), on the device;
    wants_frames(rollout): whether its frames come to the host (else only its codes)."""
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
    )


def chunk_encoder(tok, views: Sequence[str]) -> Callable[[dict], dict]:
    """A chunk's records -> the same plus `codes` {view: uint16 [B, chunk, h, w]}: every frame
    encoded on the device where it was rendered, one control step (B frames) per call, so
    frames need not leave the device (20k episodes' frames are ~50 GB, their codes ~2 GB)."""
    return functools.partial(_encode_chunk, tok.params, cfg=tok.cfg, views=tuple(views))


@functools.partial(jax.jit, static_argnames=("cfg", "views"))
def _encode_chunk(params, rec: dict, cfg, views: tuple[str, ...]) -> dict:
    from gr2jax.tokenizer.model import encode

    steps = {v: jnp.swapaxes(rec["rgb"][v], 0, 1) for v in views}  # [chunk, B, H, W, 3]
    codes = jax.lax.map(lambda f: {v: encode(params, f[v], cfg, v) for v in views}, steps)
    return {**rec, "codes": {v: jnp.swapaxes(c, 0, 1) for v, c in codes.items()}}


# ------------------------------------------------------------------------------------------
# Writing datasets


class Result(NamedTuple):
    path: Path
    skipped: bool  # a finalized dataset of the same config hash was already there
    num_episodes: int
    info: dict  # the generation counters written into meta["info"]["generation"]
    seconds: float
    token_store: Path | None = None  # its codes, written in the same pass (tokenizer=)


def keeps_frames(frames: str, rid: int) -> bool:
    """Whether rollout `rid`'s episodes are written with their frames under DataConfig.frames
    (the others keep only their codes)."""
    return frames == "all" or (frames == "sample" and rid % FRAME_SAMPLE_EVERY == 0)


class _CodedWriter:
    """A DatasetWriter whose every episode's codes (encoded on the device, `chunk_encoder`) go
    to a token store's writer; the dataset gets the frames the episode came with, if any."""

    def __init__(self, writer: DatasetWriter, codes):
        self.writer, self.codes = writer, codes

    def add_episode(self, *, frames, codes, **episode) -> int:
        length = len(next(iter(codes.values())))
        index = self.writer.add_episode(frames=frames, length=length, **episode)
        self.codes.add_codes(index, codes)
        return index


def _load_tokenizer(tokenizer):
    """The tokenizer of tokenizer= (a bad path is one clear line before anything is written)."""
    from gr2jax.tokenizer.train import load_tokenizer

    return load_tokenizer(tokenizer)


def _open_codes(tok, path: Path, cfg: DataConfig, writer: DatasetWriter, say):
    """The token store built in the same pass (tokenizer=): staged beside the dataset's own
    staging as <store>.partial and resumed with it, its episodes those the dataset keeps."""
    from gr2jax.tokenizer.store import (
        TokenStoreWriter,
        default_encode_batch,
        store_views,
        token_store_path,
    )

    out = token_store_path(path, tok.path)
    views = store_views(tok, CAMERAS)
    size = [cfg.image_size, cfg.image_size]
    codes = TokenStoreWriter(
        tok,
        out,
        path,
        views,
        batch=default_encode_batch(),
        staging=out.with_name(out.name + ".partial"),
        images={v: size for v in views},
    )
    missing = codes.keep_first(writer.num_episodes)
    if missing:  # written, not yet encoded when the last run stopped: encode them from disk
        say(f"{out.name}: encoding {len(missing)} episodes the last run left without codes")
    for i in missing:
        episode = writer.staging / EPISODES / _episode_name(i)
        if not (episode / f"frames_{views[0]}.npy").is_file():
            raise GenerationError(
                f"{episode} has no codes and was written without frames (frames="
                f"{cfg.frames}): run the same command with overwrite=true to generate it again"
            )
        codes.add(i, {v: np.load(episode / f"frames_{v}.npy") for v in views})
    return codes


def _ensure_codes(tok, path: Path) -> Path:
    """A skipped (finalized) dataset's token store under `tok`, built from its frames unless it
    is there already."""
    from gr2jax.tokenizer.store import ensure_token_store

    ds = open_dataset(path)
    fingerprint = ds.meta.get("fingerprint")
    return Path(ensure_token_store(str(path), tok, Path(tok.path), ds.episode_lengths, fingerprint))


def _progress_file(path: Path) -> Path:
    return path.with_name(path.name + PROGRESS_SUFFIX)


def _train_texts() -> list[str]:
    return [s for t in TASK_NAMES for s in TRAIN_INSTRUCTIONS[t]]


def _read_progress(progress_file: Path) -> dict | None:
    """The resume record of a staging write; None (start the staging again) where it is missing
    or was torn by a kill: it is ours, and the episodes it vouched for are rewritten."""
    try:
        stored = json.loads(progress_file.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return stored if isinstance(stored, dict) and isinstance(stored.get("episodes"), int) else None


def _open_writer(path: Path, template: dict, h: str, overwrite: bool, say) -> tuple:
    """(writer, progress) for a fresh or resumed write; (None, dataset) when skipping."""
    progress_file = _progress_file(path)
    if (path / META).is_file() and not overwrite:  # overwrite=true replaces even a damaged one
        meta = read_json_object(path / META, "dataset meta.json")  # damaged: named, no traceback
        if meta.get("info", {}).get("config_hash") == h:
            progress_file.unlink(missing_ok=True)
            return None, open_dataset(path)
        raise ConfigError(
            f"{path} holds a dataset of another config (hash "
            f"{meta.get('info', {}).get('config_hash')}, this one {h}); pass overwrite=true "
            "or choose another out="
        )
    staging = path.with_name(path.name + ".partial")
    progress = {"config_hash": h, "done": [], "episodes": 0, "counters": {}}
    if staging.is_dir() and not overwrite:
        stored = _read_progress(progress_file)
        if stored is not None and stored.get("config_hash") == h:
            episodes = staging / "episodes"
            for d in episodes.iterdir() if episodes.is_dir() else ():
                if d.name.isdigit() and int(d.name) >= stored["episodes"]:
                    shutil.rmtree(d)  # written by a rollout that had not finished
            try:
                writer = DatasetWriter(path, template, resume=True)
                say(f"resuming {path}: {len(stored['done'])} rollouts already written")
                return writer, stored
            except DatasetError:
                pass
        say(f"discarding an unfinished write of another config in {staging}")
    writer = DatasetWriter(path, template, overwrite=True)
    progress_file.write_text(json.dumps(progress))
    return writer, progress


def _save_progress(path: Path, progress: dict) -> None:
    f = _progress_file(path)
    tmp = f.with_name(f.name + ".tmp")
    tmp.write_text(json.dumps(progress))
    tmp.replace(f)


def _generate(cfg: DataConfig, path: str | Path, *args, tokenizer=None, **kw) -> Result:
    """Write the dataset at `path`, its only writer (`<path>.lock` beside it): see `_write`.
    A bad tokenizer= is refused before anything is written."""
    if cfg.frames != "all" and not tokenizer:
        raise ConfigError(
            f"frames={cfg.frames} writes the pictures of most episodes only as codes: it needs "
            "tokenizer=CHECKPOINT (e.g. checkpoints/tokenizer_default), or frames=all"
        )
    tok = _load_tokenizer(tokenizer) if tokenizer else None
    with exclusive(path, "dataset generation", option="out"):
        return _write(cfg, path, *args, tok=tok, **kw)


def _write(
    cfg: DataConfig,
    path: str | Path,
    what: str,
    rollouts: Sequence[Rollout],
    handle: Callable[[_Track, DatasetWriter, dict], None],
    template: dict,
    *,
    runner: Runner | Callable[[], Runner] | None,
    policy: Policy | None,
    overwrite: bool,
    progress: bool,
    say: Callable[[str], None],
    empty_message: Callable[[dict], str],
    tok=None,
) -> Result:
    t0 = time.time()
    path = Path(path)
    if runner is None and policy is not None and not isinstance(policy, Policy):
        runner = runner_for(cfg, policy)  # a policy built from the env: its name needs it
    if isinstance(runner, Runner):
        policy_name = runner.policy.name
    else:
        policy_name = EXPERT_NAME if policy is None else policy.name
    h = config_hash(cfg, what, policy_name)
    template = dict(template)
    template["info"] = {
        "generator": "gr2jax.data.generate",
        "generator_version": GENERATOR_VERSIONS[what],
        "what": what,
        "config_hash": h,
        "policy": policy_name,
        "config": _hashed_config(cfg, what),
        **template.get("info", {}),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    writer, state = _open_writer(path, template, h, overwrite, say)
    if writer is None:
        say(f"{path}: a finalized dataset of this config ({h}) exists; skipped")
        gen = state.meta["info"].get("generation", {})
        store = _ensure_codes(tok, path) if tok else None
        return Result(path, True, len(state), gen, time.time() - t0, store)
    codes = _open_codes(tok, path, cfg, writer, say) if tok else None
    target = writer if codes is None else _CodedWriter(writer, codes)
    encode = chunk_encoder(tok, codes.views) if codes is not None else None
    if runner is None:
        runner = runner_for(cfg, policy)
    elif not isinstance(runner, Runner):
        runner = runner()
    check_runner(runner, cfg)
    done = set(state["done"])
    todo = longest_first([r for r in rollouts if r.rid not in done])
    counters = state["counters"]

    from tqdm import tqdm

    bar = tqdm(
        total=len(rollouts),
        initial=len(done),
        desc=path.name,
        unit="rollout",
        disable=not progress,
    )

    last_line = time.time()

    def on_done(track: _Track) -> None:
        handle(track, target, counters)
        state["done"].append(track.rollout.rid)

    def on_chunk() -> None:
        nonlocal last_line
        # Once per chunk, not per rollout: the record lists every finished rollout, so saving
        # it per rollout grew quadratically (20k rollouts: ~2.4 GB of JSON). A kill before the
        # save loses only this chunk's rollouts: their episodes (numbered past the saved
        # count) are dropped on resume and the rollouts run again.
        state["episodes"] = writer.num_episodes
        if codes is not None:
            codes.sync()  # the codes of every episode the record vouches for are on disk
        _save_progress(path, state)
        bar.set_postfix(episodes=writer.num_episodes)
        if not progress and time.time() - last_line >= PROGRESS_LINE_SECONDS:
            # No bar (a log file, a detached GPU job): a plain line now and then instead.
            last_line = time.time()
            say(
                f"{path.name}: {len(state['done'])}/{len(rollouts)} rollouts, "
                f"{writer.num_episodes} episodes, {time.time() - t0:.0f} s"
            )

    try:
        run_plan(
            runner,
            cfg,
            todo,
            on_done,
            progress=bar.update,
            on_chunk=on_chunk,
            encode=encode,
            wants_frames=lambda r: codes is None or keeps_frames(cfg.frames, r.rid),
        )
    finally:
        bar.close()
    if writer.num_episodes == 0:
        shutil.rmtree(writer.staging, ignore_errors=True)
        if codes is not None:
            codes.abort()
        _progress_file(path).unlink(missing_ok=True)
        raise GenerationError(empty_message(counters))
    ds = writer.finalize(info={"generation": counters})
    store = codes.finalize(ds.meta.get("fingerprint")) if codes is not None else None
    _progress_file(path).unlink(missing_ok=True)
    say(f"{path}: {len(ds)} episodes, {ds.meta['num_steps']} steps ({time.time() - t0:.0f} s)")
    if store is not None:
        say(f"{store}: the codes of every episode (tokenizer {codes.tok.path})")
    return Result(path, False, len(ds), counters, time.time() - t0, store)


def _bump(counters: dict, *keys) -> None:
    d = counters
    for k in keys[:-1]:
        d = d.setdefault(k, {})
    d[keys[-1]] = d.get(keys[-1], 0) + 1


def _instruction_rng(cfg: DataConfig, what: str, rid: int, j: int) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, _STREAM_TEXT, ("demos", "video").index(what), rid, j])


def _episode_arrays(steps: dict, cameras) -> dict:
    """The episode's pictures for its writer: frames (None where they stayed on the device)
    and, where the chunks were encoded, codes (a _CodedWriter's)."""
    have = all(f"rgb/{c}" in steps for c in cameras)
    out = {"frames": {c: steps[f"rgb/{c}"] for c in cameras} if have else None}
    codes = {k.split("/", 1)[1]: v for k, v in steps.items() if k.startswith("codes/")}
    return {**out, "codes": codes} if codes else out


def generate_demos(
    cfg: DataConfig,
    path: str | Path,
    *,
    runner: Runner | Callable[[], Runner] | None = None,
    policy: Policy | None = None,
    rollouts: Sequence[Rollout] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    say: Callable[[str], None] = print,
    tokenizer: str | Path | None = None,
) -> Result:
    """Success-filtered demonstrations at `path` (see the module docstring).

    rollouts: the plan (default `plan_demos(cfg)`; tests pass their own). Raises
    GenerationError when no rollout succeeded, naming the attempts per task.
    """
    plan = plan_demos(cfg) if rollouts is None else list(rollouts)
    cameras = CAMERAS
    size = cfg.image_size

    def handle(track: _Track, writer: DatasetWriter, counters: dict) -> None:
        r = track.rollout
        _bump(counters, "rollouts", r.kind)
        for task, ok in track.outcomes:
            _bump(counters, "attempts", task)
            if ok:
                _bump(counters, "successes", task)
        if r.kind == "chain":
            _bump(counters, "chain_prefix", str(len(track.episodes)))
        for ep in track.episodes:
            steps, j = ep["steps"], ep["j"]
            text = sample_train_instruction(ep["task"], _instruction_rng(cfg, "demos", r.rid, j))
            where = f"{r.kind}:r{r.rid:06d}" + (
                f":{j + 1}of{len(r.tasks)}" if r.kind == "chain" else ""
            )
            writer.add_episode(
                **_episode_arrays(steps, cameras),
                robot_obs=steps["robot_obs"],
                scene_obs=steps["scene_obs"],
                actions=steps["actions"],
                instruction=text,
                task=ep["task"],
                success=True,
                variant=r.variant,
                seed=r.rid,
                source=where,
            )

    def empty(counters):
        att, suc = counters.get("attempts", {}), counters.get("successes", {})
        per_task = ", ".join(f"{t} {suc.get(t, 0)}/{n}" for t, n in sorted(att.items()))
        return (
            f"no successful demonstrations: {sum(suc.values())} of {sum(att.values())} "
            f"attempted (sub)tasks succeeded (per task: {per_task}); nothing written. Check "
            "the policy (gr2jax/sim/experts.py) on these tasks."
        )

    template = {
        "kind": "demonstrations",
        "cameras": {c: [size, size] for c in cameras},
        "control_rate_hz": 30.0,
        "tasks": list(TASK_NAMES),
        "instructions": _train_texts(),
        "info": {
            "chains": "one episode per successful subtask of the chain's successful prefix",
            "last_step": "the final step is the success state; its action is the one executed "
            "from it (for a chain subtask: the next subtask's first action)",
            "actions": "executed (noise included, clipped, gripper +-1)",
        },
    }
    return _generate(
        cfg,
        path,
        "demos",
        plan,
        handle,
        template,
        runner=runner,
        policy=policy,
        overwrite=overwrite,
        progress=progress,
        say=say,
        empty_message=empty,
        tokenizer=tokenizer,
    )


def clip_caption(
    achieved: Sequence[str], executing: Collection[str], rng: np.random.Generator
) -> tuple[str, str]:
    """(task, caption) of a clip: one of the achieved tasks (those the policy was executing
    during the clip preferred, else any), drawn with `rng`, and a training paraphrase of it."""
    if not achieved:
        raise ValueError("clip_caption: no achieved task")
    preferred = [t for t in achieved if t in executing] or list(achieved)
    task = preferred[int(rng.integers(len(preferred)))]
    return task, sample_train_instruction(task, rng)


def generate_video(
    cfg: DataConfig,
    path: str | Path,
    *,
    runner: Runner | Callable[[], Runner] | None = None,
    policy: Policy | None = None,
    rollouts: Sequence[Rollout] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    say: Callable[[str], None] = print,
    tokenizer: str | Path | None = None,
) -> Result:
    """The captioned video corpus at `path` (kind "video"; see the module docstring)."""
    plan = plan_video(cfg) if rollouts is None else list(rollouts)
    cameras = CAMERAS
    size = cfg.image_size
    generic = cfg.video.unachieved == "generic"

    def handle(track: _Track, writer: DatasetWriter, counters: dict) -> None:
        r = track.rollout
        _bump(counters, "rollouts", "video")
        steps_count = counters.setdefault("steps", {"recorded": 0, "written": 0})
        steps_count["recorded"] += track.steps
        if cfg.video.segment == "achievement":
            seg = counters.setdefault("segments", {"achievements": 0, "short": 0})
            for key, value in track.cuts.items():
                seg[key] += value
        for k, ep in enumerate(track.episodes):
            steps, achieved = ep["steps"], ep["achieved"]
            _bump(counters, "clips", "total")
            rng = _instruction_rng(cfg, "video", r.rid, k)
            if achieved:
                task, caption = clip_caption(achieved, ep["executing"], rng)
                _bump(counters, "captioned", task)
                _bump(counters, "clips", "kept")
            elif generic:
                caption = GENERIC_CAPTION
                _bump(counters, "clips", "generic")
            else:
                _bump(counters, "clips", "dropped")
                continue
            t0 = int(steps["t"][0])
            steps_count["written"] += len(steps["t"])
            writer.add_episode(
                **_episode_arrays(steps, cameras),
                caption=caption,
                variant=r.variant,
                seed=r.rid,
                source=f"sim:r{r.rid:06d}:t{t0}-{t0 + len(steps['t']) - 1}:"
                + ("+".join(achieved) or "none"),
            )

    def empty(counters):
        if cfg.video.segment == "achievement":
            seg = counters.get("segments", {})
            return (
                f"no captioned clips: {seg.get('achievements', 0)} achievements in "
                f"{counters.get('steps', {}).get('recorded', 0)} steps, {seg.get('short', 0)} "
                f"of them after fewer than video.min_len={cfg.video.min_len} steps "
                "(video.unachieved=drop); check the policy or use video.unachieved=generic"
            )
        clips = counters.get("clips", {})
        return (
            f"no captioned clips: none of {clips.get('total', 0)} clips achieved a task "
            "(video.unachieved=drop); check the policy or use video.unachieved=generic"
        )

    instructions = _train_texts() + ([GENERIC_CAPTION] if generic else [])
    template = {
        "kind": "video",
        "cameras": {c: [size, size] for c in cameras},
        "control_rate_hz": 30.0,
        "tasks": list(TASK_NAMES),
        "instructions": instructions,
        "info": {
            "segment": cfg.video.segment,
            "clips": (
                "cut at every step where tasks.success_all reports a task newly achieved "
                "relative to the segment's first state (the rollout's start or the previous "
                f"achievement step); one clip per achievement, min_len {cfg.video.min_len}, "
                f"max_len {cfg.video.max_len} (the last steps), settle {cfg.video.settle}"
                if cfg.video.segment == "achievement"
                else f"consecutive, non-overlapping clips of {cfg.video.clip_len} steps"
            ),
            "captions": "hindsight: a training paraphrase of a task that tasks.success_all "
            "reports achieved (achievement: at the clip's achievement step, relative to the "
            "segment's first state; fixed: during the clip, relative to its first state), "
            "preferring the task the expert was executing; source lists every achieved task",
            "unachieved_clips": cfg.video.unachieved,
            "distractors": "none: the env has no distractor objects",
        },
    }
    return _generate(
        cfg,
        path,
        "video",
        plan,
        handle,
        template,
        runner=runner,
        policy=policy,
        overwrite=overwrite,
        progress=progress,
        say=say,
        empty_message=empty,
        tokenizer=tokenizer,
    )


def make_data(
    cfg: DataConfig,
    out: str | Path = "data",
    *,
    preset: str = "default",
    what: Sequence[str] = ("demos", "video"),
    policy: Policy | None = None,
    overwrite: bool = False,
    progress: bool = True,
    say: Callable[[str], None] = print,
    tokenizer: str | Path | None = None,
) -> dict[str, Result]:
    """`make data`: out/demos_<preset>/ and out/video_<preset>/, sharing one compiled Runner
    (built only when something has to be generated). tokenizer: a tokenizer checkpoint whose
    codes of every frame are written in the same pass, as each dataset's token store."""
    unknown = [w for w in what if w not in ("demos", "video")]
    if unknown or not what:
        raise ConfigError(f"what={','.join(what)}: expected demos and/or video")
    if empty := empty_requests(cfg, what):  # before anything is compiled or written
        raise ConfigError(empty)
    shared = functools.cache(lambda: runner_for(cfg, policy))
    results = {}
    for w in what:
        fn = generate_demos if w == "demos" else generate_video
        results[w] = fn(
            cfg,
            Path(out) / f"{w}_{preset}",
            runner=shared,
            policy=policy,
            overwrite=overwrite,
            progress=progress,
            say=say,
            tokenizer=tokenizer,
        )
    return results


def empty_requests(cfg: DataConfig, what: Sequence[str]) -> str | None:
    """Why a requested dataset would plan no rollout at all (None when each plans some): a
    config error, so the caller can refuse it before minutes of compiling and of generating
    the other dataset."""
    counts = {
        "demos": (
            cfg.demos.singles_per_variant + cfg.demos.chains_per_variant,
            "demos.singles_per_variant + demos.chains_per_variant",
        ),
        "video": (cfg.video.rollouts, "video.rollouts"),
    }
    empty = [f"{w} needs {counts[w][1]} >= 1" for w in what if w in counts and counts[w][0] < 1]
    return "; ".join(empty) + " (or leave it out of what=)" if empty else None


def generate_default(what: str, out: str | Path = "data", **kw) -> Result:
    """The default preset's `what` ("demos" or "video") at out/<what>_default (the pipeline's
    fallback when data/demos_default or data/video_default is missing)."""
    return make_data(get_data_config("default"), out, preset="default", what=(what,), **kw)[what]
