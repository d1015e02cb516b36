"""Dataset generation (gr2jax/data/generate.py) with a stand-in policy and tiny sizes.

The stand-in is tests/sim/test_grasp.py's pick-up written as a JAX phase machine behind the
scripted expert's interface (run through its adapter, gr2jax/rollout/policy.py): for any
task it lifts the block named in the task (red when none), so it succeeds at lift_*_table and
fails at everything else, which exercises success filtering.
One Runner (16 x 16 cameras, 4 worlds, 16-step chunks) is compiled for the whole module.
"""

import contextlib
import dataclasses
import importlib.util
import json
import types
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import ConfigError
from gr2jax.data import generate as gen
from gr2jax.data import open_dataset
from gr2jax.data.plan import expected_steps
from gr2jax.data.writer import DatasetWriter
from gr2jax.eval import sequences
from gr2jax.rollout.policy import expert_policy
from gr2jax.sim import env as sim_env
from gr2jax.sim.instructions import EVAL_INSTRUCTION, TRAIN_INSTRUCTIONS, normalise
from gr2jax.sim.task_catalog import TASK_NAMES

# Long rollouts: `make test` runs them at XLA optimization level 1, not 0 (see Makefile).
pytestmark = pytest.mark.long_programs

REPO = Path(__file__).resolve().parents[2]

# ---- the stand-in policy ---------------------------------------------------------------------

_BLOCK_OF_TASK = np.array(
    [next((i for i, c in enumerate(("red", "blue", "pink")) if c in t), 0) for t in TASK_NAMES],
    np.int32,
)
_DURATION = np.array([30, 20, 15, 30], np.int32)  # approach, descend, close, lift (test_grasp)
_DZ = np.array([0.10, -0.005, -0.005, 0.15], np.float32)
_GRIP = np.array([1.0, 1.0, -1.0, -1.0], np.float32)


class PickState(NamedTuple):
    phase: jax.Array
    count: jax.Array
    target: jax.Array  # [3] the block's position when the task began


def pick_init(env, state, task_id):
    b = jnp.asarray(_BLOCK_OF_TASK)[task_id]
    pos = jax.lax.dynamic_slice(env.scene_obs(state), (6 + 6 * b,), (3,))
    return PickState(jnp.int32(0), jnp.int32(0), pos)


def pick_act(env, state, ps, task_id):
    phase = jnp.minimum(ps.phase, 3)
    goal = ps.target.at[2].add(jnp.asarray(_DZ)[phase])
    move = jnp.clip((goal - state.target_pos) / sim_env.POS_SCALE, -1.0, 1.0)
    action = jnp.concatenate([move, jnp.zeros(3), jnp.asarray(_GRIP)[phase][None]])
    count = ps.count + 1
    advance = (count >= jnp.asarray(_DURATION)[phase]) & (ps.phase < 4)
    return action, PickState(ps.phase + advance, jnp.where(advance, 0, count), ps.target)


def pick_done(ps):
    return ps.phase >= 4


PICK_NAME = "test.pick_up"
PICK_MODULE = types.SimpleNamespace(
    expert_init=pick_init, expert_act=pick_act, expert_done=pick_done
)


def PICK(env):  # noqa: N802  (the stand-in behind the scripted expert's adapter, built per env)
    return expert_policy(env, experts=PICK_MODULE, name=PICK_NAME)


TINY = [
    "image_size=16",
    "batch=4",
    "chunk=16",
    "variants=A,D",
    "max_steps_per_task=90",  # the pick-up lifts by step ~70
    "demos.singles_per_variant=1",
    "demos.chains_per_variant=0",
    "demos.tasks=lift_red_block_table,lift_blue_block_table",
    "video.rollouts=2",
    "video.steps=80",
    "video.clip_len=40",
]


def tiny(*extra):
    return gen.get_data_config("default", TINY + list(extra))


@pytest.fixture(scope="module")
def runner():
    return gen.runner_for(tiny(), PICK)


def _single(rid, task, variant="D", **state):
    layout = {
        "led": 0,
        "lightbulb": 0,
        "slider": "right",
        "drawer": "closed",
        "red_block": "table",
        "blue_block": "table",
        "pink_block": "slider_left",
        "grasped": 0,
    }
    layout.update(state)
    kind = "chain" if isinstance(task, tuple) else "single"
    tasks = task if isinstance(task, tuple) else (task,)
    return gen.Rollout(rid, kind, variant, layout, tasks, 3 + rid)


