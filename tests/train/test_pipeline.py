"""The whole job on a tiny synthetic dataset: dataset -> tokenizer -> token store -> pretrain ->
finetune (transfer), with the outputs a user reads; and bad input refused before training."""

import dataclasses
import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from gr2jax import checkpoint
from gr2jax.config import ConfigError, get_preset, register_preset, to_dict
from gr2jax.data.writer import DatasetWriter
from gr2jax.train.pipeline import (
    FinetuneConfig,
    PretrainConfig,
    job_overrides,
    run_finetune,
    run_pretrain,
)


def _write_dataset(path, kind, episodes=4, length=12):
    rng = np.random.default_rng(0)
    template = {
        "kind": kind,
        "control_rate_hz": 30.0,
        "cameras": {"static": [16, 16], "wrist": [16, 16]},
    }
    with DatasetWriter(path, template) as w:
        for e in range(episodes):
            base = rng.integers(0, 255, (1, 16, 16, 3))
            frames = {
                c: np.clip(base + np.arange(length)[:, None, None, None] * 10, 0, 255).astype(
                    np.uint8
                )
                for c in ("static", "wrist")
            }
            if kind == "video":
                w.add_episode(frames=frames, caption=f"caption {e % 2}")
            else:
                w.add_episode(
                    frames=frames,
                    robot_obs=rng.normal(size=(length, 15)).astype(np.float32),
                    scene_obs=rng.normal(size=(length, 24)).astype(np.float32),
                    actions=rng.uniform(-1, 1, (length, 7)).astype(np.float32),
                    instruction=f"open the drawer {e % 2}",
                    task="open_drawer",
                    success=True,
                    variant="ABCD"[e % 4],
                )


def _job_settings(root, **overrides):
    """Four tiny steps on the `pipeline-test` preset, with the tokenizer trained in root/tok."""
    return dict(
        preset="pipeline-test",
        tokenizer=str(root / "tok"),
        tokenizer_preset="tiny",
        tokenizer_steps=4,
        steps=4,
        batch_size=2,
        log_every=2,
        ckpt_every=4,
        val_every=4,
        val_episodes=1,
        num_devices=1,
        warmup_steps=1,
        **overrides,
    )


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    _write_dataset(root / "video", "video")
    _write_dataset(root / "demos", "demonstrations")
    # 16x16 frames through the tiny tokenizer (8x downsampling) give 2x2 codes: shrink the grid.
    register_preset(
        "gr2", "pipeline-test", dataclasses.replace(get_preset("gr2", "tiny"), grid=2, history=3)
    )
    common = _job_settings(root)
    pre = run_pretrain(
        PretrainConfig(data=str(root / "video"), run_dir=str(root / "pre"), **common)
    )
    # seed 1: a fresh fine-tuning initialisation then differs from the pre-training one, so
    # test_finetune_starts_from_the_pretrained_backbone can tell a transfer from none
    fine = run_finetune(
        FinetuneConfig(
            data=str(root / "demos"),
            run_dir=str(root / "fine"),
            init=str(root / "pre"),
            **{**common, "seed": 1},
        )
    )
    return root, pre, fine


def test_pretrain_then_finetune_writes_what_a_user_reads(tiny_runs):
    root, pre, fine = tiny_runs
    for run in ("pre", "fine"):
        d = root / run
        assert checkpoint.latest_step(d) == 4
        summary = json.loads((d / "summary.json").read_text())
        assert summary["steps"] == 4 and np.isfinite(summary["final_train_loss"])
        for name in ("loss_curve.png", "predicted_vs_real.png", "metrics.jsonl", "summary.md"):
            assert (d / name).is_file(), name
    meta = checkpoint.read_meta(checkpoint.step_dir(root / "fine", 4))
    assert meta["metadata"]["stats"]["actions"]["mean"], (
        "normalisation stats travel with the checkpoint"
    )


def test_finetune_starts_from_the_pretrained_backbone(tiny_runs):
    root, _, _ = tiny_runs
    pre, _ = checkpoint.restore(checkpoint.step_dir(root / "pre", 4))
    fine, meta = checkpoint.restore(checkpoint.step_dir(root / "fine", 4))
    # What fine-tuning (seed 1) would have started from without the transfer.
    from gr2jax.config import from_dict
    from gr2jax.model import GR2Config, init_params

    model = from_dict(GR2Config, meta["config"]["model"])
    fresh = init_params(jax.random.key(1), model, finetune=True)["backbone"]
    for a, b, c in zip(
        jax.tree.leaves(pre["params"]["backbone"]),
        jax.tree.leaves(fine["params"]["backbone"]),
        jax.tree.leaves(fresh),
        strict=True,
    ):
        assert a.shape == b.shape == c.shape
        # only weights drawn at random (norm scales, biases and zero-init projections start
        # equal in every run, so a transfer is not visible in them)
        if np.asarray(c).std() > 1e-3:
            moved, apart = np.abs(b - a).max(), np.abs(np.asarray(c) - a).max()
            assert moved < 0.2 * apart, "fine-tuning must start from the pre-trained weights"


