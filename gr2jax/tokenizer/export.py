"""Export a trained tokenizer for shipping: parameters only, in bf16, checked on held-out frames.

    python experiments/export_tokenizer.py run=runs/tokenizer_default \
        out=checkpoints/tokenizer_default
    python experiments/export_tokenizer.py out=checkpoints/tokenizer_default stamp=1  # on the CPU

Writes `out/step_XXXXXXXX/` (a checkpoint `load_tokenizer` reads: the parameters alone, no
optimizer state, stored as bfloat16 and widened to float32 on load), `out/export.json` (held-out
PSNR per view with the trained float32 parameters and with the bf16-rounded ones, their
difference, sizes), `out/sample_frames.npz` (a few held-out frames per view, for a test that
decodes them) and copies of the run's report.{json,md} and recon_grid.png. The held-out frames
are the run's own (its data and split rules, as in the report). A bf16 export whose PSNR falls
more than `max_drop_db` below float32 on either view is refused (exit 1): export float32 then.
`stamp=1` re-measures the sample frames' PSNR on this machine and records it in export.json as
`sample_psnr_db_<platform>`, the value tests/tokenizer/test_shipped.py checks.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax import checkpoint
from gr2jax.config import from_dict
from gr2jax.errors import JobFailed
from gr2jax.fileio import atomic_write_text
from gr2jax.locks import exclusive
from gr2jax.tokenizer.config import TokenizerTrainConfig
from gr2jax.tokenizer.data import load_frames, split_holdout
from gr2jax.tokenizer.report import evaluate

COPIED = ("report.json", "report.md", "recon_grid.png")


def rounded(params, dtype: str):
    """The parameters as stored in `dtype` (numpy arrays), and widened back to float32."""
    stored = jax.tree_util.tree_map(lambda x: np.asarray(jnp.asarray(x, dtype)), params)
    return stored, jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), stored)


def held_out_frames(cfg: TokenizerTrainConfig) -> dict[str, np.ndarray]:
    """The run's held-out frames {view: uint8 [N, H, W, 3]}, chosen as training chose them."""
    frames, scene = load_frames(cfg.data, cfg.model.views, cfg.max_frames, stride=cfg.frame_stride)
    frames = {v: frames[v] for v in cfg.model.views}
    _, holdout, _ = split_holdout(frames, cfg.holdout_frames, scene, every=cfg.holdout_every)
    return holdout


def export(run: str | Path, out: str | Path, *, dtype="bfloat16", sample_frames=4, max_drop_db=0.1):
    from gr2jax.tokenizer.checkpoints import restore_state

    step_path = checkpoint.resolve_step_dir(run, "tokenizer checkpoint")
    checkpoint.check_export_target(step_path.parent, out)
    meta = checkpoint.read_meta(step_path)
    cfg = from_dict(TokenizerTrainConfig, meta["config"], where=f"{step_path}/meta.json config")
    state, _ = restore_state(step_path, cfg)
    holdout = held_out_frames(cfg)
    full, _ = evaluate(state["params"], cfg.model, holdout, batch=cfg.eval_batch)
    stored, widened = rounded(state["params"], dtype)
    low, _ = evaluate(widened, cfg.model, holdout, batch=cfg.eval_batch)
    drop = {v: full[v]["psnr_db"] - low[v]["psnr_db"] for v in full}
    n_params = sum(int(np.size(x)) for x in jax.tree_util.tree_leaves(stored))
    out = Path(out)
    report = {
        "source": str(step_path.resolve()),
        "step": int(meta["step"]),
        "dtype": dtype,
        "params": n_params,
        "holdout_frames": {v: len(f) for v, f in holdout.items()},
        "psnr_db_float32": {v: r["psnr_db"] for v, r in full.items()},
        f"psnr_db_{dtype}": {v: r["psnr_db"] for v, r in low.items()},
        "psnr_drop_db": drop,
        "usage": {v: r["usage"] for v, r in low.items()},
        "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
    }
    if max(drop.values()) > max_drop_db:
        raise JobFailed(
            f"{dtype} parameters lose {max(drop.values()):.3f} dB of held-out PSNR (limit "
            f"{max_drop_db}); nothing written: export dtype=float32 instead"
        )
    metadata = dict(meta.get("metadata", {}), export=report)
    with exclusive(out, "export", option="out"):
        path = checkpoint.save(
            out,
            int(meta["step"]),
            {"params": stored},
            config=meta["config"],
            metadata=metadata,
            keep=1,
        )
        report["bytes"] = sum(f.stat().st_size for f in path.iterdir())
        k = sample_frames
        np.savez_compressed(out / "sample_frames.npz", **{v: f[:k] for v, f in holdout.items()})
        for name in COPIED:
            if (step_path.parent / name).is_file():
                shutil.copy2(step_path.parent / name, out / name)
        atomic_write_text(out / "export.json", json.dumps(report, indent=1))
    return report


def sample_psnr(out: str | Path) -> dict[str, float]:
    """Mean PSNR (dB) per view of the export's sample frames, encoded and decoded by the
    exported tokenizer here (on this machine's backend, as a test re-computes it)."""
    from gr2jax.tokenizer import metrics
    from gr2jax.tokenizer.checkpoints import load_tokenizer

    tok = load_tokenizer(out)
    with np.load(Path(out) / "sample_frames.npz") as f:
        frames = {v: f[v] for v in f.files}
    return {
        v: float(np.mean(metrics.psnr(x, np.asarray(tok.decode(tok.encode(x, v), v)))))
        for v, x in frames.items()
    }


def stamp_sample_psnr(out: str | Path) -> dict[str, float]:
    """Record `sample_psnr(out)` in out/export.json as the value a test checks against."""
    out = Path(out)
    report = json.loads((out / "export.json").read_text())
    platform = jax.devices()[0].platform
    report[f"sample_psnr_db_{platform}"] = sample_psnr(out)
    atomic_write_text(out / "export.json", json.dumps(report, indent=1))
    return report[f"sample_psnr_db_{platform}"]