def _run(cfg, path, runner, **kw):
    said = []
    result = gen.generate_demos(cfg, path, runner=runner, progress=False, say=said.append, **kw)
    return result, said


def _check_instruction(task, text):
    assert text in TRAIN_INSTRUCTIONS[task]
    assert normalise(text) != normalise(EVAL_INSTRUCTION[task])


# ---- planning and config (no simulation) --------------------------------------------------------


def test_plans_are_valid_deterministic_and_seeded():
    cfg = gen.get_data_config(
        "default", ["demos.singles_per_variant=5", "demos.chains_per_variant=3"]
    )
    plan = gen.plan_demos(cfg)
    assert plan == gen.plan_demos(cfg)
    assert [r.rid for r in plan] == list(range(len(plan)))
    singles = [r for r in plan if r.kind == "single"]
    chains = [r for r in plan if r.kind == "chain"]
    assert len(singles) == 20 and len(chains) == 12
    assert {r.variant for r in singles} == {r.variant for r in chains} == set("ABCD")
    for r in singles:
        assert len(sequences.matching_branches(r.state, r.tasks[0])) == 1
    initial = sequences.symbolic_initial_states()
    for r in chains:
        assert r.state in initial and len(r.tasks) == 5
        assert sequences.is_valid_sequence(r.state, r.tasks)
    # The engine starts the chains first (the longest rollouts set the batch's tail), then the
    # singles, each kind longest expected first (ties in plan order).
    started = gen.longest_first(plan)
    assert sorted(started, key=lambda r: r.rid) == sorted(plan, key=lambda r: r.rid)
    assert started[: len(chains)] == sorted(chains, key=lambda r: -expected_steps(r))
    assert started[len(chains) :] == sorted(singles, key=lambda r: -expected_steps(r))
    other = gen.plan_demos(gen.get_data_config("default", ["seed=1", "demos.chains_per_variant=3"]))
    assert [r.tasks for r in other] != [r.tasks for r in plan]
    for r in gen.plan_video(cfg):
        assert sequences.is_valid_sequence(r.state, r.tasks)
    # Tasks that need a grasped block or a stack only occur inside chains.
    assert set(TASK_NAMES) - set(gen.single_task_names()) == {
        "place_in_slider",
        "place_in_drawer",
        "stack_block",
        "unstack_block",
    }


def test_config_overrides_and_hash():
    cfg = gen.get_data_config("default", ["demos.action_noise=0.1", "video.unachieved=generic"])
    assert cfg.demos.action_noise == 0.1 and cfg.video.unachieved == "generic"
    with pytest.raises(ConfigError, match="valid keys"):
        gen.get_data_config("default", ["demos.bogus=1"])
    with pytest.raises(ConfigError, match=r"DemoConfig.tasks: unknown \['not_a_task'\]"):
        gen.get_data_config("default", ["demos.tasks=not_a_task"])
    h = gen.config_hash(cfg, "demos", "p")
    assert (
        gen.config_hash(
            gen.get_data_config(
                "default",
                ["demos.action_noise=0.1", "video.unachieved=generic", "batch=64", "chunk=8"],
            ),
            "demos",
            "p",
        )
        == h
    )  # execution-only fields
    assert gen.config_hash(cfg, "demos", "q") != h
    assert gen.config_hash(gen.get_data_config("default"), "demos", "p") != h
    # Video settings do not change the demonstrations' hash, and vice versa.
    assert (
        gen.config_hash(gen.get_data_config("default", ["demos.action_noise=0.1"]), "demos", "p")
        == h
    )
    assert gen.get_data_config("large").batch > gen.get_data_config("default").batch