def test_a_frozen_backbone_keeps_the_pretrained_weights(tiny_runs, tmp_path):
    root, _, _ = tiny_runs
    pre, _ = checkpoint.restore(checkpoint.step_dir(root / "pre", 4))
    common = _job_settings(root, record=False, freeze_backbone=True)
    run_finetune(
        FinetuneConfig(
            data=str(root / "demos"),
            run_dir=str(tmp_path / "frozen"),
            init=str(root / "pre"),
            **common,
        )
    )
    fine, _ = checkpoint.restore(checkpoint.step_dir(tmp_path / "frozen", 4))
    for a, b in zip(
        jax.tree.leaves(pre["params"]["backbone"]),
        jax.tree.leaves(fine["params"]["backbone"]),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)  # not even weight decay touches a frozen weight
    moved = [
        float(np.abs(a - b).max())
        for a, b in zip(
            jax.tree.leaves(pre["params"]["video_head"]),
            jax.tree.leaves(fine["params"]["video_head"]),
            strict=True,
        )
    ]
    assert max(moved) > 0, "the groups around a frozen backbone still train"


def test_runs_that_differ_only_in_bookkeeping_share_their_step_functions(tiny_runs):
    from gr2jax.train.pipeline import job_steps

    _, pre, _ = tiny_runs
    settings = dict(
        finetune=False, lr=1e-3, warmup_steps=1, steps=4, weight_decay=0.1, frozen=(), seed=0
    )
    first = job_steps(pre["model"], **settings)
    assert job_steps(pre["model"], **settings) is first  # same compiled step in the loop
    assert job_steps(pre["model"], **{**settings, "lr": 2e-3}) is not first


def test_each_tokenizer_checkpoint_has_its_own_token_store(tmp_path):
    from gr2jax.tokenizer.store import token_store_path

    a = token_store_path("data/video", tmp_path / "tok_a" / "step_00000400")
    assert a.parent == Path("data") and a.name.startswith("video_tokens_tok_a_step_00000400_")
    assert a == token_store_path("data/video", tmp_path / "tok_a" / "step_00000400")
    assert a != token_store_path("data/video", tmp_path / "tok_a" / "step_00000800")
    # Two runs of one name in different places: different stores.
    assert a != token_store_path("data/video", tmp_path / "elsewhere" / "tok_a" / "step_00000400")


def test_the_automatic_token_store_is_rebuilt_when_the_dataset_changed(tiny_runs, capsys):
    from gr2jax.data.store import open_dataset
    from gr2jax.tokenizer.store import ensure_token_store, token_store_path
    from gr2jax.train.pipeline import tokenizer_checkpoint

    root, _, _ = tiny_runs
    video = open_dataset(root / "video")
    step = tokenizer_checkpoint(root / "tok")
    store = token_store_path(str(root / "video"), step)
    meta_file = store / "meta.json"
    stamp = meta_file.stat().st_mtime_ns
    lengths = video.episode_lengths
    assert ensure_token_store(str(root / "video"), str(root / "tok"), step, lengths) == str(store)
    assert meta_file.stat().st_mtime_ns == stamp, "a current store is reused, not rebuilt"
    # As if the dataset had been regenerated at the same path with one episode fewer.
    meta = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps(dict(meta, lengths=meta["lengths"][:-1])))
    assert ensure_token_store(str(root / "video"), str(root / "tok"), step, lengths) == str(store)
    assert "changed since its token store" in capsys.readouterr().err
    assert json.loads(meta_file.read_text())["lengths"] == [int(n) for n in lengths]
    # Its meta.json lost (an interrupted copy, a hand "reset"): rebuilt, not refused.
    meta_file.unlink()
    assert ensure_token_store(str(root / "video"), str(root / "tok"), step, lengths) == str(store)
    assert "is not a token store" in capsys.readouterr().err and meta_file.is_file()


