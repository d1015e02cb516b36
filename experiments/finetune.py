"""`make finetune`: video + action fine-tuning of GR-2 on labelled demonstrations.

    python experiments/finetune.py                                  # from runs/pretrain_tiny
    python experiments/finetune.py init= run_dir=runs/scratch_tiny  # from scratch (ablation)
    python experiments/finetune.py freeze_backbone=true data_fraction=0.1

Exit status 75 means max_seconds stopped the run with a checkpoint (run it again to resume);
2, an option, path, dataset or checkpoint that is wrong (the message says what was expected);
1, a loss that went non-finite (the last good checkpoint is kept).
Every option is a key=value override of gr2jax.train.pipeline.FinetuneConfig.
"""

import sys

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import apply_overrides
from gr2jax.train.loop import PAUSED_EXIT_STATUS, TrainingDiverged
from gr2jax.train.pipeline import INPUT_ERRORS, FinetuneConfig, run_finetune


def main(argv: list[str]) -> int:
    try:
        cfg = apply_overrides(FinetuneConfig(), argv)
        out = run_finetune(cfg)
    except INPUT_ERRORS as e:  # a mendable input: one clear line, no traceback
        print(f"finetune: {e}", file=sys.stderr)
        return 2
    except TrainingDiverged as e:
        print(f"finetune: {e}", file=sys.stderr)
        return 1
    if not out["complete"]:
        print(
            f"fine-tuning paused at step {out['step']} of {cfg.steps} (max_seconds="
            f"{cfg.max_seconds:g}): {out['run_dir']}; run the same command again to resume"
        )
        return PAUSED_EXIT_STATUS
    print(f"fine-tuning done: {out['run_dir']}  summary: {out['summary']}")
    return 0


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
