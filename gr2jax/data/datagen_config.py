"""What `make data` is asked for: the generation configs (DataConfig, with its demonstration
and video parts), their presets and config hash, and the constants every generation stage
shares. gr2jax/data/generate.py documents what the data is."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Sequence
from typing import Literal

from gr2jax.config import ConfigError, apply_overrides, get_preset, register_preset, to_dict
from gr2jax.errors import JobFailed
from gr2jax.sim.task_catalog import TASK_INDEX

# Enters each dataset's config hash and meta["info"]: bump a kind's version whenever its data
# changes for the same config. Video 2: achievement segmentation (VideoConfig.segment). Demos 2:
# rollouts start (and their episodes are written) longest expected first (plan.longest_first).
GENERATOR_VERSIONS = {"demos": 2, "video": 2}
PROGRESS_SUFFIX = ".progress.json"  # sibling of the dataset folder while a write is unfinished
EXPERT_NAME = "sim.experts"
GENERIC_CAPTION = "the robot arm moves above the desk"
CAMERAS = ("static", "wrist")  # both rendered at image_size x image_size
# Independent RNG streams (numpy SeedSequence entropy), never CALVIN's legacy evaluation draw.
_STREAM_DEMOS, _STREAM_VIDEO, _STREAM_TEXT = 101, 202, 303
# Config fields that change how fast data is made, not what is made: left out of the hash.
_EXECUTION_FIELDS = ("batch", "chunk")
FRAME_CHOICES = ("all", "sample", "none")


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
    # The world (gr2jax/sim/settings.py): "augmented" draws a new desk look and distractors
    # for about half the rollouts, each fixed over its episodes' frames (GR-2's augmentation,
    # made exact by rendering rather than inpainting; the evaluation settings stay unseen).
    setting: str = "simple"
    demos: DemoConfig = DemoConfig()
    video: VideoConfig = VideoConfig()

    def __post_init__(self):
        if self.frames not in FRAME_CHOICES:
            raise ValueError(
                f"DataConfig.frames={self.frames!r}; expected one of {', '.join(FRAME_CHOICES)}"
            )
        from gr2jax.sim.settings import SETTINGS

        if self.setting not in SETTINGS:
            raise ValueError(
                f"DataConfig.setting={self.setting!r}; expected one of {', '.join(SETTINGS)}"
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
    for key, default in (("frames", "all"), ("setting", "simple")):
        if shared.get(key) == default:
            shared.pop(key)  # the default: the hash of a dataset written before the option
    return {"what": what, **shared, what: to_dict(getattr(cfg, what))}


def config_hash(cfg: DataConfig, what: str, policy_name: str) -> str:
    """16 hex digits identifying what a dataset of `what` ("demos"/"video") will contain."""
    blob = {"generator_version": GENERATOR_VERSIONS[what], "policy": policy_name}
    blob.update(_hashed_config(cfg, what))
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]
