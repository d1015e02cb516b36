"""Export a trained tokenizer for shipping: parameters only, in bf16, checked on held-out frames.

    python experiments/export_tokenizer.py run=runs/tokenizer_default \
        out=checkpoints/tokenizer_default
    python experiments/export_tokenizer.py out=checkpoints/tokenizer_default stamp=1  # on the CPU

gr2jax/tokenizer/export.py does the work (what is written, and `stamp`: its docstring). Exit
status 2: a wrong path or option; 1: a bf16 export that loses more than max_drop_db.
"""

import dataclasses
import json
import sys

import gr2jax  # noqa: F401  (XLA flags before jax work)
from gr2jax import cli
from gr2jax.config import ConfigError
from gr2jax.tokenizer.export import export, stamp_sample_psnr


@dataclasses.dataclass(frozen=True)
class Options:
    run: str = ""  # the tokenizer run (or step dir) to export
    out: str = ""  # the export's folder, outside the run
    dtype: str = "bfloat16"  # the stored parameters' dtype
    sample_frames: int = 4  # held-out frames kept beside the export (the PSNR test's)
    max_drop_db: float = 0.1  # refuse the export if it loses more held-out PSNR than this
    # Only record this machine's PSNR of the export's sample frames (after it came back)
    stamp: bool = False


def run(o: Options) -> int:
    if o.stamp and o.out:  # on the CPU, after an export came back
        print(json.dumps(stamp_sample_psnr(o.out)))
        return 0
    if not (o.run and o.out):
        raise ConfigError("export needs run=<tokenizer run dir> and out=<export dir>")
    rep = export(
        o.run, o.out, dtype=o.dtype, sample_frames=o.sample_frames, max_drop_db=o.max_drop_db
    )
    print(json.dumps({k: rep[k] for k in ("psnr_db_float32", "psnr_drop_db", "bytes")}))
    return 0


def main(argv: list[str]) -> int:
    return cli.main("export_tokenizer", __doc__, Options(), run, argv)


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
