"""Does the tokenizer generalise better when its training frames span the corpus?

    python benchmarks/ablate_tokenizer_split.py data=data/video_default frames=1200 steps=800 \
        [preset=tiny] [batch=16] [holdout=128] [every=10] [dtype=float32] \
        [runs=prefix,spread] [augment=shift:4,flip:1,colour:0.1] \
        ["variants=name:key=value key=value [stop_at=N];name:..."] \
        out=benchmarks/results/tokenizer_split_cpu.json

Two runs with the same model, steps, batch and number of training frames, judged on the same
held-out scenes (`split_holdout`'s: whole rollouts spread over the corpus, never trained on):
- `prefix`: the first `frames` frames of the remaining episodes in episode order, what the loader
  took at frame_stride=1 from a corpus bigger than max_frames (few scenes);
- `spread`: `frames` frames picked evenly from all remaining scenes (frame_stride=0).
Each is also scored on frames of its own training set, so the table shows the gap.
`runs` picks which of the two to train; with `augment` each is trained a second time with that
training-batch augmentation (`<run>+augment`: TokenizerTrainConfig.augment_* fields, short
names shift / flip / colour), on the same frames, so the table shows what augmentation buys.
With `variants`, each named set of TokenizerTrainConfig overrides (`model.downsample=4
model.channel_mult=[1,1,2]`, `model.shared_views=false`, ...) is trained on the `spread` frames
instead, so the table compares model levers on one split; an empty set is the preset itself.
Every run starts with augmentation off (the `default` preset's is on), so only `augment=` or a
variant's own `augment_*` overrides turn it on.
Writes the JSON and a Markdown table beside it (.md).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import gr2jax  # noqa: F401  (XLA flags before jax)
import gr2jax.tokenizer.config  # noqa: F401  (registers presets)
from gr2jax.config import ConfigError, apply_overrides, get_preset
from gr2jax.tokenizer.data import even_indices, load_frames, split_holdout
from gr2jax.tokenizer.report import evaluate
from gr2jax.tokenizer.train import load_tokenizer, train

DEFAULTS = {
    "data": "data/video_default",
    "frames": "1200",
    "steps": "800",
    "preset": "tiny",  # every recorded ablation (8x8 codes; variants change the grid)
    "batch": "16",
    "holdout": "128",
    "every": "10",
    "dtype": "float32",
    "runs": "prefix,spread",
    "augment": "",
    "variants": "",
    "run_dir": "runs/ablate_tokenizer_split",
    "out": "benchmarks/results/tokenizer_split_cpu.json",
}


def training_sets(train_frames: dict, train_scene: np.ndarray, n: int) -> dict:
    """{"prefix": the first n frames, "spread": n frames evenly over all} (+ their scenes)."""
    total = len(train_scene)
    if n > total:
        raise SystemExit(f"frames={n}: only {total} training frames in the corpus")
    picks = {"prefix": np.arange(n), "spread": even_indices(total, n)}
    return {
        name: ({v: f[idx] for v, f in train_frames.items()}, train_scene[idx])
        for name, idx in picks.items()
    }


def augment_fields(spec: str) -> dict:
    """ "shift:4,flip:1,colour:0.1" -> {"augment_shift": 4, "augment_flip": True, ...}."""
    kinds = {"shift": int, "flip": lambda x: bool(int(x)), "colour": float}
    out = {}
    for item in filter(None, spec.split(",")):
        name, _, value = item.partition(":")
        if name not in kinds or not value:
            raise SystemExit(f"augment item {item!r}: expected name:value, names {sorted(kinds)}")
        out[f"augment_{name}"] = kinds[name](value)
    return out


def parse_variants(spec: str) -> dict[str, list[str]]:
    """ "f8:;f4:model.downsample=4 model.channel_mult=[1,1,2]" -> {"f8": [], "f4": [...]}."""
    out = {}
    for item in filter(None, (part.strip() for part in spec.split(";"))):
        name, sep, overrides = item.partition(":")
        if not sep or not name or name in out:
            raise SystemExit(f"variant {item!r}: expected a new name:overrides")
        out[name] = overrides.split()
    return out


def split_stop_at(overrides: list[str]) -> tuple[list[str], int | None]:
    """A variant's `stop_at=N` (not a config field) stops its run at step N, as a time box
    would: the schedule still spans `steps`, so the run ends mid-cosine."""
    rest = [o for o in overrides if not o.startswith("stop_at=")]
    stops = [o.split("=", 1)[1] for o in overrides if o.startswith("stop_at=")]
    if len(stops) > 1 or (stops and not (stops[0].isdigit() and int(stops[0]) > 0)):
        raise SystemExit(f"stop_at: expected one whole number > 0, got {stops}")
    return rest, int(stops[0]) if stops else None


def main(argv: list[str]) -> None:
    opts = {**DEFAULTS, **dict(a.split("=", 1) for a in argv)}
    n, every, holdout = int(opts["frames"]), int(opts["every"]), int(opts["holdout"])
    frames, scene = load_frames(opts["data"], max_frames=10**9, stride=1)
    train_all, held, held_ids = split_holdout(frames, holdout, scene, every=every)
    train_scene = scene[~np.isin(scene, held_ids)]
    base = get_preset("tokenizer_train", opts["preset"])
    base = dataclasses.replace(
        base,
        model=dataclasses.replace(base.model, dtype=opts["dtype"]),
        steps=int(opts["steps"]),
        batch_size=int(opts["batch"]),
        warmup_steps=min(base.warmup_steps, int(opts["steps"]) // 10),
        holdout_frames=1,  # train()'s own split; judged below on the shared held-out scenes
        # the `default` preset augments: the plain runs must not, or `augment=` compares
        # augmented with augmented (a variant can still turn it on with its overrides)
        augment_shift=0,
        augment_flip=False,
        augment_colour=0.0,
        checkpoint_every=10**6,
        keep_checkpoints=1,
    )
    sets = training_sets(train_all, train_scene, n)
    wanted = opts["runs"].split(",")
    if unknown := sorted(set(wanted) - set(sets)):
        raise SystemExit(f"runs={opts['runs']}: unknown {unknown}; expected {sorted(sets)}")
    augment = augment_fields(opts["augment"])
    variants = parse_variants(opts["variants"])
    if variants:
        plans = [(name, "spread", {}) for name in variants]
    else:
        plans = [(name, name, {}) for name in wanted]
        plans += [(f"{name}+augment", name, augment) for name in wanted if augment]
    # Every run's config first, so a bad variant is refused before any run trains.
    configs, stop_at = {}, {}
    for name, _, extra in plans:
        overrides, stop_at[name] = split_stop_at(variants.get(name, []))
        cfg = dataclasses.replace(
            base, data=opts["data"], run_dir=f"{opts['run_dir']}/{name}", **extra
        )
        try:
            configs[name] = apply_overrides(cfg, overrides)
        except ConfigError as e:
            raise SystemExit(f"variant {name}: {e}") from None
    runs = {}
    for name, pick, extra in plans:
        train_frames, ts = sets[pick]
        cfg = configs[name]
        t0 = time.perf_counter()
        train(cfg, train_frames, stop_at=stop_at[name], progress=True, report=False)
        seconds = time.perf_counter() - t0
        tok = load_tokenizer(cfg.run_dir)
        # Frames it trained on: all but the last, which train()'s own split held out.
        own = {v: f[even_indices(len(f) - 1, holdout)] for v, f in train_frames.items()}
        on_held, _ = evaluate(tok.params, tok.cfg, held, batch=cfg.eval_batch)
        on_train, _ = evaluate(tok.params, tok.cfg, own, batch=cfg.eval_batch)
        runs[name] = {
            "train_frames": n,
            "train_scenes": int(len(np.unique(ts))),
            "seconds": seconds,
            "step": tok.step,
            "augment": extra,
            "overrides": variants.get(name, []),
            "downsample": tok.cfg.downsample,
            "shared_views": tok.cfg.shared_views,
            "views": {
                v: {
                    "train_psnr_db": on_train[v]["psnr_db"],
                    "holdout_psnr_db": on_held[v]["psnr_db"],
                    "holdout_ssim": on_held[v]["ssim"],
                    "holdout_usage": on_held[v]["usage"],
                }
                for v in on_held
            },
        }
        print(name, json.dumps(runs[name]), flush=True)
    device = jax.devices()[0]
    result = {
        "device": f"{device.platform}:{getattr(device, 'device_kind', '?')}",
        "jax": jax.__version__,
        "data": opts["data"],
        "corpus_frames": int(len(scene)),
        "corpus_scenes": int(len(np.unique(scene))),
        "holdout_scenes": held_ids,
        "holdout_frames": holdout,
        "config": {
            k: opts[k]
            for k in ("preset", "steps", "batch", "frames", "dtype", "augment", "variants")
        },
        "runs": runs,
    }
    out = Path(opts["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    out.with_suffix(".md").write_text(markdown(result))
    print(f"wrote {out} and {out.with_suffix('.md')}")


def markdown(r: dict) -> str:
    c = r["config"]
    if c.get("variants"):
        title = "# Tokenizer levers, each trained on the same frames spread over the corpus"
    else:
        title = "# Tokenizer: training frames from a prefix of the corpus vs spread over it" + (
            f", with and without augmentation ({c['augment']})" if c.get("augment") else ""
        )
    lines = [
        title + f" ({r['device']})",
        "",
        f"`{r['data']}`: {r['corpus_frames']} frames per view in {r['corpus_scenes']} scenes; "
        f"held out: {r['holdout_frames']} frames from scenes {r['holdout_scenes']} (never "
        f"trained on). Preset {c['preset']} ({c['dtype']}), {c['steps']} steps x {c['batch']} "
        f"frames, {c['frames']} training frames per view in every run.",
        "",
        *(
            f"- `{name}`: `{' '.join(run['overrides']) or '(the preset)'}`"
            for name, run in r["runs"].items()
            if c.get("variants")
        ),
        *([""] if c.get("variants") else []),
        "| run | training scenes | view | PSNR on own training frames | held-out PSNR | gap | "
        "held-out SSIM | held-out usage | train s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, run in r["runs"].items():
        for v, m in run["views"].items():
            lines.append(
                f"| {name} | {run['train_scenes']} | {v} | {m['train_psnr_db']:.2f} | "
                f"{m['holdout_psnr_db']:.2f} | {m['train_psnr_db'] - m['holdout_psnr_db']:.2f} | "
                f"{m['holdout_ssim']:.3f} | {100 * m['holdout_usage']:.1f}% | "
                f"{run['seconds']:.0f} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main(sys.argv[1:])