def test_a_named_token_store_is_used_only_for_its_tokenizer_and_dataset(tiny_runs, tmp_path):
    import shutil

    from gr2jax.data.store import open_dataset
    from gr2jax.tokenizer.store import token_store_path
    from gr2jax.train.pipeline import check_token_store, tokenizer_checkpoint

    root, _, _ = tiny_runs
    video, demos = open_dataset(root / "video"), open_dataset(root / "demos")
    step = tokenizer_checkpoint(root / "tok")
    built = token_store_path(str(root / "video"), step)
    store = tmp_path / "store"
    shutil.copytree(built, store)  # as experiments/tokenize_dataset.py out=... would leave it
    assert check_token_store(str(store), video, step) == str(store)
    common = _job_settings(root, data=str(root / "video"), record=False)
    done = run_pretrain(
        PretrainConfig(run_dir=str(tmp_path / "run"), token_store=str(store), **common)
    )
    assert done["complete"]
    from gr2jax.tokenizer.data import DataError

    with pytest.raises(DataError, match="is not a token store .*meta.json is missing"):
        check_token_store(str(tmp_path / "nothing"), video, step)
    with pytest.raises(DataError, match="not a token store's meta.json"):
        check_token_store(str(root / "video"), video, step)  # the dataset itself
    with pytest.raises(ConfigError, match="was built from .*video, this job's data is .*demos"):
        check_token_store(str(store), demos, step)
    meta = json.loads((store / "meta.json").read_text())
    (store / "meta.json").write_text(json.dumps(dict(meta, lengths=meta["lengths"][:-1])))
    with pytest.raises(ConfigError, match="the dataset changed since the store was built"):
        check_token_store(str(store), video, step)
    meta["tokenizer"]["checkpoint"] = str(tmp_path / "another_tokenizer" / "step_00000004")
    (store / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match="holds the codes of tokenizer .*another_tokenizer"):
        check_token_store(str(store), video, step)


def test_bad_input_is_refused_before_training(tiny_runs, tmp_path):
    root, _, _ = tiny_runs
    with pytest.raises(ConfigError, match="unknown gr2 preset 'M'"):
        run_pretrain(PretrainConfig(preset="M", data=str(root / "video")))
    with pytest.raises(FileNotFoundError, match="no meta.json"):
        run_pretrain(PretrainConfig(data=str(tmp_path / "nothing"), run_dir=str(tmp_path / "r")))
    with pytest.raises(ValueError, match="does not divide"):
        run_pretrain(PretrainConfig(batch_size=3, num_devices=2, data=str(root / "video")))
    # init= must name a GR-2 pre-training checkpoint: a missing path, or a tokenizer run, is
    # refused from its metadata before anything is built or restored.
    demos = str(root / "demos")
    with pytest.raises(
        checkpoint.CheckpointError, match="pre-training checkpoint path .* not exist"
    ):
        run_finetune(
            FinetuneConfig(
                data=demos,
                run_dir=str(tmp_path / "ft"),
                init=str(tmp_path / "none"),
                **_job_settings(root),
            )
        )
    with pytest.raises(ConfigError, match="is not a GR-2 checkpoint .*a tokenizer run"):
        run_finetune(
            FinetuneConfig(
                data=demos,
                run_dir=str(tmp_path / "ft"),
                init=str(root / "tok"),
                **_job_settings(root),
            )
        )
    # Resuming a run on another dataset (the default run_dir, a new data=) is refused before
    # a token store is built for it.
    with pytest.raises(ConfigError, match="was trained on dataset .*video; data=.*demos holds"):
        run_pretrain(PretrainConfig(data=demos, run_dir=str(root / "pre"), **_job_settings(root)))
    # Fine-tuning needs states and actions: a video corpus is refused before any token store.
    with pytest.raises(ConfigError, match="is a video dataset; fine-tuning needs demonstrations"):
        run_finetune(
            FinetuneConfig(
                data=str(root / "video"), run_dir=str(tmp_path / "ft"), **_job_settings(root)
            )
        )
    assert not (tmp_path / "ft").exists()


