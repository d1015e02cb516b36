"""Encode every frame of a dataset with a trained tokenizer into a token store.

    python experiments/tokenize_dataset.py data=<store dir | frames.npz> checkpoint=runs/tokenizer \
        out=corpus/tokens [views=static,wrist] [batch=256] [overwrite=false] [dtype=bfloat16]

Writes out/meta.json (tokenizer checkpoint path, step and config; per-view image and code shapes;
episode lengths) and out/<view>/episode_XXXXXX.npy (uint16 [T, h, w]), all into a temporary
directory renamed into place at the end. Exit status 2: an option, path, dataset or
checkpoint that is wrong (the message says what was expected).
"""

import dataclasses
import sys

import gr2jax  # noqa: F401  (before jax: XLA flags)
from gr2jax import cli
from gr2jax.config import ConfigError
from gr2jax.tokenizer.checkpoints import load_tokenizer
from gr2jax.tokenizer.store import tokenize_dataset


@dataclasses.dataclass(frozen=True)
class Options:
    data: str = ""  # the dataset (a store dir, or frames.npz) (required)
    checkpoint: str = ""  # the tokenizer run or export (required)
    out: str = ""  # the token store's folder (required)
    views: tuple[str, ...] = ()  # () = every view the tokenizer knows
    batch: int = 256  # frames per encode call
    overwrite: bool = False  # replace an existing store at out
    dtype: str | None = None  # the tokenizer's compute dtype (None: as saved)

    def __post_init__(self):
        if self.batch < 1:
            raise ConfigError(f"batch={self.batch} must be >= 1 (frames per encode call)")


def run(o: Options) -> int:
    tok = load_tokenizer(o.checkpoint, dtype=o.dtype)
    out = tokenize_dataset(o.data, tok, o.out, views=o.views, batch=o.batch, overwrite=o.overwrite)
    print(f"token store: {out} (tokenizer step {tok.step})")
    return 0


def main(argv: list[str]) -> int:
    required = ("data", "checkpoint", "out")
    return cli.main("tokenize_dataset", __doc__, Options(), run, argv, required=required)


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
