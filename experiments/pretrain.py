"""`make pretrain`: language-conditioned video pre-training of GR-2.

    python experiments/pretrain.py                       # CPU default, end to end, minutes
    python experiments/pretrain.py preset=S data=data/video_large tokenizer=runs/tokenizer_large \\
        run_dir=runs/pretrain_S steps=20000 batch_size=64 model.backbone.dtype=bfloat16 \\
        model.backbone.attention=cudnn model.backbone.depth=10   # any GR2Config field: -h

Exit status 75 means max_seconds stopped the run with a checkpoint (run it again to resume);
2, an option, path, dataset or checkpoint that is wrong (the message says what was expected);
1, a loss that went non-finite (the last good checkpoint is kept).
Every option is a key=value override of gr2jax.train.pipeline.PretrainConfig, and model.<key>=
one of the preset's GR2Config (`-h` lists both, with types and defaults).
"""

import sys

import gr2jax  # noqa: F401  (XLA flags before jax)
from gr2jax.train.pipeline import PretrainConfig, job_main, run_pretrain


def main(argv: list[str]) -> int:
    return job_main("pretrain", "pre-training", PretrainConfig(), run_pretrain, argv)


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
