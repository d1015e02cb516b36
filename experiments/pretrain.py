"""`make pretrain`: language-conditioned video pre-training of GR-2.

    python experiments/pretrain.py                       # CPU default, end to end, minutes
    python experiments/pretrain.py preset=S data=data/video_large tokenizer=runs/tokenizer_large \\
        run_dir=runs/pretrain_S steps=20000 batch_size=64 dtype=bfloat16 attention=cudnn

Every option is a key=value override of gr2jax.train.pipeline.PretrainConfig.
"""

import sys

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.config import apply_overrides
from gr2jax.train.pipeline import PretrainConfig, run_pretrain


def main(argv: list[str]) -> None:
    cfg = apply_overrides(PretrainConfig(), argv)
    out = run_pretrain(cfg)
    print(f"pre-training done: {out['run_dir']}  summary: {out['summary']}")


if __name__ == "__main__":
    main(sys.argv[1:])
