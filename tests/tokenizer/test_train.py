"""The training loop: overfitting, checkpoints, resume, refusal of incompatible checkpoints,
the report, and the token store."""

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from gr2jax import checkpoint
from gr2jax.config import ConfigError, apply_overrides, get_preset
from gr2jax.data.writer import DatasetWriter
from gr2jax.tokenizer import (
    frames_from_dataset,
    load_frames,
    load_token_store,
    load_tokenizer,
    synthetic_frames,
    tokenize_dataset,
    train,
)
from gr2jax.tokenizer.data import DataError
from gr2jax.tokenizer.report import psnr_by_group
from gr2jax.tokenizer.train import init_state, restore_state, sample_batch, train_step

TINY = get_preset("tokenizer_train", "tiny")


def _small_cfg(run_dir, **kw):
    """The tiny preset on 32x32 frames, few steps: a cheap compile shared by the tests below."""
    base = dict(
        run_dir=str(run_dir),
        steps=6,
        warmup_steps=2,
        batch_size=4,
        holdout_frames=4,
        eval_batch=4,
        grid_frames=4,
        log_every=2,
        checkpoint_every=100,
    )
    return dataclasses.replace(TINY, **{**base, **kw})


@pytest.fixture(scope="module")
def frames():
    return {"synthetic": synthetic_frames(16, size=32, seed=3)}


@pytest.fixture(scope="module")
def trained(tmp_path_factory, frames):
    run_dir = tmp_path_factory.mktemp("tok") / "run"
    summary = train(_small_cfg(run_dir), frames, progress=False)
    return run_dir, summary


def test_tiny_tokenizer_overfits_a_handful_of_frames():
    cfg = apply_overrides(TINY, ["steps=150", "batch_size=4", "warmup_steps=5"])
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, views=("v",)))
    # 32x32 -> 4x4 codes: the tiny network on a quarter of the default's pixels (at 64x64 the
    # same test took 4x as long on a 2-core CPU; conv backward passes dominate).
    frames = {"v": synthetic_frames(4, size=32, seed=1)}
    state = init_state(jax.random.PRNGKey(0), cfg)
    losses = []
    for step in range(cfg.steps):
        state, m = train_step(state, sample_batch(frames, step, cfg), cfg)
        losses.append(m["loss"])
    losses = np.asarray(jax.device_get(losses))
    first, last = losses[:3].mean(), losses[-10:].mean()
    assert last < first / 5, f"loss {first:.3f} -> {last:.3f}: fell less than 5x"


@pytest.mark.parametrize(
    "quantizer,adv",
    [
        # FSQ has no state to gather: the VQ case (EMA codebook, discriminator, LeCam) checks
        # everything it does and more (slow: ~22 s of compiles on a 2-core CPU).
        pytest.param("fsq", 0.0, marks=pytest.mark.slow),
        ("vq", 0.1),
    ],
)
def test_data_parallel_step_matches_one_device(quantizer, adv):
    """Two devices on halves of the batch give the one-device step on the whole batch: grads,
    VQ EMA codebook (gathered latents), discriminator and LeCam state, metrics."""
    from gr2jax.parallel import make_mesh
    from gr2jax.tokenizer.train import data_parallel_steps

    cfg = _small_cfg("", adv_weight=adv, adv_start=0, lecam_decay=0.5)
    model = dataclasses.replace(cfg.model, views=("v",), quantizer=quantizer)
    cfg = dataclasses.replace(cfg, model=model)
    frames = {"v": synthetic_frames(8, size=32, seed=5)}
    one = two = init_state(jax.random.PRNGKey(1), cfg)
    dp = data_parallel_steps(cfg, make_mesh(2))[adv > 0]
    two = dp.put_state(two)
    for step in range(2):
        batch = sample_batch(frames, step, cfg)
        one, m1 = train_step(one, batch, cfg, adv > 0)
        two, m2 = dp.step(two, dp.put_batch(batch))
    for (path, a), b in zip(
        jax.tree_util.tree_flatten_with_path(one)[0], jax.tree_util.tree_leaves(two), strict=True
    ):
        np.testing.assert_allclose(
            np.asarray(b), np.asarray(a), rtol=2e-4, atol=2e-5, err_msg=jax.tree_util.keystr(path)
        )
    for k in m1:
        np.testing.assert_allclose(float(m2[k]), float(m1[k]), rtol=2e-4, atol=1e-5, err_msg=k)