def test_max_seconds_pauses_pretraining_and_the_same_command_finishes(tiny_runs, tmp_path):
    root, _, _ = tiny_runs
    common = _job_settings(
        root, data=str(root / "video"), run_dir=str(tmp_path / "sliced"), record=False
    )
    paused = run_pretrain(PretrainConfig(max_seconds=1e-9, **common))
    assert not paused["complete"] and paused["step"] == 1
    assert checkpoint.latest_step(tmp_path / "sliced") == 1
    done = run_pretrain(PretrainConfig(**common))
    assert done["complete"] and checkpoint.latest_step(tmp_path / "sliced") == 4
    with pytest.raises(ConfigError, match="max_seconds must be >= 0"):
        PretrainConfig(max_seconds=-1)


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"steps": 0}, "steps must be >= 1, got 0"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
        ({"log_every": 0}, "log_every must be >= 1"),
        ({"delta_t": 0}, "delta_t must be >= 1"),
        ({"val_episodes": -1}, "val_episodes must be >= 0"),
        ({"lr": 0.0}, "lr must be > 0"),
        ({"warmup_steps": -1}, "warmup_steps must be >= 0"),
        ({"scan_unroll": -2}, "scan_unroll must be >= 0"),
        ({"dtype": "fp8"}, "TransformerConfig.dtype: 'fp8' is not valid; expected one of"),
        ({"model.backbone.dtype": "fp8"}, "TransformerConfig.dtype: 'fp8' is not valid"),
        ({"attention": "flash"}, "expected one of 'xla', 'cudnn'"),
        ({"model.backbone.depht": 3}, "unknown config key 'backbone.depht'"),
        ({"grid": -1}, "GR2Config.grid must be positive"),
        ({"attention": "cudnn"}, "attention=cudnn needs dtype=bfloat16"),
        ({"attention": "cudnn", "dtype": "float32"}, "no float32 kernel"),
        ({"backend": "pjit"}, "expected one of 'shard_map', 'pmap'"),
    ],
)
def test_invalid_job_values_are_refused_before_any_work(overrides, message):
    """Each of these used to pass the config and fail later (a ZeroDivisionError, a KeyError
    in the model, an optimizer ValueError after the token store was built), or, for
    val_episodes=-1, train on a silently different split."""
    argv = [f"{k}={v}" for k, v in overrides.items()]
    for config in (PretrainConfig(), FinetuneConfig()):
        with pytest.raises(ConfigError, match=message.replace("PretrainConfig.", "")):
            job_overrides(config, argv)


def test_a_changed_delta_t_is_noticed_not_refused():
    from gr2jax.train.pipeline import delta_t_notice

    cfg = FinetuneConfig(init="runs/pre", delta_t=1)
    notice = delta_t_notice({"delta_t": 3}, cfg)
    assert "pre-trained to predict the frame delta_t=3" in notice and "pass delta_t=3" in notice
    assert delta_t_notice({"delta_t": 1}, cfg) is None
    assert delta_t_notice({}, cfg) is None  # a checkpoint that does not record it


def test_finetune_variants_and_fraction_select_episodes(tiny_runs, tmp_path):
    from gr2jax.data.store import open_dataset
    from gr2jax.train.pipeline import _samplers

    root, _, fine = tiny_runs
    ds = open_dataset(root / "demos")
    model_cfg = fine["model"]
    codes = {v: [np.zeros((12, 2, 2), np.int32)] * len(ds) for v in model_cfg.views}
    base = FinetuneConfig(val_episodes=1, batch_size=2)
    # 4 episodes of variants A, B, C, D: "ABC" trains on two of A, B, C, validates on the
    # third, never sees D.
    _, _, n_train = _samplers(ds, codes, model_cfg, dataclasses.replace(base, variants="ABC"))
    assert n_train == 2
    _, _, n_all = _samplers(ds, codes, model_cfg, base)
    assert n_all == 3
    _, _, n_frac = _samplers(ds, codes, model_cfg, base, data_fraction=0.34)
    assert n_frac == 1
    only_d = dataclasses.replace(base, variants="D", val_episodes=0)
    _, _, n_d = _samplers(ds, codes, model_cfg, only_d)
    assert n_d == 1  # a single episode trains (and stands in for validation)
    with pytest.raises(ConfigError, match="val_episodes=1, but .* has 1 episodes of variants D"):
        _samplers(ds, codes, model_cfg, dataclasses.replace(base, variants="D"))
    with pytest.raises(ConfigError, match="letters A-D"):
        FinetuneConfig(variants="ABX")
    with pytest.raises(ConfigError, match="data_fraction"):
        FinetuneConfig(data_fraction=0.0)


def test_a_data_fraction_is_a_seeded_random_subset_recorded_by_its_hash(tmp_path):
    from gr2jax.train.pipeline import split_episodes, subset_record
    from gr2jax.train.provenance import check_same_subset

    class Dataset:
        path = "fake"

        def __len__(self):
            return 100

        def record(self, i):
            return {"variant": "ABCD"[i % 4]}

    cfg = FinetuneConfig(val_episodes=10)
    train, val = split_episodes(Dataset(), cfg, 1.0)
    assert len(train) == 90 and len(val) == 10 and sorted(train + val) == list(range(100))
    assert val == sorted(val) and val != list(range(90, 100))  # drawn, not the last written
    for other in (dataclasses.replace(cfg, seed=3), dataclasses.replace(cfg, subset_seed=2)):
        assert split_episodes(Dataset(), other, 0.5)[1] == val  # one held-out set for all arms
    a, _ = split_episodes(Dataset(), cfg, 0.1)
    b, _ = split_episodes(Dataset(), dataclasses.replace(cfg, subset_seed=1), 0.1)
    assert len(a) == len(b) == 9 and a == sorted(a) and set(a) <= set(train)
    assert a != b and a != list(range(9))  # drawn, not the earliest-written episodes
    assert split_episodes(Dataset(), cfg, 0.1)[0] == a  # the same seed draws the same subset
    abc, _ = split_episodes(Dataset(), dataclasses.replace(cfg, variants="ABC"), 0.5)
    assert all(i % 4 != 3 for i in abc)  # a fraction of the chosen variants' episodes only
    ra, rb = subset_record(a, 0.1, 0), subset_record(b, 0.1, 1)
    assert ra["sha256"] != rb["sha256"] and ra["episodes"] == 9
    checkpoint.save(tmp_path / "run", 3, {"w": np.zeros(1)}, metadata={"train_subset": ra})
    check_same_subset(tmp_path / "run", ra)
    check_same_subset(tmp_path / "fresh", rb)  # nothing saved yet
    with pytest.raises(ConfigError, match=r"another set of episodes .* now 9 at data_fraction="):
        check_same_subset(tmp_path / "run", rb)


