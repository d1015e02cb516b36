"""The post-training report: held-out PSNR / SSIM, codebook usage, encode throughput, PNG grid.

Files written to the run dir (each atomically): report.json, report.md, recon_grid.png.
Reconstructions are what a consumer of the tokens gets: encode -> uint16 codes -> decode -> uint8.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax.config import to_dict
from gr2jax.fileio import atomic_write_text
from gr2jax.tokenizer import metrics
from gr2jax.tokenizer.config import TokenizerConfig, TokenizerTrainConfig
from gr2jax.tokenizer.image_io import comparison_grid, stack_vertically, write_png
from gr2jax.tokenizer.model import decode, encode

# Issue 5's targets on held-out simulated frames at the default resolution.
TARGET_PSNR_DB = 30.0
TARGET_USAGE = 0.9


def _batches(n: int, batch: int):
    for lo in range(0, n, batch):
        yield lo, min(lo + batch, n)


def _padded(x: np.ndarray, batch: int) -> np.ndarray:
    """Pad the leading axis up to `batch` (repeat the last item) so every call has one shape."""
    if len(x) == batch:
        return x
    return np.concatenate([x, np.repeat(x[-1:], batch - len(x), axis=0)])


def _call_size(n: int, batch: int) -> int:
    """The padded size of a chunk of n <= batch items: the next power of two, at most batch. A
    few shapes (compilations) in all, and a short episode is not padded to a whole batch (12
    frames in a batch of 256 was 95% padding)."""
    return min(batch, 1 << max(0, n - 1).bit_length())


def encode_frames(params, frames: np.ndarray, cfg: TokenizerConfig, view, batch: int) -> np.ndarray:
    """uint8 [N, H, W, 3] -> uint16 [N, h, w], in batches of at most `batch` frames."""
    out = []
    for lo, hi in _batches(len(frames), batch):
        x = _padded(frames[lo:hi], _call_size(hi - lo, batch))
        out.append(np.asarray(encode(params, jnp.asarray(x), cfg, view))[: hi - lo])
    return np.concatenate(out)


def decode_codes(params, codes: np.ndarray, cfg: TokenizerConfig, view, batch: int) -> np.ndarray:
    """uint16 [N, h, w] -> uint8 [N, H, W, 3], in batches of at most `batch` codes."""
    out = []
    for lo, hi in _batches(len(codes), batch):
        x = _padded(codes[lo:hi], _call_size(hi - lo, batch))
        out.append(np.asarray(decode(params, jnp.asarray(x), cfg, view))[: hi - lo])
    return np.concatenate(out)


def encode_throughput(
    params, frames: np.ndarray, cfg: TokenizerConfig, view, batch: int, *, min_seconds: float = 1.0
) -> dict:
    """Frames/s of the jitted encode on a device-resident batch (compilation excluded)."""
    x = jax.device_put(jnp.asarray(_padded(frames[:batch], batch)))
    encode(params, x, cfg, view).block_until_ready()  # compile + warm up
    calls, t0 = 0, time.perf_counter()
    while True:
        encode(params, x, cfg, view).block_until_ready()
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= min_seconds and calls >= 3:
            break
    device = jax.devices()[0]
    return {
        "frames_per_s": calls * batch / elapsed,
        "batch": batch,
        "image": list(frames.shape[1:3]),
        "dtype": cfg.dtype,
        "device": f"{device.platform}:{getattr(device, 'device_kind', '?')}",
    }


def evaluate(
    params, cfg: TokenizerConfig, holdout: dict[str, np.ndarray], *, batch: int
) -> tuple[dict, dict]:
    """Per-view metrics and reconstructions {view: uint8 [N, H, W, 3]} of the held-out frames."""
    results, recons = {}, {}
    for v, frames in holdout.items():
        codes = encode_frames(params, frames, cfg, v, batch)
        recon = decode_codes(params, codes, cfg, v, batch)
        recons[v] = recon
        db = metrics.psnr(frames, recon)
        results[v] = {
            "frames": len(frames),
            "image": list(frames.shape[1:3]),
            "codes": list(codes.shape[1:]),
            "psnr_db": float(np.mean(db)),
            "psnr_db_median": float(np.median(db)),
            # Frames reconstructed exactly count as the cap: each lifts the mean, so say how many.
            "psnr_capped_frames": int(np.sum(db >= metrics.PSNR_CAP_DB)),
            "ssim": float(np.mean(metrics.ssim(frames, recon))),
            **metrics.codebook_stats(codes, cfg.codebook_size),
        }
    return results, recons


def _psnr_curve(run_dir: Path) -> str | None:
    """psnr_curve.png (training batches vs held-out frames against step) from metrics.jsonl,
    when the run logged held-out figures (eval_every); returns its name or None."""
    from gr2jax.train.plots import loss_curve_png, read_metrics

    records = read_metrics(run_dir)
    if not any(r.get("split") == "val" for r in records):
        return None
    loss_curve_png(records, run_dir / "psnr_curve.png", key="psnr")
    return "psnr_curve.png"


def psnr_by_group(frames: np.ndarray, recons: np.ndarray, group: np.ndarray) -> dict:
    """{group: mean per-frame PSNR (dB) of its frames, frames: int} for str group [N]."""
    db = metrics.psnr(frames, recons)
    return {
        str(g): {"psnr_db": float(np.mean(db[group == g])), "frames": int(np.sum(group == g))}
        for g in sorted(set(group.tolist()))
    }


def _markdown(report: dict) -> str:
    lines = [
        f"# Tokenizer report: {report['run_dir']}",
        "",
        f"step {report['step']} of {report['steps_planned']}, quantizer {report['quantizer']}, "
        f"codebook {report['codebook_size']}, data `{report['data']}`",
        "",
        "Held-out frames, except the last column: PSNR on as many of the frames trained on.",
        "",
        "| view | frames | image | codes | PSNR (dB) | SSIM | usage | perplexity "
        "| PSNR, trained-on |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for v, r in report["views"].items():
        seen = f"{r['train_psnr_db']:.2f}" if "train_psnr_db" in r else "-"
        lines.append(
            f"| {v} | {r['frames']} | {r['image'][0]}x{r['image'][1]} | "
            f"{r['codes'][0]}x{r['codes'][1]} | {r['psnr_db']:.2f} | {r['ssim']:.4f} | "
            f"{100 * r['usage']:.1f}% ({r['used_codes']}/{r['codebook_size']}) | "
            f"{r['perplexity']:.1f} | {seen} |"
        )
    by_variant = {
        v: r["psnr_db_by_variant"] for v, r in report["views"].items() if "psnr_db_by_variant" in r
    }
    if by_variant:
        lines += ["", "Held-out PSNR (dB) by scene variant (frames):", ""]
        for v, groups in by_variant.items():
            cells = ", ".join(f"{g} {x['psnr_db']:.2f} ({x['frames']})" for g, x in groups.items())
            lines.append(f"- {v}: {cells}")
    t = report["throughput"]
    capped = (
        ", ".join(
            f"{r['psnr_capped_frames']} of {r['frames']} {v} frames"
            for v, r in report["views"].items()
            if "psnr_capped_frames" in r  # reports written before it was counted lack it
        )
        or "not counted"
    )
    sp = report.get("split")
    if sp:
        eps = ""
        if "scenes" in sp:
            eps = f" from {len(sp['holdout_scenes'])} of {sp['scenes']} scenes"
        lines += [
            "",
            f"Held out: {sp['holdout_frames']} frames per view{eps} ({sp['holdout_rule']}); "
            f"trained on {sp['train_frames']} frames per view"
            + (" of the other scenes." if eps else "."),
        ]
    lines += [
        "",
        f"Encode throughput: {t['frames_per_s']:.0f} frames/s on {t['device']} "
        f"(batch {t['batch']}, {t['image'][0]}x{t['image'][1]}, {t['dtype']}).",
        "",
        f"Targets (issue 5): PSNR >= {TARGET_PSNR_DB} dB: "
        f"{'met' if report['targets']['psnr'] else 'NOT met'}; usage >= "
        f"{100 * TARGET_USAGE:.0f}%: {'met' if report['targets']['usage'] else 'NOT met'}. "
        "(Meaningful only on held-out simulated frames at the default resolution.) PSNR is "
        "the mean over frames of each frame's PSNR (identical frames count as "
        f"{metrics.PSNR_CAP_DB:.0f} dB: {capped}).",
        "",
        "![originals (top) and reconstructions (bottom)](recon_grid.png)",
        "",
    ]
    if report.get("curve"):
        lines += [
            "PSNR (dB) of the training batches (blue) and of the held-out frames (orange) "
            "against step; both the mean of per-frame PSNR, averaged over views:",
            "",
            f"![PSNR curve]({report['curve']})",
            "",
        ]
    return "\n".join(lines)


def write_report(
    run_dir: str | Path,
    cfg: TokenizerTrainConfig,
    params,
    holdout: dict[str, np.ndarray],
    *,
    step: int,
    split: dict | None = None,
    train_sample: dict[str, np.ndarray] | None = None,
    holdout_variant: np.ndarray | None = None,
    evaluated: tuple[dict, dict] | None = None,
) -> dict:
    """Evaluate on `holdout` {view: uint8 [N, H, W, 3]}; write report.{json,md}, recon_grid.png.

    split: how the held-out frames were chosen (frames/episodes on each side), recorded as is.
    train_sample: frames the tokenizer trained on, {view: [M, H, W, 3]}; their PSNR goes beside
    the held-out one, so the gap between the two (memorised scenes) shows in the report.
    holdout_variant: str [N], the scene variant of each held-out frame ("None" where it has
    none); when the frames span several, the report gives the held-out PSNR of each.
    evaluated: `evaluate(params, cfg.model, holdout, ...)` already computed for these params
    (the training loop's last held-out eval), so it is not run twice.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    mcfg = cfg.model
    views, recons = evaluated or evaluate(params, mcfg, holdout, batch=cfg.eval_batch)
    views = {v: dict(r) for v, r in views.items()}  # the caller's copy stays as it was
    if train_sample is not None:
        seen, _ = evaluate(params, mcfg, train_sample, batch=cfg.eval_batch)
        for v, r in seen.items():
            views[v]["train_psnr_db"] = r["psnr_db"]
    if holdout_variant is not None and len(set(holdout_variant.tolist())) > 1:
        for v, frames in holdout.items():
            views[v]["psnr_db_by_variant"] = psnr_by_group(frames, recons[v], holdout_variant)
    first = next(iter(holdout))
    throughput = encode_throughput(params, holdout[first], mcfg, first, cfg.eval_batch)
    n = cfg.grid_frames
    grids = []
    for v, frames in holdout.items():
        scale = max(1, 96 // frames.shape[1])  # small frames are hard to judge at 1:1
        grids.append(comparison_grid(frames[:n], recons[v][:n], scale=scale))
    write_png(run_dir / "recon_grid.png", stack_vertically(grids))
    curve = _psnr_curve(run_dir)
    mean_psnr = float(np.mean([r["psnr_db"] for r in views.values()]))
    min_usage = float(np.min([r["usage"] for r in views.values()]))
    report = {
        "run_dir": str(run_dir),
        "step": step,
        "steps_planned": cfg.steps,  # step < steps_planned: a paused run's interim report
        "data": cfg.data,
        "quantizer": mcfg.quantizer,
        "codebook_size": mcfg.codebook_size,
        "split": split,
        "views": views,
        "psnr_db": mean_psnr,
        "ssim": float(np.mean([r["ssim"] for r in views.values()])),
        "throughput": throughput,
        "targets": {"psnr": mean_psnr >= TARGET_PSNR_DB, "usage": min_usage >= TARGET_USAGE},
        "config": to_dict(cfg),
        "grid": "recon_grid.png",
        "curve": curve,
    }
    atomic_write_text(run_dir / "report.json", json.dumps(report, indent=1))
    atomic_write_text(run_dir / "report.md", _markdown(report))
    return report


# The shipped tokenizer scores ~30 / 39 dB (static / wrist) on our desk's held-out scenes; well
# below that, a dataset's codes lose what a policy needs to see: train a tokenizer on it.
POOR_PSNR_DB = 26.0


def psnr_on_dataset(data: str, tokenizer, max_frames: int = 128, batch: int = 64) -> dict:
    """{view: mean PSNR (dB) of the tokenizer's reconstructions} on up to `max_frames` frames
    per view spread over the dataset (an import's check that the shipped tokenizer suits the
    new camera)."""
    from gr2jax.tokenizer.checkpoints import Tokenizer, load_tokenizer
    from gr2jax.tokenizer.data import load_frames

    tok = tokenizer if isinstance(tokenizer, Tokenizer) else load_tokenizer(tokenizer)
    frames, _ = load_frames(str(data), [], max_frames)
    results, _ = evaluate(tok.params, tok.cfg, frames, batch=batch)
    return {v: r["psnr_db"] for v, r in results.items()}
