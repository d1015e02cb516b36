"""Issue 37's data-engine figure: demonstrations and video clips per second, whole process and
steady, from one process that a user would run.

    python benchmarks/bench_datagen.py demos=20000 video=4096 batch=2048 \
        tokenizer=checkpoints/tokenizer_default out=benchmarks/results/datagen_h200.json

One Runner (the large preset's execution settings, `batch` worlds) serves three generations in
a row, into a temporary folder: a warm-up of one single-task rollout per variant (compiles the
reset and the chunk: `compile_s`), then `demos` demonstrations (`make_data demos=N`'s split;
`demos=0`: none) and `video` video rollouts; with `tokenizer=` every frame is also encoded in
the same pass (each set's token store, as `make_data tokenizer=` and the one-lease recipe make
it), and only the frames of every 64th rollout come to the host (`frames=sample`, the GPU
default; `frames=all` copies every frame). Each set is deleted once measured (20,000
demonstrations with two 64x64 cameras are about 49 GB of frames)
unless `keep=DIR` keeps them there. `*_per_s` divide by the
wall-clock from the process start to that set's end (the warm-up, and for clips the
demonstrations too, included: what a user waits for); `*_per_s_steady` by that set's own
wall-clock (compiled, refilled worlds). `chunk=` and `video_steps=` override the preset's
control steps per jitted call and per video rollout (0: the preset's).
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

T_START = time.perf_counter()

import jax  # noqa: E402
import numpy as np  # noqa: E402

import gr2jax  # noqa: E402, F401  (XLA flags before jax work)
from gr2jax.config import apply_overrides, key_value_pairs, parse_value  # noqa: E402
from gr2jax.data import generate as gen  # noqa: E402
from gr2jax.data.store import open_dataset  # noqa: E402
from gr2jax.fileio import atomic_write_text  # noqa: E402

KEYS = {
    "demos": int,
    "video": int,
    "batch": int,
    "variants": str,
    "out": str,
    "keep": str,
    "tokenizer": str,
    "frames": str,
    "chunk": int,
    "video_steps": int,
}


def config(args: dict, demos: int, video: int) -> gen.DataConfig:
    variants = args["variants"].replace(",", "")
    cfg = gen.get_data_config(
        "large",
        [
            f"batch={args['batch']}",
            f"variants={','.join(variants)}",
            "demos.singles_per_variant=0",
            "demos.chains_per_variant=0",
            f"video.rollouts={max(video, 1)}",
            f"frames={args['frames'] or ('sample' if args['tokenizer'] else 'all')}",
            *([f"chunk={args['chunk']}"] if args["chunk"] else []),
            *([f"video.steps={args['video_steps']}"] if args["video_steps"] else []),
        ],
    )
    return gen.with_demo_count(cfg, demos) if demos else cfg


def episode_steps(path: Path) -> dict:
    """Percentiles of a dataset's episode lengths (control steps): what sets the tail."""
    lengths = np.asarray(open_dataset(path).episode_lengths)
    pct = {f"p{q}": float(np.percentile(lengths, q)) for q in (50, 90, 99, 100)}
    return {"mean": float(lengths.mean()), **pct}


def main(argv: list[str]) -> None:
    gpu = jax.default_backend() == "gpu"
    args = {"demos": 20000 if gpu else 8, "video": 4096 if gpu else 4, "batch": 2048 if gpu else 8}
    args |= {"variants": "ABCD", "out": "datagen.json", "keep": "", "tokenizer": "", "frames": ""}
    args |= {"chunk": 0, "video_steps": 0}  # 0: the large preset's
    for k, v in key_value_pairs(argv, KEYS, doc=__doc__):
        args[k] = parse_value(v, KEYS[k], where=k)
    cfg = config(args, args["demos"], args["video"])
    root = Path(args["keep"] or tempfile.mkdtemp(prefix="datagen_"))
    say = lambda s: print(s, flush=True)  # noqa: E731
    runner = gen.runner_for(cfg)
    warm = apply_overrides(  # one single-task rollout per variant: the compiles
        cfg, ["demos.singles_per_variant=1", "demos.chains_per_variant=0"]
    )
    codes = {"tokenizer": args["tokenizer"] or None}
    gen.generate_demos(warm, root / "warm_demos", runner=runner, progress=False, say=say, **codes)
    compile_s = time.perf_counter() - T_START
    t0 = time.perf_counter()
    demos = None
    if args["demos"]:
        demos = gen.generate_demos(
            cfg, root / "demos", runner=runner, progress=False, say=say, **codes
        )
    demos_s, demos_end = time.perf_counter() - t0, time.perf_counter() - T_START
    demo_steps = episode_steps(demos.path) if demos else None
    if not args["keep"]:  # 20k demonstrations' frames are ~49 GB: free the disk for the video
        shutil.rmtree(root, ignore_errors=True)
    t0 = time.perf_counter()
    clips = gen.generate_video(cfg, root / "video", runner=runner, progress=False, say=say, **codes)
    clips_s, clips_end = time.perf_counter() - t0, time.perf_counter() - T_START
    n_demos = demos.num_episodes if demos else 0
    video_steps = clips.info["steps"]
    device = jax.devices()[0]
    report = {
        "device": f"{device.platform}:{device.device_kind}",
        "jax": jax.__version__,
        "batch": cfg.batch,
        "chunk": cfg.chunk,
        "video_steps": cfg.video.steps,
        "variants": "".join(cfg.variants),
        "codes_in_pass": args["tokenizer"] or None,
        "frames": cfg.frames,
        "asked": {"demos": args["demos"], "video_rollouts": args["video"]},
        "demos": n_demos,
        "demos_per_s": n_demos / demos_end if demos else None,
        "demos_per_s_steady": n_demos / demos_s if demos else None,
        "compile_s": compile_s,
        "demos_s": demos_s,
        "clips": clips.num_episodes,
        "clips_per_s": clips.num_episodes / clips_end,
        "clips_per_s_steady": clips.num_episodes / clips_s,
        "clips_s": clips_s,
        "video_steps_written": video_steps["written"] / max(video_steps["recorded"], 1),
        "demo_steps": demo_steps,
        "timing": {"demos": demos.timing if demos else None, "video": clips.timing},
        "generation": {"demos": demos.info if demos else None, "video": clips.info},
        "note": "compile_s: process start to the end of a one-rollout-per-variant warm-up "
        "(imports, env build, reset and chunk compiles); *_per_s from the process start, "
        "*_per_s_steady over the set's own generation",
    }
    atomic_write_text(Path(args["out"]), json.dumps(report, indent=1))
    print(json.dumps({k: v for k, v in report.items() if k != "generation"}, indent=1))
    if not args["keep"]:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main(sys.argv[1:])
