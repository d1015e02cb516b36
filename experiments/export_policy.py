"""Export a trained GR-2 run for shipping or carrying home: its parameters alone, in bf16.

    python experiments/export_policy.py run=runs/finetune_S out=checkpoints/gr2_calvin_abcd \
        [dtype=bfloat16|float32]

gr2jax/model/export.py `export_params` does the work (what is written: its docstring). Exit
status 2: a wrong path or option.
"""

import dataclasses
import sys
from typing import Literal

import gr2jax  # noqa: F401  (XLA flags before jax work)
from gr2jax import cli
from gr2jax.model.export import export_params


@dataclasses.dataclass(frozen=True)
class Options:
    run: str = ""  # the GR-2 run (or step dir) to export (required)
    out: str = ""  # the export's folder, outside the run (required)
    dtype: Literal["bfloat16", "float32"] = "bfloat16"  # the stored parameters' dtype


def run(o: Options) -> int:
    path = export_params(o.run, o.out, o.dtype)
    size = sum(f.stat().st_size for f in path.iterdir())
    print(f"exported {path} ({size / 1e6:.1f} MB, {o.dtype})")
    return 0


def main(argv: list[str]) -> int:
    return cli.main("export_policy", __doc__, Options(), run, argv, required=("run", "out"))


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