def test_data_parallel_refuses_a_batch_that_does_not_split():
    from gr2jax.parallel import make_mesh
    from gr2jax.tokenizer.train import data_parallel_steps

    with pytest.raises(ValueError, match="does not divide by the 2 devices"):
        data_parallel_steps(_small_cfg("", batch_size=3), make_mesh(2))


def test_frames_the_tokenizer_cannot_halve_evenly_are_refused_before_training(tmp_path):
    # e.g. CALVIN's 84x84 wrist camera at downsample 8: the decoder would return 88x88
    frames = {"wrist": synthetic_frames(8, size=36, seed=0)}  # 36 = 4.5 x 8
    with pytest.raises(DataError, match="view 'wrist': frame size 36x36 is not divisible"):
        train(_small_cfg(tmp_path / "run"), frames, progress=False)
    assert not (tmp_path / "run").exists()


def test_runs_that_differ_only_in_bookkeeping_share_the_compiled_steps():
    """The step's static config drops what the step never reads, so a resume or a second run
    with other paths, logging or report settings reuses the compiled step (no recompile)."""
    from gr2jax.parallel import make_mesh
    from gr2jax.tokenizer.train import data_parallel_steps, step_config

    a = _small_cfg("a", eval_every=3, holdout_frames=5, data="x", adv_start=7)
    b = _small_cfg("b", log_every=1, checkpoint_every=9, grid_frames=2)
    assert step_config(a) == step_config(b)
    for changed in (dict(lr=1e-3), dict(steps=7), dict(augment_shift=2), dict(seed=1)):
        assert step_config(_small_cfg("a", **changed)) != step_config(a), changed
    mesh = make_mesh(2)
    assert data_parallel_steps(a, mesh) is data_parallel_steps(b, mesh)
    assert data_parallel_steps(_small_cfg("a", lr=1e-3), mesh) is not data_parallel_steps(a, mesh)


def test_training_writes_checkpoint_config_and_report(trained):
    run_dir, summary = trained
    assert checkpoint.latest_step(run_dir) == 6
    meta = checkpoint.read_meta(checkpoint.step_dir(run_dir, 6))
    assert meta["config"]["model"]["views"] == ["synthetic"]
    assert meta["metadata"]["views"]["synthetic"] == {"image": [32, 32], "codes": [4, 4]}
    report = json.loads((run_dir / "report.json").read_text())
    view = report["views"]["synthetic"]
    assert view["frames"] == 4 and 0 < view["ssim"] <= 1 and view["psnr_db"] > 5
    assert view["train_psnr_db"] > 5  # the same measure on frames it trained on
    assert 0 < view["usage"] <= 1 and view["perplexity"] >= 1
    assert report["throughput"]["frames_per_s"] > 0 and "cpu" in report["throughput"]["device"]
    assert (run_dir / "recon_grid.png").read_bytes()[:4] == b"\x89PNG"
    assert view["psnr_capped_frames"] == 0 and view["psnr_db_median"] > 5  # none exact
    assert "0 of 4 synthetic frames" in (run_dir / "report.md").read_text()
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["step"] for x in lines] == [2, 4, 6]


def test_resume_continues_from_the_saved_step_and_matches_an_uninterrupted_run(
    tmp_path, frames, trained
):
    run_dir, _ = trained
    cfg = _small_cfg(tmp_path / "resumed")
    first = train(cfg, frames, stop_at=3, progress=False, report=False)
    assert first["step"] == 3 and checkpoint.latest_step(cfg.run_dir) == 3
    log = tmp_path / "resumed" / "metrics.jsonl"
    with open(log, "a") as f:  # a run killed after logging step 4 but before saving it
        f.write(json.dumps({"step": 4, "split": "train", "loss": 9.0}) + "\n")
    second = train(cfg, frames, progress=False, report=False)
    assert second["start_step"] == 3 and second["step"] == 6
    logged = [json.loads(x) for x in log.read_text().splitlines()]
    # stop_at logs its last step (3); the orphaned step-4 line is gone, the resumed one kept
    assert [r["step"] for r in logged] == [2, 3, 4, 6]
    assert logged[2]["loss"] != 9.0
    a = load_tokenizer(cfg.run_dir).params
    b = load_tokenizer(run_dir).params
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


