"""One command line for the programs in experiments/: `key=value` options read into a frozen
dataclass, `-h` listing them from the dataclass itself.

    @dataclasses.dataclass(frozen=True)
    class Options:
        run: str = ""  # the trained run dir (required)
        dtype: Literal["bfloat16", "float32"] = "bfloat16"

    def main(argv):
        return cli.main("export_policy", __doc__, Options(), run, argv, required=("run",))

`-h` prints the program's docstring, then every option as `key=default  (type)` with its help
(the field's metadata help, else its source comment: config.describe_fields), then, for a
program that also builds a config from a preset (`make_data`'s DataConfig, the tokenizer's
TokenizerTrainConfig), that config's keys. A wrong key or value, or a required option left out,
is one line naming what was expected, exit status 2 (errors.report_errors). The GR-2 jobs'
options are their JobConfig (train/pipeline.py job_main, the same -h).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from gr2jax.config import ConfigError, apply_overrides, describe_fields
from gr2jax.errors import report_errors

T = TypeVar("T")


def parse(
    options: T, argv: Sequence[str], *, required: Sequence[str] = (), rest: bool = False
) -> tuple[T, list[str]]:
    """(options with the arguments naming its fields applied, the other arguments). With
    rest=False every argument must name an option; a `required` option left at its empty
    default ("" or None) is refused by name."""
    names = {f.name for f in dataclasses.fields(options)}
    own, other = [], []
    for item in argv:
        key, sep, _ = item.partition("=")
        if not sep:
            raise ConfigError(f"argument {item!r}: expected key=value (-h lists the keys)")
        if key.strip() in names:
            own.append(item)
        elif rest:
            other.append(item)
        else:
            raise ConfigError(
                f"unknown option {key.strip()!r}; options: {', '.join(sorted(names))}"
            )
    options = apply_overrides(options, own)
    missing = [k for k in required if getattr(options, k) in ("", None)]
    if missing:
        raise ConfigError(f"missing {', '.join(f'{k}=...' for k in missing)} (-h lists the keys)")
    return options, other


def help_text(doc: str, options: Any, config_help: str = "") -> str:
    text = f"{doc.rstrip()}\n\noptions (key=default  (type)):\n{describe_fields(options)}"
    return f"{text}\n\n{config_help}" if config_help else text


def main(
    name: str,
    doc: str,
    options: Any,
    run: Callable[..., int],
    argv: Sequence[str],
    *,
    required: Sequence[str] = (),
    rest: bool = False,
    config_help: Callable[[Sequence[str]], str] | None = None,
) -> int:
    """A program's exit status: `-h` prints help_text; else run(options) (or run(options,
    other_arguments) with rest=True, for a config's overrides) under report_errors."""
    if "-h" in argv or "--help" in argv:
        print(help_text(doc, options, config_help(argv) if config_help else ""))
        return 0

    def body() -> int:
        parsed, other = parse(options, argv, required=required, rest=rest)
        return run(parsed, other) if rest else run(parsed)

    return report_errors(name, body)