def test_pretrained_compatibility_ignores_execution_settings_only():
    """Fine-tuning may compute the pre-trained weights another way (remat, unroll, dtype), and
    a checkpoint saved before a field existed still loads; another shape is refused."""
    from gr2jax.train.pipeline import check_pretrained_compatible

    cfg = get_preset("gr2", "tiny")
    saved = to_dict(cfg)
    saved["backbone"] = {k: v for k, v in saved["backbone"].items() if k != "scan_unroll"}
    fast = dataclasses.replace(
        cfg, backbone=dataclasses.replace(cfg.backbone, remat="dots", scan_unroll=2)
    )
    check_pretrained_compatible(saved, fast, "runs/pre")
    deeper = dataclasses.replace(cfg, backbone=dataclasses.replace(cfg.backbone, depth=5))
    with pytest.raises(ConfigError, match="runs/pre was pre-trained with backbone="):
        check_pretrained_compatible(saved, deeper, "runs/pre")
    # Saved before per-view code tables existed: shared tables, which a per-view model lacks.
    saved.pop("per_view_codes")
    check_pretrained_compatible(saved, fast, "runs/pre")
    with pytest.raises(ConfigError, match="per_view_codes=False"):
        check_pretrained_compatible(
            saved, dataclasses.replace(cfg, per_view_codes=True), "runs/pre"
        )
    # Saved before code blocks existed: one code per token.
    saved.pop("code_patch")
    check_pretrained_compatible(saved, fast, "runs/pre")
    with pytest.raises(ConfigError, match="code_patch=1, this .* code_patch=2; pass code_patch=1"):
        check_pretrained_compatible(saved, dataclasses.replace(cfg, code_patch=2), "runs/pre")


def test_the_model_takes_views_codebook_and_code_tables_from_the_token_store():
    from gr2jax.train.pipeline import auto_code_patch, grid_notice, model_config

    def store(shared, views=("wrist", "static", "top")):
        tokenizer = {"codebook_size": 512, "config": {"shared_views": shared}}
        return {"views": {v: {"codes": [8, 8]} for v in views}, "tokenizer": tokenizer}

    job = PretrainConfig(preset="tiny")
    shared = model_config(job, store(True), 8)
    assert shared.views == ("static", "wrist") and shared.codebook_size == 512
    assert not shared.per_view_codes
    assert model_config(job, store(False), 8).per_view_codes  # per-view tokenizers
    assert model_config(job, store(True, views=("top",)), 8).views == ("top",)
    assert (shared.grid, shared.code_patch) == (8, 1) and grid_notice(job, shared) is None
    # A 16x16 store (a 4x-downsampling tokenizer): by default 2x2 codes per image token, the
    # tokens of the 8x8 preset, with a note saying so and how to change it.
    auto = model_config(job, store(True), 16)
    assert (auto.grid, auto.code_patch, auto.tokens_per_view) == (16, 2, 64)
    assert "2x2 codes per image token (chosen by code_patch=0), 64 image tokens" in grid_notice(
        job, auto
    )
    assert model_config(PretrainConfig(preset="tiny", model=("grid=16",)), store(True), 16) == auto
    per_code = PretrainConfig(preset="tiny", code_patch=1)
    assert model_config(per_code, store(True), 16).tokens_per_view == 256  # a token per code
    assert "(as asked), 256 image tokens" in grid_notice(
        per_code, model_config(per_code, store(True), 16)
    )
    # A resumed run or a fine-tune keeps its saved model's block, also one saved before code
    # blocks existed.
    pre = to_dict(model_config(per_code, store(True), 16))
    assert model_config(job, store(True), 16, saved_model=pre).code_patch == 1
    assert model_config(job, store(True), 16, saved_model={"grid": 16}).code_patch == 1
    assert model_config(job, store(True), 8, saved_model=pre).code_patch == 1  # other grid
    assert auto_code_patch(12, 8) == 1 and auto_code_patch(32, 8) == 4
    with pytest.raises(ConfigError, match="16x16 codes per view, this run asks for grid=8"):
        model_config(PretrainConfig(preset="tiny", model=("grid=8",)), store(True), 16)
    with pytest.raises(ConfigError, match="code_patch=3 does not divide the token store's 16x16"):
        model_config(PretrainConfig(preset="tiny", code_patch=3), store(True), 16)
    with pytest.raises(ConfigError, match="code_patch must be >= 0"):
        PretrainConfig(code_patch=-1)