# Pausing is covered by test_a_paused_run_reports_when_asked and exact resume by
# test_resume_continues_...; this joins the two (slow: ~30 s of compiles on a 2-core CPU).
@pytest.mark.slow
def test_time_budget_stops_with_a_checkpoint_then_resumes(tmp_path, frames, trained):
    run_dir, _ = trained
    cfg = _small_cfg(tmp_path / "sliced")
    first = train(cfg, frames, max_seconds=0.0, progress=False, report=False)
    assert not first["complete"] and first["paused"] and first["step"] == 1
    assert checkpoint.latest_step(cfg.run_dir) == 1
    second = train(cfg, frames, progress=False, report=False)
    assert second["complete"] and second["start_step"] == 1 and second["step"] == 6
    a, b = load_tokenizer(cfg.run_dir).params, load_tokenizer(run_dir).params
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def test_a_paused_run_reports_when_asked(tmp_path, frames):
    cfg = _small_cfg(tmp_path / "paused")
    quiet = train(cfg, frames, max_seconds=0.0, progress=False)
    assert quiet["paused"] and "report" not in quiet  # by default only a finished run reports
    out = train(cfg, frames, max_seconds=0.0, progress=False, report_on_pause=True)
    assert out["paused"] and out["step"] == 2
    assert (out["report"]["step"], out["report"]["steps_planned"]) == (2, cfg.steps)
    assert "step 2 of 6" in (tmp_path / "paused" / "report.md").read_text()


def test_incompatible_checkpoint_is_refused_naming_the_parameter(trained, frames):
    run_dir, _ = trained
    other = _small_cfg(run_dir)
    other = dataclasses.replace(other, model=dataclasses.replace(other.model, channels=8))
    other = dataclasses.replace(other, model=dataclasses.replace(other.model, views=("synthetic",)))
    with pytest.raises(
        checkpoint.CheckpointError,
        match=r"parameter 'params/shared/decoder/conv_in/b' has shape \(32,\) in the checkpoint "
        r"but \(16,\).*channels: 16 -> 8",
    ):
        restore_state(run_dir, other)
    with pytest.raises(checkpoint.CheckpointError, match="incompatible"):
        train(other, frames, progress=False)  # resuming into other widths is refused too
    levels = dataclasses.replace(
        other, model=dataclasses.replace(other.model, channels=16, fsq_levels=(5, 5, 5, 8))
    )
    with pytest.raises(checkpoint.CheckpointError, match="fsq_levels"):  # same shapes, other codes
        restore_state(run_dir, levels)


def test_loaded_tokenizer_round_trips_and_token_store_matches(trained, frames, tmp_path):
    run_dir, _ = trained
    tok = load_tokenizer(run_dir)
    assert tok.step == 6 and tok.cfg.views == ("synthetic",)
    npz = tmp_path / "frames.npz"
    np.savez(npz, frames=frames["synthetic"][:10])
    loaded = frames_from_dataset(str(npz), max_frames=8, stride=1)
    assert loaded["frames"].shape == (8, 32, 32, 3)
    spread = frames_from_dataset(str(npz), max_frames=8)  # stride 0 -> 2: all ten frames spanned
    np.testing.assert_array_equal(spread["frames"], frames["synthetic"][:10:2])
    out = tokenize_dataset(str(npz), run_dir, tmp_path / "tokens", batch=4, progress=False)
    meta, codes = load_token_store(out)
    assert meta["tokenizer"]["step"] == 6 and meta["tokenizer"]["checkpoint"].endswith(
        "step_00000006"
    )
    assert meta["tokenizer"]["config"]["channels"] == 16
    assert meta["views"] == {"frames": {"image": [32, 32], "codes": [4, 4]}}
    assert codes["frames"][0].dtype == np.uint16 and codes["frames"][0].shape == (10, 4, 4)
    np.testing.assert_array_equal(
        codes["frames"][0], np.asarray(tok.encode(frames["synthetic"][:10]))
    )
    with pytest.raises(FileExistsError):
        tokenize_dataset(str(npz), run_dir, out, progress=False)
    # overwrite=true replaces an old token store only: never the tokenizer run (a mistyped
    # out=), a folder holding the dataset, or a folder that is not a token store.
    assert tokenize_dataset(str(npz), run_dir, out, overwrite=True, progress=False) == out
    for wrong, message in (
        (run_dir, "is or holds checkpoint="),
        (tmp_path, "is or holds data="),
        (npz.parent / "other", "is not a token store"),
    ):
        Path(wrong).mkdir(exist_ok=True)
        with pytest.raises(ConfigError, match=message):
            tokenize_dataset(str(npz), run_dir, wrong, overwrite=True, progress=False)
    assert load_tokenizer(run_dir).step == 6 and npz.is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]
    # A meta.json that is not a token store's is named, not a KeyError.
    (tmp_path / "other" / "meta.json").write_text('{"kind": "video"}')
    with pytest.raises(DataError, match="not a token store's meta.json .missing format"):
        load_token_store(tmp_path / "other")
    (tmp_path / "other" / "meta.json").write_text('{"format": 1, "sour')
    with pytest.raises(DataError, match="not readable JSON"):
        load_token_store(tmp_path / "other")
    # A torn store of ours (its episode files beside a cut meta.json) is still replaceable:
    # the error says "rebuild", and overwrite=true is how.
    (out / "meta.json").write_text('{"format": 1, "sour')
    assert tokenize_dataset(str(npz), run_dir, out, overwrite=True, progress=False) == out
    assert load_token_store(out)[0]["episodes"] == 1


