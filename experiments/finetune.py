"""`make finetune`: video + action fine-tuning of GR-2 on labelled demonstrations.

    python experiments/finetune.py                                  # from runs/pretrain_tiny
    python experiments/finetune.py init= run_dir=runs/scratch_tiny  # from scratch (ablation)
    python experiments/finetune.py freeze_backbone=true data_fraction=0.1

Every option is a key=value override of gr2jax.train.pipeline.FinetuneConfig.
"""

import sys

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import apply_overrides
from gr2jax.train.pipeline import FinetuneConfig, run_finetune


def main(argv: list[str]) -> None:
    cfg = apply_overrides(FinetuneConfig(), argv)
    out = run_finetune(cfg)
    print(f"fine-tuning done: {out['run_dir']}  summary: {out['summary']}")


if __name__ == "__main__":
    main(sys.argv[1:])
