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

Here: writing the datasets (resume, skip, the token store of tokenizer=). The stages before it,
each re-exported here: the configs (datagen_config.py), the plan of rollouts (plan.py), the
rollouts on the engine and their cutting into episodes (rollouts.py).
"""

from __future__ import annotations

import functools
import shutil
import time
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gr2jax.config import ConfigError
from gr2jax.data.datagen_config import (  # noqa: F401  (the configs: re-exported here)
    _STREAM_TEXT,
    CAMERAS,
    EPISODES_PER_CHAIN,
    EXPERT_NAME,
    FRAME_CHOICES,
    GENERATOR_VERSIONS,
    GENERIC_CAPTION,
    PROGRESS_SUFFIX,
    SINGLES_SHARE,
    DataConfig,
    DemoConfig,
    GenerationError,
    VideoConfig,
    _hashed_config,
    config_hash,
    demo_counts,
    get_data_config,
    with_demo_count,
)
from gr2jax.data.plan import (  # noqa: F401  (re-exported)
    Rollout,
    longest_first,
    plan_demos,
    plan_video,
    resettable_states,
    sample_chain,
    single_task_names,
)
from gr2jax.data.rollouts import (  # noqa: F401  (re-exported)
    _Track,
    check_runner,
    engine_shape,
    frame_encoder,
    reset_inputs,
    run_plan,
    runner_for,
)
from gr2jax.data.staging import (  # noqa: F401  (re-exported: tests reach the resume record)
    _CodedWriter,
    _ensure_codes,
    _load_tokenizer,
    _open_codes,
    _open_writer,
    _progress_file,
    _read_progress,
    _save_progress,
)
from gr2jax.data.writer import DatasetWriter
from gr2jax.locks import exclusive
from gr2jax.rollout.engine import Runner
from gr2jax.rollout.policy import Policy
from gr2jax.sim.instructions import TRAIN_INSTRUCTIONS, sample_train_instruction
from gr2jax.sim.task_catalog import TASK_NAMES

PROGRESS_LINE_SECONDS = 30.0  # progress=false: a plain progress line at most this often
FRAME_SAMPLE_EVERY = 64  # frames=sample: rollouts 0, 64, 128, ... keep their episodes' frames


# ------------------------------------------------------------------------------------------
# Writing datasets


class Result(NamedTuple):
    path: Path
    skipped: bool  # a finalized dataset of the same config hash was already there
    num_episodes: int
    info: dict  # the generation counters written into meta["info"]["generation"]
    seconds: float
    token_store: Path | None = None  # its codes, written in the same pass (tokenizer=)
    timing: dict | None = None  # where this run's time went (run_rollouts' timing, finalize_s)


def keeps_frames(frames: str, rid: int) -> bool:
    """Whether rollout `rid`'s episodes are written with their frames under DataConfig.frames
    (the others keep only their codes)."""
    return frames == "all" or (frames == "sample" and rid % FRAME_SAMPLE_EVERY == 0)


def _train_texts() -> list[str]:
    return [s for t in TASK_NAMES for s in TRAIN_INSTRUCTIONS[t]]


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
    encode = frame_encoder(tok, codes.views) if codes is not None else None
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

    # Episodes are written in the order the rollouts start (`todo`), not the order they end:
    # a finished rollout waits until every one started before it is written. So the dataset
    # (its episode numbers, its fingerprint) does not depend on timing, and a resumed run,
    # whose written rollouts are a prefix of `todo`, continues it exactly as an uninterrupted
    # run would have. A kill loses the waiting rollouts; they run again.
    position = {r.rid: k for k, r in enumerate(todo)}
    waiting: dict[int, _Track] = {}
    written = 0

    def on_done(track: _Track) -> None:
        nonlocal written
        waiting[position[track.rollout.rid]] = track
        while written in waiting:
            ready = waiting.pop(written)
            handle(ready, target, counters)
            state["done"].append(ready.rollout.rid)
            written += 1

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

    timing: dict = {}
    t_rollouts = time.time()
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
            timing=timing,
        )
    finally:
        bar.close()
    timing["rollouts_s"] = time.time() - t_rollouts
    if waiting:  # every rollout ends, so none can still wait for an earlier one
        raise RuntimeError(f"{len(waiting)} finished rollouts were never written")
    if writer.num_episodes == 0:
        shutil.rmtree(writer.staging, ignore_errors=True)
        if codes is not None:
            codes.abort()
        _progress_file(path).unlink(missing_ok=True)
        raise GenerationError(empty_message(counters))
    t_end = time.time()
    ds = writer.finalize(info={"generation": counters})
    store = codes.finalize(ds.meta.get("fingerprint")) if codes is not None else None
    _progress_file(path).unlink(missing_ok=True)
    timing["finalize_s"] = time.time() - t_end
    say(f"{path}: {len(ds)} episodes, {ds.meta['num_steps']} steps ({time.time() - t0:.0f} s)")
    if store is not None:
        say(f"{store}: the codes of every episode (tokenizer {codes.tok.path})")
    return Result(path, False, len(ds), counters, time.time() - t0, store, timing)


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