def test_episode_store_source_trains_views_and_tokenizes_per_episode(tmp_path, trained):

    run_dir, _ = trained
    path = tmp_path / "videos"
    cams = {"static": [32, 32], "gripper": [32, 32]}
    with DatasetWriter(path, {"kind": "video", "cameras": cams, "control_rate_hz": 30}) as w:
        for e in range(3):
            f = synthetic_frames(5, size=32, seed=10 + e)
            w.add_episode(frames={"static": f, "gripper": f[::-1].copy()}, caption=f"clip {e}")
    frames = frames_from_dataset(str(path), ("static",), max_frames=12, stride=2)
    assert frames["static"].shape == (9, 32, 32, 3)  # 3 + 3 + 3 of 5 frames each, stride 2
    both = frames_from_dataset(str(path), (), max_frames=7, stride=1)
    assert set(both) == {"static", "gripper"} and len(both["gripper"]) == 7  # episodes 0, 1
    spread, scene = load_frames(str(path), (), max_frames=7)  # stride 0: span all episodes
    assert len(spread["gripper"]) == 6 and scene.tolist() == [0, 0, 1, 1, 2, 2]  # no seeds
    # Trained from the store, the report is measured on a whole scene training never saw.
    cfg = _small_cfg(tmp_path / "from_store", data=str(path), steps=2, holdout_frames=3)
    split = train(cfg, progress=False)["report"]["split"]
    assert split["holdout_scenes"] == [2] and split["scenes"] == 3
    assert (split["train_frames"], split["holdout_frames"]) == (10, 3)
    out = tokenize_dataset(str(path), run_dir, tmp_path / "tok", batch=4, progress=False)
    meta, codes = load_token_store(out)
    assert meta["episodes"] == 3 and meta["lengths"] == [5, 5, 5]
    assert set(codes) == {"static", "gripper"} and codes["gripper"][2].shape == (5, 4, 4)
    # Frames are packed across episodes (calls of 4 here: 5 + 5 + 5 frames in 4 calls), and
    # every episode gets exactly its own frames' codes back.
    tok = load_tokenizer(run_dir)
    for e in range(3):
        f = synthetic_frames(5, size=32, seed=10 + e)
        np.testing.assert_array_equal(codes["static"][e], np.asarray(tok.encode(f)))
        np.testing.assert_array_equal(codes["gripper"][e], np.asarray(tok.encode(f[::-1].copy())))


def test_report_gives_held_out_psnr_per_scene_variant(tmp_path):
    """A corpus of rollouts cycling variants A-D: the held-out scenes sample every variant
    (scenes are numbered variant by variant) and the report breaks the held-out PSNR down by
    variant; the per-variant figures average back to the view's."""
    from gr2jax.tokenizer.metrics import psnr

    path = tmp_path / "videos"
    cams = {"static": [32, 32]}
    with DatasetWriter(path, {"kind": "video", "cameras": cams, "control_rate_hz": 30}) as w:
        for rid in range(8):
            f = synthetic_frames(3, size=32, seed=rid)
            w.add_episode(frames={"static": f}, caption="c", variant="ABCD"[rid % 4], seed=rid)
    cfg = _small_cfg(tmp_path / "run", data=str(path), steps=2, holdout_every=2)
    report = train(cfg, progress=False)["report"]
    static = report["views"]["static"]
    groups = static["psnr_db_by_variant"]
    assert sorted(groups) == ["A", "B", "C", "D"] and all(g["frames"] == 1 for g in groups.values())
    assert np.isclose(np.mean([g["psnr_db"] for g in groups.values()]), static["psnr_db"])
    assert "by scene variant" in (tmp_path / "run" / "report.md").read_text()
    # the breakdown itself, on frames whose PSNR is known
    a = np.zeros((4, 2, 2, 3), np.uint8)
    b = a.copy()
    b[2:] = 10
    by = psnr_by_group(a, b, np.array(["x", "x", "y", "y"]))
    assert by["x"] == {"psnr_db": float(psnr(a[:1], a[:1])[0]), "frames": 2}
    assert np.isclose(by["y"]["psnr_db"], 20 * np.log10(255 / 10))