def test_a_resumed_run_reads_its_saved_model_config(tmp_path):
    from gr2jax.train.pipeline import saved_run_model

    assert saved_run_model(tmp_path / "fresh") is None
    model = {"grid": 16, "code_patch": 1}
    checkpoint.save(tmp_path / "run", 5, {"w": np.zeros(2)}, config={"model": model})
    assert saved_run_model(tmp_path / "run") == model


def test_a_run_resumed_with_another_batch_size_lr_or_seed_is_refused_unless_allowed(
    tmp_path, capsys
):
    from gr2jax.train.provenance import check_same_schedule

    job = {"batch_size": 8, "lr": 1e-3, "seed": 0, "max_seconds": 60.0}
    check_same_schedule(tmp_path / "fresh", job)  # nothing saved yet: nothing to compare
    checkpoint.save(tmp_path / "run", 5, {"w": np.zeros(2)}, config={"job": job})
    check_same_schedule(tmp_path / "run", dict(job, max_seconds=600.0))  # a new time box is fine
    changed = dict(job, batch_size=16, lr=2e-3)
    with pytest.raises(ConfigError, match=r"batch_size 8 -> 16, lr 0.001 -> 0.002\).*allow_config"):
        check_same_schedule(tmp_path / "run", changed)
    with pytest.raises(ConfigError, match="seed 0 -> 1"):
        check_same_schedule(tmp_path / "run", dict(job, seed=1))
    check_same_schedule(tmp_path / "run", changed, allow_change=True)
    assert "resumes with batch_size 8 -> 16" in capsys.readouterr().err
    # A checkpoint that saved no job config (a pre-training export, an old run): not checked.
    checkpoint.save(tmp_path / "bare", 1, {"w": np.zeros(2)}, config={"model": {}})
    check_same_schedule(tmp_path / "bare", changed)
    assert FinetuneConfig(allow_config_change=True).allow_config_change


def _tokenizer_copy(root, dest, *, perturb: bool):
    """A copy of the fixture's tokenizer run; with `perturb`, one weight changed (another
    tokenizer, whose codes mean other pictures)."""
    import shutil

    from safetensors.numpy import load_file, save_file

    shutil.copytree(root / "tok", dest)
    if perturb:
        path = checkpoint.step_dir(dest, checkpoint.latest_step(dest)) / checkpoint.ARRAYS
        tensors = load_file(path)
        name = sorted(k for k in tensors if "params" in k)[0]
        tensors[name] = tensors[name] + 1.0
        save_file(tensors, path)
        meta = json.loads((path.parent / checkpoint.META).read_text())  # a real other
        meta["arrays_sha256"] = checkpoint.file_digests(path.parent)  # tokenizer, not a damaged one
        (path.parent / checkpoint.META).write_text(json.dumps(meta))
    return dest