def test_cli_parses_keys_and_overrides(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("make_data", REPO / "experiments/make_data.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    args, cfg = mod.parse(["preset=default", "out=/tmp/x", "what=demos", "batch=2"])
    assert args.out == "/tmp/x" and args.what == ("demos",) and cfg.batch == 2
    with pytest.raises(ConfigError, match="what=pictures: expected demos and/or video"):
        mod.parse(["what=pictures"])
    # A dataset that would plan no rollout is refused (exit 2) before any compile or write.
    out = tmp_path / "out"
    assert mod.main([f"out={out}", "what=demos,video", "video.rollouts=0"]) == 2
    assert "video needs video.rollouts >= 1" in capsys.readouterr().err
    empty_demos = ["demos.singles_per_variant=0", "demos.chains_per_variant=0"]
    assert mod.main([f"out={out}", *empty_demos]) == 2
    assert "demos needs demos.singles_per_variant" in capsys.readouterr().err
    assert not out.exists()
    args, cfg = mod.parse(["what=demos", "video.rollouts=0"])  # video not asked for: fine
    assert cfg.video.rollouts == 0
    with pytest.raises(ConfigError, match="video.rollouts"):
        gen.make_data(cfg, "/nonexistent", what=("video",))
    # demos=N: a size, split into singles and chains per variant (the config's variants).
    _, cfg = mod.parse(["preset=large", "demos=20000"])
    assert (cfg.demos.singles_per_variant, cfg.demos.chains_per_variant) == (4000, 250)
    _, cfg = mod.parse(["demos=100", "variants=D"])
    assert (cfg.demos.singles_per_variant, cfg.demos.chains_per_variant) == (80, 5)
    assert mod.main(["demos=0"]) == 2
    assert "demos=0: expected a number of demonstrations >= 1" in capsys.readouterr().err


def test_demo_counts_give_about_the_asked_number_of_demonstrations():
    for n, variants in ((20000, 4), (1000, 3), (7, 1)):
        singles, chains = gen.demo_counts(n, variants)
        expected = variants * (singles + gen.EPISODES_PER_CHAIN * chains)
        assert n <= expected <= n + variants * (1 + gen.EPISODES_PER_CHAIN)
        assert singles * variants >= gen.SINGLES_SHARE * n


# ---- demonstrations -----------------------------------------------------------------------------


def test_demos_open_validate_and_skip_if_exists(runner, tmp_path):
    cfg = tiny()
    path = tmp_path / "demos_tiny"
    result, _ = _run(cfg, path, runner)
    assert not result.skipped and result.num_episodes == 2
    ds = open_dataset(path)
    ds.validate()
    meta = ds.meta
    assert meta["kind"] == "demonstrations"
    assert meta["cameras"] == {"static": [16, 16], "wrist": [16, 16]}
    assert meta["control_rate_hz"] == 30.0
    assert meta["info"]["config_hash"] == gen.config_hash(cfg, "demos", PICK_NAME)
    assert meta["info"]["generation"]["rollouts"] == {"single": 2}
    assert {r["variant"] for r in meta["episodes"]} == {"A", "D"}
    for i in range(len(ds)):
        ep = ds.episode(i)
        t = ep["length"]
        assert ep["frames"]["static"].shape == (t, 16, 16, 3)
        assert ep["frames"]["wrist"].dtype == np.uint8
        assert ep["robot_obs"].shape == (t, 15) and ep["scene_obs"].shape == (t, 24)
        assert ep["actions"].shape == (t, 7) and np.all(np.abs(ep["actions"]) <= 1)
        assert set(np.unique(ep["actions"][:, 6])) <= {-1.0, 1.0}
        assert ep["success"] and ep["task"] in ("lift_red_block_table", "lift_blue_block_table")
        _check_instruction(ep["task"], ep["instruction"])
        block = ("red", "blue", "pink").index(ep["task"].split("_")[1])
        z = ep["scene_obs"][:, 8 + 6 * block]
        assert z[-1] - z[0] > 0.05 and z[-2] - z[0] < 0.06  # ends at the lift oracle's step
    # Same config again: skipped without rolling anything out.
    stamp = (path / "meta.json").stat().st_mtime_ns
    again, said = _run(cfg, path, runner)
    assert again.skipped and again.num_episodes == 2 and "skipped" in said[-1]
    assert (path / "meta.json").stat().st_mtime_ns == stamp
    # Another config at the same path: refused unless overwrite.
    with pytest.raises(ConfigError, match="another config"):
        _run(tiny("demos.action_noise=0.01"), path, runner)


def test_chain_keeps_successful_prefix_one_episode_per_subtask(runner, tmp_path):
    cfg = tiny()
    plan = [
        _single(0, ("lift_red_block_table", "lift_blue_block_table", "open_drawer")),
        _single(1, "open_drawer", variant="A"),
    ]
    result, _ = _run(cfg, tmp_path / "chains", runner, rollouts=plan)
    ds = open_dataset(result.path)
    eps = [ds.episode(i) for i in range(len(ds))]
    assert [e["task"] for e in eps] == ["lift_red_block_table", "lift_blue_block_table"]
    assert [ds.record(i)["source"] for i in range(2)] == [
        "chain:r000000:1of3",
        "chain:r000000:2of3",
    ]
    for e in eps:
        _check_instruction(e["task"], e["instruction"])
    # The success step of subtask 1 is the first step of subtask 2.
    np.testing.assert_array_equal(eps[0]["frames"]["static"][-1], eps[1]["frames"]["static"][0])
    np.testing.assert_array_equal(eps[0]["robot_obs"][-1], eps[1]["robot_obs"][0])
    gen_info = ds.meta["info"]["generation"]
    assert gen_info["attempts"]["open_drawer"] == 2 and "open_drawer" not in gen_info["successes"]
    assert gen_info["chain_prefix"] == {"2": 1}


def test_policy_that_never_succeeds_yields_no_dataset(runner, tmp_path):
    cfg = tiny("demos.tasks=open_drawer", "variants=A", "max_steps_per_task=20")
    path = tmp_path / "none"
    with pytest.raises(gen.GenerationError, match="no successful demonstrations.*open_drawer 0/1"):
        _run(cfg, path, runner)
    assert not path.exists() and not path.with_name("none.partial").exists()
    assert not gen._progress_file(path).exists()


@contextlib.contextmanager
def _crash_at_third_episode(monkeypatch):
    """A kill while the third episode is written (the single of the resume plans below: the
    chain, started first, is written first although it finished last)."""
    real_add = DatasetWriter.add_episode
    calls = []

    def crash_on_third(self, **kw):
        calls.append(kw["source"])
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_add(self, **kw)

    monkeypatch.setattr(DatasetWriter, "add_episode", crash_on_third)
    try:
        yield
    finally:
        monkeypatch.undo()


def test_resume_after_a_crash(runner, tmp_path, monkeypatch):
    cfg = tiny()
    plan = [
        _single(0, ("lift_red_block_table", "lift_blue_block_table")),
        _single(1, "lift_red_block_table", variant="A"),
    ]
    path = tmp_path / "resume"
    with pytest.raises(KeyboardInterrupt):
        with _crash_at_third_episode(monkeypatch):
            _run(cfg, path, runner, rollouts=plan)
    # The single finished first but waited for the chain, started before it: both were
    # written in the chunk the chain ended, which the kill cut before its progress record.
    progress = json.loads(gen._progress_file(path).read_text())
    assert progress["done"] == [] and progress["episodes"] == 0
    assert len(list((path.with_name("resume.partial") / "episodes").iterdir())) == 2
    monkeypatch.setattr(gen, "PROGRESS_LINE_SECONDS", 0.0)  # progress=false: plain lines
    result, said = _run(cfg, path, runner, rollouts=plan)
    assert any("resuming" in s for s in said)
    assert any(s.startswith("resume: 2/2 rollouts, 3 episodes") for s in said), said
    ds = open_dataset(path)
    sources = ["chain:r000000:1of2", "chain:r000000:2of2", "single:r000001"]  # start order
    assert [ds.record(i)["source"] for i in range(len(ds))] == sources
    # An uninterrupted run writes the same episodes in the same order: the same content.
    whole, _ = _run(cfg, tmp_path / "whole", runner, rollouts=plan)
    again = open_dataset(whole.path)
    assert [again.record(i)["source"] for i in range(len(again))] == sources
    assert again.meta["fingerprint"] == ds.meta["fingerprint"]
    assert ds.meta["info"]["generation"]["rollouts"] == {"single": 1, "chain": 1}
    assert not gen._progress_file(path).exists()


def test_codes_written_in_the_same_pass_survive_a_crash_and_match_a_separate_encode(
    runner, tmp_path, monkeypatch
):
    """make_data tokenizer=: the token store is built while the dataset is written, resumed
    with it after a crash (the episodes the dataset drops lose their codes too), and holds
    what tokenizing the finished dataset afterwards gives; training takes it as is. (The pass
    encodes packs of a chunk's live steps, the separate store packed batches of 256 frames:
    the last bits differ, so codes on a quantiser's rounding boundary may flip.)"""
    from gr2jax.tokenizer import store as token_store

    tokenizer = REPO / "checkpoints" / "tokenizer_default"
    cfg = tiny()
    plan = [
        _single(0, ("lift_red_block_table", "lift_blue_block_table")),
        _single(1, "lift_red_block_table", variant="A"),
    ]
    path = tmp_path / "coded"
    with pytest.raises(KeyboardInterrupt):
        with _crash_at_third_episode(monkeypatch):
            _run(cfg, path, runner, rollouts=plan, tokenizer=tokenizer)
    result, said = _run(cfg, path, runner, rollouts=plan, tokenizer=tokenizer)
    store = result.token_store
    assert (
        store is not None
        and store.is_dir()
        and not store.with_name(store.name + ".partial").exists()
    )
    ds = open_dataset(path)
    meta, codes = token_store.load_token_store(store)
    assert meta["episodes"] == len(ds) == 3
    assert meta["lengths"] == [int(n) for n in ds.episode_lengths]
    assert meta["source"] == str(path.resolve()) and set(meta["views"]) == {"static", "wrist"}
    again = token_store.tokenize_dataset(
        str(path), tokenizer, tmp_path / "separate", progress=False
    )
    _, reference = token_store.load_token_store(again)
    for v in ("static", "wrist"):
        assert [c.shape for c in codes[v]] == [(n, 4, 4) for n in ds.episode_lengths]
        for a, b in zip(codes[v], reference[v], strict=True):
            assert a.dtype == b.dtype == np.uint16 and np.mean(a == b) > 0.95
    step = Path(meta["tokenizer"]["checkpoint"])
    assert token_store.ensure_token_store(
        str(path), str(tokenizer), step, ds.episode_lengths
    ) == str(store)
    # A rerun skips the finished dataset and keeps its store.
    rerun, _ = _run(cfg, path, runner, rollouts=plan, tokenizer=tokenizer)
    assert rerun.skipped and rerun.token_store == store


def test_frames_sample_keeps_every_kth_episodes_frames_and_every_frames_codes(
    runner, tmp_path, monkeypatch
):
    """make_data frames=sample tokenizer=: every frame is encoded on the device, but only the
    episodes of every FRAME_SAMPLE_EVERY-th rollout keep their frames on disk (the others'
    never leave the device); training reads the codes."""
    from gr2jax.data.store import DatasetError
    from gr2jax.data.windows import dataset_episodes
    from gr2jax.tokenizer import store as token_store
    from gr2jax.tokenizer.checkpoints import load_tokenizer
    from gr2jax.tokenizer.data import DataError, load_frames

    tokenizer = REPO / "checkpoints" / "tokenizer_default"
    plan = [
        _single(0, ("lift_red_block_table", "lift_blue_block_table")),
        _single(1, "lift_red_block_table", variant="A"),
    ]
    with pytest.raises(ConfigError, match="needs tokenizer="):
        _run(tiny("frames=sample"), tmp_path / "no_tok", runner, rollouts=plan)
    assert not (tmp_path / "no_tok").exists() and not list(tmp_path.iterdir())
    assert gen.config_hash(tiny("frames=sample"), "demos", "x") != gen.config_hash(
        tiny(), "demos", "x"
    )
    monkeypatch.setattr(gen, "FRAME_SAMPLE_EVERY", 2)
    path = tmp_path / "sampled"
    result, _ = _run(tiny("frames=sample"), path, runner, rollouts=plan, tokenizer=tokenizer)
    ds = open_dataset(path)
    assert len(ds) == 3
    rids = [ds.record(i)["seed"] for i in range(3)]  # the rollout each episode came from
    assert sorted(rids) == [0, 0, 1]
    assert [ds.has_frames(i) for i in range(3)] == [r == 0 for r in rids]
    (bare,) = [i for i in range(3) if rids[i] == 1]
    assert not list((path / ds.record(bare)["file"]).glob("frames_*"))
    assert ds.episode(bare)["frames"] is None and ds.episode(bare)["actions"].shape[1] == 7
    meta, codes = token_store.load_token_store(result.token_store)
    assert meta["lengths"] == [int(n) for n in ds.episode_lengths]
    tok = load_tokenizer(tokenizer)
    kept = [i for i in range(3) if rids[i] == 0]
    for i in kept:  # the kept frames are the ones the codes were made from (encoded on the
        # device a control step of every world at a time: a few codes on a rounding boundary
        # differ from encoding the episode alone)
        for v in ("static", "wrist"):
            frames = ds.episode(i)["frames"][v]
            assert codes[v][i].dtype == np.uint16
            assert codes[v][i].shape == (len(frames), *[n // 4 for n in frames.shape[1:3]])
            assert np.mean(codes[v][i] == tok.encode(frames, v)) > 0.95
    views = [{v: codes[v][i] for v in codes} for i in range(len(ds))]
    assert dataset_episodes(ds, views=views)[bare]["views"]["wrist"].shape[0] == len(
        ds.episode(bare)["actions"]
    )
    with pytest.raises(DatasetError, match="written without frames"):
        dataset_episodes(ds)[bare]
    with pytest.raises(DataError, match=f"episode {bare} was written without frames"):
        token_store.tokenize_dataset(str(path), tokenizer, tmp_path / "again", progress=False)
    frames, _ = load_frames(str(path), ["static"], 10_000)  # a tokenizer trains on the sample
    assert len(frames["static"]) == int(sum(ds.episode_lengths[i] for i in kept))


def test_a_damaged_meta_is_named_and_a_torn_progress_file_restarts_the_staging(tmp_path):
    from gr2jax.data.store import DatasetError

    path = tmp_path / "demos"
    path.mkdir()
    (path / "meta.json").write_text('{"kind": "demonstr')  # a hand edit gone wrong
    with pytest.raises(DatasetError, match="unreadable dataset meta.json"):
        gen._open_writer(path, {}, "hash", False, print)
    progress = tmp_path / "progress.json"
    progress.write_text('{"config_hash": "h", "done": [1], "epis')  # torn by a kill
    assert gen._read_progress(progress) is None
    progress.write_text('{"config_hash": "h", "done": [1], "episodes": 1}')
    assert gen._read_progress(progress)["episodes"] == 1


# ---- video --------------------------------------------------------------------------------------


def test_fixed_video_clips_are_captioned_in_hindsight(runner, tmp_path):
    cfg = tiny(
        "video.segment=fixed",
        "video.unachieved=generic",
        "video.perturb_prob=0",
        "video.action_noise=0.05",
    )
    plan = [
        _single(0, ("lift_blue_block_table", "open_drawer"), variant="A"),
        _single(1, ("turn_on_led",), variant="D"),  # the stand-in lifts red instead
    ]
    plan = [r._replace(kind="video") for r in plan]
    said = []
    result = gen.generate_video(
        cfg, tmp_path / "video", runner=runner, rollouts=plan, progress=False, say=said.append
    )
    ds = open_dataset(result.path)
    ds.validate()
    assert ds.meta["kind"] == "video" and ds.meta["stats"] == {}
    assert ds.meta["cameras"] == {"static": [16, 16], "wrist": [16, 16]}
    assert len(ds) == 4  # 2 rollouts x 80 steps / 40
    captions = {}
    for i in range(len(ds)):
        ep, rec = ds.episode(i), ds.record(i)
        assert ep["length"] == 40 and ep["frames"]["static"].shape == (40, 16, 16, 3)
        achieved = rec["source"].rsplit(":", 1)[1].split("+")
        captions[rec["source"]] = ep["caption"]
        if ep["caption"] == gen.GENERIC_CAPTION:
            assert achieved == ["none"]
            continue
        task = next(t for t in achieved if ep["caption"] in TRAIN_INSTRUCTIONS[t])
        _check_instruction(task, ep["caption"])
    # The lifts happen in the second clip of each rollout (steps ~65-70), relative to step 40.
    assert "lift_blue_block_table" in next(s for s in captions if s.startswith("sim:r000000:t40"))
    assert "lift_red_block_table" in next(s for s in captions if s.startswith("sim:r000001:t40"))
    assert ds.meta["info"]["distractors"].startswith("none")
    assert ds.meta["info"]["segment"] == "fixed"


def test_video_is_cut_at_achievements(runner, tmp_path):
    """segment=achievement: one clip per achievement, ending (before its settle steps) exactly
    at the step where the oracle first holds, as a noiseless demonstration of that task ends."""
    settle = 3
    cfg = tiny(
        "video.steps=100",
        "video.perturb_prob=0",
        f"video.settle={settle}",
        "video.min_len=16",
        "video.max_len=60",
    )
    assert cfg.video.segment == "achievement"  # the default
    # The same world and actions as a demonstration: its success step is the achievement.
    demo, _ = _run(cfg, tmp_path / "demo", runner, rollouts=[_single(0, "lift_blue_block_table")])
    lift_step = open_dataset(demo.path).episode_lengths[0] - 1
    plan = [
        _single(0, ("lift_blue_block_table", "open_drawer"))._replace(kind="video"),
        _single(1, ("turn_on_led",), variant="A")._replace(kind="video"),  # lifts red instead
    ]
    results = {}
    for unachieved in ("drop", "generic"):
        c = dataclasses.replace(cfg, video=dataclasses.replace(cfg.video, unachieved=unachieved))
        r = gen.generate_video(
            c, tmp_path / unachieved, runner=runner, rollouts=plan, progress=False, say=print
        )
        results[unachieved] = open_dataset(r.path)
    ds = results["drop"]
    ds.validate()
    assert ds.meta["info"]["segment"] == "achievement"
    sources = [ds.record(i)["source"] for i in range(len(ds))]
    assert len(ds) >= 2
    for i, src in enumerate(sources):
        ep = ds.episode(i)
        _, rid, span, achieved = src.split(":")
        lo, hi = (int(x) for x in span[1:].split("-"))
        assert ep["length"] == hi - lo + 1 and 16 <= ep["length"] <= 60
        assert achieved != "none"  # drop: only achieved clips
        task = next(t for t in achieved.split("+") if ep["caption"] in TRAIN_INSTRUCTIONS[t])
        _check_instruction(task, ep["caption"])
    first = {rid: src for rid, src in ((s.split(":")[1], s) for s in reversed(sources))}
    # Rollout 0 lifts blue (the task it executes) at the demonstration's success step.
    end = lift_step + settle
    assert first["r000000"] == f"sim:r000000:t{end - 59}-{end}:lift_blue_block_table"
    assert "lift_red_block_table" in first["r000001"].split(":")[-1].split("+")
    i0 = sources.index(first["r000000"])
    assert ds.episode(i0)["caption"] in TRAIN_INSTRUCTIONS["lift_blue_block_table"]
    gen_info = ds.meta["info"]["generation"]
    seg = gen_info["segments"]
    assert seg["achievements"] - seg["short"] == len(ds) == gen_info["clips"]["kept"]
    assert gen_info["steps"]["written"] == ds.meta["num_steps"]
    # generic: the same achieved clips, plus the footage around them under the generic caption.
    g = results["generic"]
    g_sources = [g.record(i)["source"] for i in range(len(g))]
    assert [s for s in g_sources if not s.endswith(":none")] == sources
    for i, src in enumerate(g_sources):
        if src.endswith(":none"):
            assert g.episode(i)["caption"] == gen.GENERIC_CAPTION
            assert 16 <= g.episode(i)["length"] <= 60
    assert len(g) > len(ds)


def test_clip_caption_prefers_the_executed_task():
    rng = np.random.default_rng(0)
    for _ in range(20):
        task, text = gen.clip_caption(["open_drawer", "lift_red_block_table"], {"open_drawer"}, rng)
        assert task == "open_drawer"
        _check_instruction(task, text)
    seen = {
        gen.clip_caption(["turn_on_led", "push_red_block_left"], set(), rng)[0] for _ in range(40)
    }
    assert seen == {"turn_on_led", "push_red_block_left"}
    with pytest.raises(ValueError, match="no achieved task"):
        gen.clip_caption([], set(), rng)


def test_video_worlds_are_domain_randomised(runner):
    cfg = tiny()
    plan = [_single(0, "lift_red_block_table")._replace(kind="video"), _single(1, "open_drawer")]
    slots = runner.reset(*gen.reset_inputs(cfg, plan + [None, None]))
    rp = slots.env.render_params
    assert not np.allclose(rp.rgb_gain[0], 1.0) and np.allclose(rp.rgb_gain[1], 1.0)
    assert np.abs(np.asarray(rp.cam_pos_offset[0])).max() > 0
    assert np.all(np.asarray(rp.cam_pos_offset[1]) == 0)
    assert bool(slots.done[2]) and not bool(slots.done[0])  # empty slots start done
