"""`make pretrain`: language-conditioned video pre-training of GR-2.

    python experiments/pretrain.py                       # CPU default, end to end, minutes
    python experiments/pretrain.py preset=S data=data/video_large tokenizer=runs/tokenizer_large \\
        run_dir=runs/pretrain_S steps=20000 batch_size=64 dtype=bfloat16 attention=cudnn

Exit status 75 means max_seconds stopped the run with a checkpoint (run it again to resume);
2, an option, path, dataset or checkpoint that is wrong (the message says what was expected);
1, a loss that went non-finite (the last good checkpoint is kept).
Every option is a key=value override of gr2jax.train.pipeline.PretrainConfig.
"""

import sys

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import apply_overrides
from gr2jax.train.loop import PAUSED_EXIT_STATUS, TrainingDiverged
from gr2jax.train.pipeline import INPUT_ERRORS, PretrainConfig, run_pretrain


def main(argv: list[str]) -> int:
    try:
        cfg = apply_overrides(PretrainConfig(), argv)
        out = run_pretrain(cfg)
    except INPUT_ERRORS as e:  # a mendable input: one clear line, no traceback
        print(f"pretrain: {e}", file=sys.stderr)
        return 2
    except TrainingDiverged as e:
        print(f"pretrain: {e}", file=sys.stderr)
        return 1
    if not out["complete"]:
        print(
            f"pre-training paused at step {out['step']} of {cfg.steps} (max_seconds="
            f"{cfg.max_seconds:g}): {out['run_dir']}; run the same command again to resume"
        )
        return PAUSED_EXIT_STATUS
    print(f"pre-training done: {out['run_dir']}  summary: {out['summary']}")
    return 0


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