def test_a_model_keeps_the_tokenizer_its_codes_came_from(tiny_runs, tmp_path, capsys):
    from gr2jax.train.pipeline import check_same_tokenizer, tokenizer_checkpoint

    root, _, _ = tiny_runs
    copy = tokenizer_checkpoint(_tokenizer_copy(root, tmp_path / "copy", perturb=False))
    other = tokenizer_checkpoint(_tokenizer_copy(root, tmp_path / "other", perturb=True))
    # The same tokenizer, or a byte-equal copy of it elsewhere, is accepted ...
    check_same_tokenizer(root / "pre", tokenizer_checkpoint(root / "tok"), "init")
    check_same_tokenizer(root / "pre", copy, "init")
    check_same_tokenizer(checkpoint.step_dir(root / "fine", 4), copy, "run_dir")
    check_same_tokenizer(tmp_path / "no_run_yet", other, "run_dir")  # nothing to resume
    # ... another one is refused, naming the tokenizer the checkpoint was trained with.
    with pytest.raises(ConfigError, match="trained on the codes of tokenizer .*another run_dir"):
        check_same_tokenizer(root / "pre", other, "run_dir")
    # A recorded tokenizer that no longer exists (rotated away, moved) is compared by the
    # weights hash the run recorded: a copy of it is accepted, another tokenizer refused ...
    saved = checkpoint.resolve_step_dir(root / "pre")
    digest = checkpoint.read_meta(saved)["metadata"]["tokenizer_sha256"]
    assert digest == checkpoint.arrays_digest(tokenizer_checkpoint(root / "tok"))
    gone = {"tokenizer": "/gone", "tokenizer_sha256": digest}
    checkpoint.save(tmp_path / "rotated", 1, {"w": np.zeros(2)}, metadata=gone)
    check_same_tokenizer(tmp_path / "rotated", copy, "run_dir")
    with pytest.raises(ConfigError, match=r"tokenizer /gone \(gone; weights sha256 "):
        check_same_tokenizer(tmp_path / "rotated", other, "run_dir")
    # ... and a checkpoint from before the hash was recorded is trusted, with a warning.
    checkpoint.save(tmp_path / "moved", 1, {"w": np.zeros(2)}, metadata={"tokenizer": "/gone"})
    check_same_tokenizer(tmp_path / "moved", other, "run_dir")
    assert "no longer exists" in capsys.readouterr().err
    # Evaluation: tokenizer= may name a copy (a moved run), not another tokenizer.
    from gr2jax.eval.policies import load_gr2

    info = load_gr2(root / "fine")[2]
    assert info["tokenizer"] == str(tokenizer_checkpoint(root / "tok"))
    assert info["delta_t"] == FinetuneConfig().delta_t  # the recording's imagined-frame offset
    assert load_gr2(root / "fine", tokenizer=tmp_path / "copy")[2]["tokenizer"] == str(copy)
    with pytest.raises(checkpoint.CheckpointError, match="trained on the codes of tokenizer"):
        load_gr2(root / "fine", tokenizer=tmp_path / "other")
    with pytest.raises(checkpoint.CheckpointError, match="is a video pre-training run"):
        load_gr2(root / "pre")  # no action head trained, no statistics
    # End to end: resuming pre-training and fine-tuning from it with the other tokenizer are
    # both refused before the dataset's token store is rebuilt for it.
    from gr2jax.tokenizer.store import token_store_path

    store = token_store_path(str(root / "video"), tokenizer_checkpoint(root / "tok"))
    assert (store / "meta.json").is_file()
    store_meta = (store / "meta.json").read_text()
    common = {**_job_settings(root), "tokenizer": str(tmp_path / "other")}
    with pytest.raises(ConfigError, match="run_dir=.*trained on the codes"):
        run_pretrain(PretrainConfig(data=str(root / "video"), run_dir=str(root / "pre"), **common))
    assert (store / "meta.json").read_text() == store_meta
    assert not token_store_path(str(root / "video"), other).exists()
    with pytest.raises(ConfigError, match="init=.*trained on the codes.*init= another run"):
        run_finetune(
            FinetuneConfig(
                data=str(root / "demos"),
                run_dir=str(tmp_path / "fine"),
                init=str(root / "pre"),
                **common,
            )
        )
    # A tokenizer dir with no checkpoint would train a new tokenizer: refused before training
    # one (that would take minutes), and the empty dir is left empty.
    empty = tmp_path / "empty_tokenizer"
    with pytest.raises(ConfigError, match="holds no checkpoint, so it would train a new"):
        run_pretrain(
            PretrainConfig(
                data=str(root / "video"),
                run_dir=str(root / "pre"),
                **{**common, "tokenizer": str(empty)},
            )
        )
    assert checkpoint.latest_step(empty) is None


def test_training_stats_upgrade_old_dataset_and_keep_a_resumed_runs_own(tmp_path, capsys):
    from gr2jax.data.store import open_dataset
    from gr2jax.train.pipeline import training_stats

    data = tmp_path / "demos"
    _write_dataset(data, "demonstrations")
    fresh = open_dataset(data).meta["stats"]
    meta_file = data / "meta.json"
    meta = json.loads(meta_file.read_text())
    meta["stats"]["robot_obs"].pop("wrapped")  # as written before the wrapped angles
    meta["stats"]["robot_obs"]["std"][3] = 3.0
    meta_file.write_text(json.dumps(meta))

    run = tmp_path / "run"
    stats = training_stats(open_dataset(data), run)  # a new run: upgraded, with a note
    assert stats["robot_obs"]["wrapped"] == [3, 4, 5]
    assert stats["robot_obs"]["std"][3] == pytest.approx(fresh["robot_obs"]["std"][3])
    assert "predate the wrapped euler angles" in capsys.readouterr().err

    # A run that resumes keeps the stats it was trained with, whatever the dataset says now.
    own = {**fresh, "robot_obs": {**fresh["robot_obs"], "mean": [9.0] * 15}}
    checkpoint.save(
        run, 5, {"w": np.zeros(2, np.float32)}, metadata={"stats": own, "dataset": str(data)}
    )
    assert training_stats(open_dataset(data), run) == own
    assert capsys.readouterr().err == ""
    checkpoint.save(  # trained on another dataset: the same stats, and a note saying so
        run, 6, {"w": np.zeros(2, np.float32)}, metadata={"stats": own, "dataset": "elsewhere"}
    )
    assert training_stats(open_dataset(data), run) == own
    assert "was trained on elsewhere" in capsys.readouterr().err