def test_held_out_figures_are_logged_during_training_and_plotted(tmp_path, frames, monkeypatch):
    """Over two devices (params replicated on the mesh, frames on the host), with augmented
    batches: held-out figures every eval_every steps, the last equal to the report's and
    computed once for both."""
    import importlib

    from gr2jax.parallel import make_mesh
    from gr2jax.tokenizer import report as report_module

    train_module = importlib.import_module("gr2jax.tokenizer.train")  # not the function `train`

    evaluated, evaluate = [], report_module.evaluate  # the frames of every call, by identity

    def counting(params, mcfg, frames_by_view, **kw):
        evaluated.append(id(frames_by_view))
        return evaluate(params, mcfg, frames_by_view, **kw)

    monkeypatch.setattr(train_module, "evaluate", counting)
    monkeypatch.setattr(report_module, "evaluate", counting)

    cfg = _small_cfg(tmp_path / "curve", eval_every=3, augment_shift=2, augment_flip=True)
    report = train(cfg, frames, progress=False, mesh=make_mesh(2))["report"]
    # held out at steps 3 and 6, and the report's train sample: the report at step 6 reuses
    # the step-6 evaluation
    assert len(evaluated) == 3 and evaluated[0] == evaluated[1] != evaluated[2]
    records = [
        json.loads(x) for x in (tmp_path / "curve" / "metrics.jsonl").read_text().splitlines()
    ]
    val = [r for r in records if r["split"] == "val"]
    assert [r["step"] for r in val] == [3, 6]
    assert [r["step"] for r in records if r["split"] == "train"] == [2, 4, 6]
    # the last held-out figures are the report's (same params, same frames)
    assert np.isclose(val[-1]["psnr_synthetic"], report["views"]["synthetic"]["psnr_db"])
    assert 0 < val[-1]["usage_synthetic"] <= 1 and np.isclose(val[-1]["psnr"], report["psnr_db"])
    assert report["curve"] == "psnr_curve.png"
    assert (tmp_path / "curve" / "psnr_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert "psnr_curve.png" in (tmp_path / "curve" / "report.md").read_text()


def test_a_diverged_run_stops_and_keeps_the_last_good_checkpoint(tmp_path, frames, monkeypatch):
    """Parameters gone NaN after step 3 (as an overflowing update leaves them, the loss at that
    step still finite): the step-4 checkpoint is refused and step 2's stays the latest."""
    import importlib

    from gr2jax.train.loop import TrainingDiverged

    train_module = importlib.import_module("gr2jax.tokenizer.train")
    real_steps = train_module.data_parallel_steps  # the path of the tests' two CPU devices

    class Overflowing:
        def __init__(self, dp):
            self.dp = dp

        def __getattr__(self, name):
            return getattr(self.dp, name)

        def step(self, state, batch):
            state, metrics = self.dp.step(state, batch)
            if int(state["step"]) >= 3:
                state = {**state, "params": jax.tree.map(lambda x: x * np.nan, state["params"])}
            return state, metrics

    def overflowing(cfg, mesh=None):
        return {adv: Overflowing(dp) for adv, dp in real_steps(cfg, mesh).items()}

    monkeypatch.setattr(train_module, "data_parallel_steps", overflowing)
    cfg = _small_cfg(tmp_path / "nan", checkpoint_every=2, log_every=100)
    with pytest.raises(TrainingDiverged, match="last good checkpoint: step 2"):
        train(cfg, frames, progress=False)
    assert checkpoint.latest_step(cfg.run_dir) == 2
    good = load_tokenizer(cfg.run_dir).params
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(good))
