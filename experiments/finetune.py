"""`make finetune`: video + action fine-tuning of GR-2 on labelled demonstrations.

    python experiments/finetune.py                                  # from runs/pretrain_tiny
    python experiments/finetune.py init= run_dir=runs/scratch_tiny  # from scratch (ablation)
    python experiments/finetune.py freeze_backbone=true data_fraction=0.1
    python experiments/finetune.py model.gripper_weight=1 model.state_in_action_head=true

Exit status 75 means max_seconds stopped the run with a checkpoint (run it again to resume);
2, an option, path, dataset or checkpoint that is wrong (the message says what was expected);
1, a loss that went non-finite (the last good checkpoint is kept).
Every option is a key=value override of gr2jax.train.pipeline.FinetuneConfig, and model.<key>=
one of the preset's GR2Config (`-h` lists both, with types and defaults).
"""

import sys

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.train.pipeline import FinetuneConfig, job_main, run_finetune


def main(argv: list[str]) -> int:
    return job_main("finetune", "fine-tuning", FinetuneConfig(), run_finetune, argv)


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
