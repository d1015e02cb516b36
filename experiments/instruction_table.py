"""Build (or check) the committed instruction-embedding table, `make embeddings`.

    python experiments/instruction_table.py                        # rebuild it (checkpoints/)
    python experiments/instruction_table.py check=true             # against the encoder
    python experiments/instruction_table.py add="stack the blocks"  # append a text (add= again
                                                                    # for more)

gr2jax/text/table.py does the work (the file's layout, and why appending keeps trained
checkpoints valid: its docstring). Needs the MiniLM weights package (the CPU's `make install`).
Exit status 1: check=true found the table off the encoder; 2: a wrong option.
"""

import dataclasses
import sys

from gr2jax import cli
from gr2jax.text.table import DEFAULT_TABLE, build_table, check_table, load_table

# The flags this program took before it read key=value options.
FLAGS = {"--check": ("check", False), "--out": ("out", True), "--add": ("add", True)}


@dataclasses.dataclass(frozen=True)
class Options:
    check: bool = False  # compare the table with the encoder instead of rebuilding it
    out: str = ""  # the table's file ("": checkpoints/instruction_embeddings.safetensors)
    add: tuple[str, ...] = ()  # texts to append (each add=TEXT one text, commas and all)


def run(o: Options) -> int:
    out = o.out or None
    if o.check:
        diff = check_table(out)
        print(f"{out or DEFAULT_TABLE}: largest difference to the encoder {diff:.2e}")
        return 0 if diff < 1e-5 else 1
    path = build_table(out, list(o.add))
    print(f"{path}: {len(load_table(path).texts)} instructions")
    return 0


def _key_values(argv: list[str]) -> tuple[list[str], tuple[str, ...]]:
    """(the arguments but add=, as key=value; the add= texts, each whole): the old flags
    translated first."""
    args, texts, items = list(argv), [], []
    while args:
        a = args.pop(0)
        if a in FLAGS:
            key, takes_value = FLAGS[a]
            a = f"{key}={args.pop(0) if takes_value and args else 'true'}"
        key, sep, text = a.partition("=")
        if sep and key == "add":
            texts.append(text)
        else:
            items.append(a)
    return items, tuple(texts)


def main(argv: list[str]) -> int:
    items, texts = _key_values(argv)

    def job(o: Options) -> int:
        return run(dataclasses.replace(o, add=texts))

    return cli.main("instruction_table", __doc__, Options(), job, items)


if __name__ == "__main__":
    from gr2jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a rerun loads its compiled programs from disk
    sys.exit(main(sys.argv[1:]))