def test_a_bf16_export_loads_for_evaluation_and_finds_its_tokenizer_by_content(
    tiny_runs, tmp_path, monkeypatch, script
):
    """gr2jax.model.export (its program: experiments/export_policy.py): the parameters alone
    in bf16 (no optimizer state), widened to float32 by load_gr2; trained elsewhere (its
    tokenizer path gone here), the export finds a shipped tokenizer with the same arrays by
    their sha256."""
    import ml_dtypes

    from gr2jax.eval.policies import load_gr2
    from gr2jax.model import export
    from gr2jax.train.pipeline import tokenizer_checkpoint

    root, _, _ = tiny_runs
    step = export.export_params(root / "fine", tmp_path / "policy")
    state, meta = checkpoint.restore(step)
    assert list(state) == ["params"] and meta["metadata"]["exported"]["dtype"] == "bfloat16"
    assert all(x.dtype == ml_dtypes.bfloat16 for x in jax.tree.leaves(state["params"]))
    full = checkpoint.restore(root / "fine")[0]["params"]
    _, params, _ = load_gr2(step)
    for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(params["model"]), strict=True):
        assert b.dtype == np.float32
        np.testing.assert_array_equal(
            np.asarray(a).astype(ml_dtypes.bfloat16).astype(np.float32), b
        )
    # The recorded tokenizer path does not exist here; a shipped copy of it does.
    tok = tokenizer_checkpoint(root / "tok")
    shipped = tmp_path / "shipped"
    shutil.copytree(tok, shipped / "tokenizer_x" / tok.name)
    monkeypatch.setattr(checkpoint, "SHIPPED_DIR", shipped)
    meta_file = step / "meta.json"
    m = json.loads(meta_file.read_text())
    m["metadata"]["tokenizer"] = "/elsewhere/tokenizer/step_00000004"
    meta_file.write_text(json.dumps(m))
    assert load_gr2(step)[2]["tokenizer"] == str((shipped / "tokenizer_x" / tok.name).resolve())
    cli = script("experiments/export_policy.py")
    assert cli.main(["run=/nowhere", f"out={tmp_path / 'x'}"]) == 2
    assert cli.main([f"run={root / 'fine'}", f"out={tmp_path / 'x'}", "dtype=int8"]) == 2


def test_model_overrides_reach_the_preset_and_the_old_flat_keys_are_aliases(capsys):
    """`model.<key>=` overrides any GR2Config field of the preset (no placeholder fields on
    the job); dtype=, attention=, remat=, scan_unroll=, grid=, gripper_weight= and
    state_in_action_head= are aliases, their old "the preset's" values changing nothing."""
    from gr2jax.train.pipeline import job_main

    cfg = job_overrides(
        FinetuneConfig(),
        ["model.backbone.depth=6", "dtype=bfloat16", "gripper_weight=1", "steps=7"],
    )
    assert cfg.steps == 7 and cfg.model == (
        "backbone.depth=6",
        "backbone.dtype=bfloat16",
        "gripper_weight=1",
    )
    model = cfg.model_preset()
    assert (model.backbone.depth, model.backbone.dtype, model.gripper_weight) == (
        6,
        "bfloat16",
        1.0,
    )
    tiny = get_preset("gr2", "tiny")
    keep = ["dtype=", "attention=", "remat=", "scan_unroll=-1", "grid=0", "gripper_weight=-1"]
    assert job_overrides(FinetuneConfig(), keep).model == ()
    assert job_overrides(FinetuneConfig(), keep).model_preset() == tiny
    assert job_overrides(PretrainConfig(), ["grid=16"]).model_overridden("grid")
    assert not PretrainConfig().model_overridden("grid")
    assert job_main("finetune", "fine-tuning", FinetuneConfig(), None, ["-h"]) == 0
    help_text = capsys.readouterr().out
    assert "model=[]  (tuple[str, ...])" in help_text
    assert "model.backbone.depth=4  (int)" in help_text and "model.gripper_weight=" in help_text
