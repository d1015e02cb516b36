"""Train the VQ image tokenizer, resume if the run dir has checkpoints, then write its report.

    python experiments/train_tokenizer.py [preset=default] [key=value ...]

    python experiments/train_tokenizer.py data=corpus/episodes run_dir=runs/tokenizer
    python experiments/train_tokenizer.py preset=tiny data=synthetic:512 steps=300
    python experiments/train_tokenizer.py data=frames.npz model.quantizer=vq model.dtype=float32

Keys are the fields of gr2jax.tokenizer.config.TokenizerTrainConfig (model.* for the
TokenizerConfig); presets: tiny, default (16 x 16 codes per 64 x 64 frame; f4 is its old
name), default_gan, f8 (8 x 8 codes).
Extra keys: stop_at=N (stop after step N), max_seconds=S (stop with a checkpoint after S
seconds; exit status 75, run again to resume), report_on_pause=1 (a paused run still writes its
report at the step it reached).
Exit status 2: an option, path, dataset or checkpoint that is wrong (the message says what was
expected); 1: a loss or state gone non-finite (the last good checkpoint is kept).
"""

import json
import sys

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax.config import ConfigError, apply_overrides, get_preset, parse_value, preset_names
from gr2jax.errors import PAUSED_EXIT_STATUS, report_errors
from gr2jax.tokenizer.train import train


def parse(argv: list[str]):
    preset, stop_at, max_seconds, overrides = "default", None, None, []
    report_on_pause = False
    for arg in argv:
        if arg in ("-h", "--help"):
            print(__doc__)
            sys.exit(0)
        if arg.startswith("preset="):
            preset = arg.split("=", 1)[1]
        elif arg.startswith("stop_at="):
            stop_at = parse_value(arg.split("=", 1)[1], int, where="stop_at")
        elif arg.startswith("report_on_pause="):
            report_on_pause = parse_value(arg.split("=", 1)[1], bool, where="report_on_pause")
        elif arg.startswith("max_seconds="):
            max_seconds = parse_value(arg.split("=", 1)[1], float, where="max_seconds")
            if max_seconds <= 0:
                raise ConfigError(f"max_seconds must be > 0, got {max_seconds}")
        else:
            overrides.append(arg)
    if preset not in preset_names("tokenizer_train"):
        raise ConfigError(
            f"unknown preset {preset!r}; choose one of {', '.join(preset_names('tokenizer_train'))}"
        )
    cfg = apply_overrides(get_preset("tokenizer_train", preset), overrides)
    return cfg, {"stop_at": stop_at, "max_seconds": max_seconds, "report_on_pause": report_on_pause}


def main(argv: list[str]) -> int:
    return report_errors("train_tokenizer", lambda: run(*parse(argv)))


def run(cfg, options: dict) -> int:
    summary = train(cfg, **options)
    report = summary.get("report")
    if report:
        print(f"report: {cfg.run_dir}/report.md")
        print(
            json.dumps(
                {
                    "psnr_db": report["psnr_db"],
                    "ssim": report["ssim"],
                    "usage": {v: r["usage"] for v, r in report["views"].items()},
                    "encode_frames_per_s": report["throughput"]["frames_per_s"],
                    "device": report["throughput"]["device"],
                },
                indent=1,
            )
        )
    if not summary["complete"]:
        print(f"stopped at step {summary['step']} of {cfg.steps}; rerun to resume")
    return PAUSED_EXIT_STATUS if summary["paused"] else 0


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
