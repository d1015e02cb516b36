"""Training: per-device pretrain/finetune steps and the checkpointing, resumable loop."""

from gr2jax.train.loop import LoopConfig, TrainingDiverged, restore_or_init, train
from gr2jax.train.steps import init_train_state, make_eval_step, make_train_step

__all__ = [
    "LoopConfig",
    "TrainingDiverged",
    "init_train_state",
    "make_eval_step",
    "make_train_step",
    "restore_or_init",
    "train",
]
