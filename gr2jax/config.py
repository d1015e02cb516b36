"""Frozen dataclass configs, a registry of named presets, and `key=value` overrides.

    cfg = get_preset("gr2", "S")                  # registered by gr2jax.model.config
    cfg = apply_overrides(cfg, ["backbone.depth=4", "backbone.attention=cudnn"])  # command line
    cfg = from_dict(GR2Config, json.load(f))      # from a checkpoint

Unknown keys, wrong types and invalid values are rejected with the valid choices listed.
Nested dataclasses are addressed with dots (`model.width=256`). Configs are hashable, so they
can be passed to `jax.jit` as static arguments.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import json
import sys
import textwrap
import tokenize
import types
import typing
from typing import Any, Literal, TypeVar

from gr2jax.errors import InputError

T = TypeVar("T")


class ConfigError(InputError):
    """An invalid config key, value or preset name."""


@functools.cache
def _type_hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def check_choices(config) -> None:
    """Refuse a Literal-typed field holding a value outside its choices. For `__post_init__`:
    the command line and JSON are checked as they are parsed, but `dataclasses.replace` and
    direct construction are not."""
    for name, tp in _type_hints(type(config)).items():
        if typing.get_origin(tp) is Literal and getattr(config, name) not in typing.get_args(tp):
            raise ConfigError(
                f"{type(config).__name__}.{name}: {getattr(config, name)!r} is not valid; "
                f"expected {_describe(tp)}"
            )


def check_at_least(config, names, least, *, strict: bool = False) -> None:
    """Refuse the first of the fields `names` below `least` (strict: not above it), naming it:
    `ConfigName.field must be >= least, got value`. For `__post_init__`."""
    for name in names:
        value = getattr(config, name)
        if (not value > least) if strict else value < least:
            raise ConfigError(
                f"{type(config).__name__}.{name} must be {'>' if strict else '>='} {least}, "
                f"got {value}"
            )


def _describe(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    return getattr(tp, "__name__", str(tp))


# --- the backbone config and its presets
DTYPES = ("float32", "bfloat16", "float16")


@dataclasses.dataclass(frozen=True)
class TransformerConfig:
    """The GPT-style backbone: `depth` pre-LN blocks of `width` with `heads` heads."""

    depth: int = 2
    width: int = 64
    heads: int = 4
    mlp_ratio: int = 4
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"  # compute dtype; params stay fp32
    attention: Literal["xla", "cudnn"] = "xla"
    remat: Literal["none", "full", "dots", "dots_no_batch"] = "none"
    # How a step-causal mask's kernels run (nn.StepCausal): same values, different launches.
    step_attention: Literal["loop", "batched"] = "loop"
    # Layers per lax.scan iteration; 0 = auto: every layer on a GPU (no loop: B trains at 40%
    # MFU instead of 35% on an H200, benchmarks/results/model_h200_*unroll.json), 1 elsewhere
    # (on the CPU unrolling only lengthens the compile).
    scan_unroll: int = 0

    def __post_init__(self):
        check_choices(self)
        if self.scan_unroll < 0:
            raise ConfigError(
                f"TransformerConfig.scan_unroll must be >= 0 (0 = auto), got {self.scan_unroll}"
            )
        for name in ("depth", "width", "heads", "mlp_ratio"):
            if getattr(self, name) <= 0:
                raise ConfigError(
                    f"TransformerConfig.{name} must be positive, got {getattr(self, name)}"
                )
        if self.width % self.heads:
            raise ConfigError(
                f"TransformerConfig.width={self.width} must be divisible by heads={self.heads}"
            )


# TransformerConfig fields that choose how the same weights are computed, not what they are: a
# checkpoint trained with one setting resumes, fine-tunes and evaluates under another.
EXECUTION_FIELDS = ("dtype", "attention", "remat", "step_attention", "scan_unroll")


# Fields that only weigh the loss terms: a run may resume with others, as with the execution
# fields (its weights still fit).
LOSS_FIELDS = ("gripper_weight", "kl_weight", "video_weight")


def weight_config(model: dict, defaults: dict | None = None) -> dict:
    """A saved or live model config (as a dict) without its backbone's execution fields and the
    loss weights: what two configs must share for one's weights to be the other's. `defaults`
    (a config dict of the same kind) fills fields a config saved before they existed lacks:
    a new field's default keeps the old behaviour."""
    out = json.loads(json.dumps(model))  # tuples -> lists, a copy
    if not isinstance(out, dict):
        return out
    if defaults is not None:
        defaults = json.loads(json.dumps(defaults))
        out = {**{k: v for k, v in defaults.items() if k not in out}, **out}
        if isinstance(out.get("backbone"), dict) and isinstance(defaults.get("backbone"), dict):
            out["backbone"] = {**defaults["backbone"], **out["backbone"]}
    out = {k: v for k, v in out.items() if k not in LOSS_FIELDS}
    if isinstance(out.get("backbone"), dict):
        out["backbone"] = {k: v for k, v in out["backbone"].items() if k not in EXECUTION_FIELDS}
    return out


def config_differences(saved: dict, live: dict) -> list[str]:
    """`field: saved -> now` for each (backbone.)field two config dicts disagree on."""
    out = []
    for key in sorted(set(saved) | set(live)):
        a, b = saved.get(key, "(absent)"), live.get(key, "(absent)")
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{d}" for d in config_differences(a, b)]
        elif a != b:
            out.append(f"{key}: {a!r} -> {b!r}")
    return out


_PRESETS: dict[str, dict[str, Any]] = {}


def register_preset(kind: str, name: str, config: Any) -> None:
    if not dataclasses.is_dataclass(config):
        raise ConfigError(
            f"preset {kind}/{name} must be a dataclass instance, got {type(config).__name__}"
        )
    _PRESETS.setdefault(kind, {})[name] = config


def preset_names(kind: str) -> tuple[str, ...]:
    return tuple(_PRESETS.get(kind, {}))


def get_preset(kind: str, name: str) -> Any:
    if kind not in _PRESETS:
        raise ConfigError(
            f"no presets of kind {kind!r}; known kinds: {', '.join(sorted(_PRESETS))}"
        )
    if name not in _PRESETS[kind]:
        raise ConfigError(
            f"unknown {kind} preset {name!r}; choose one of {', '.join(_PRESETS[kind])}"
        )
    return _PRESETS[kind][name]


# --- parsing and overrides
def parse_value(text: str, tp, *, where: str) -> Any:
    """Parse command-line text into `tp` (int, float, bool, str, Literal, tuple[...], X | None)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if text.lower() in ("none", "null") and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return parse_value(text, arg, where=where)
            except ConfigError:
                continue
        kinds = " or ".join(_describe(a) for a in args if a is not type(None))
        none = " (or none)" if type(None) in args else ""
        raise ConfigError(f"{where}: cannot read {text!r} as {kinds}{none}")
    if origin is Literal:
        for choice in args:
            if str(choice) == text:
                return choice
        raise ConfigError(f"{where}: {text!r} is not valid; expected {_describe(tp)}")
    if origin is tuple:
        items = [s for s in text.strip("()[] ").split(",") if s.strip()]
        item_type = args[0] if args else str
        return tuple(parse_value(s.strip(), item_type, where=where) for s in items)
    if tp is bool:
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where}: {text!r} is not a bool (true/false)")
    if tp in (int, float):
        try:
            return tp(text)
        except ValueError:
            raise ConfigError(f"{where}: {text!r} is not a valid {tp.__name__}") from None
    if tp is str:
        return text
    raise ConfigError(f"{where}: fields of type {tp} cannot be set from the command line")


def key_value_pairs(argv, keys, *, doc: str = ""):
    """Split CLI arguments into (key, text) pairs, refusing anything but key=value with a known
    key; `-h`/`--help` prints `doc` and exits."""
    for item in argv:
        if item in ("-h", "--help"):
            print(doc)
            sys.exit(0)
        key, sep, text = item.partition("=")
        if not sep or key not in keys:
            raise ConfigError(
                f"argument {item!r}: expected key=value with key in {', '.join(keys)}"
            )
        yield key, text


def _check_value(value: Any, tp, *, where: str) -> Any:
    """Type-check a value coming from JSON (ints accepted for floats, lists for tuples)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _check_value(value, arg, where=where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{where}: None not allowed")
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not valid; expected {_describe(tp)}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        return tuple(_check_value(v, args[0] if args else Any, where=where) for v in value)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where=where) if isinstance(value, dict) else value
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp in (int, float, str, bool) and not (
        isinstance(value, tp) and not (tp is int and isinstance(value, bool))
    ):
        raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}")
    return value


def _field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def apply_overrides(config: T, overrides: list[str] | tuple[str, ...]) -> T:
    """Return a copy of `config` with each `key=value` (dotted keys for nested configs) applied.

    All overrides of one (nested) config are applied together and validated once, so fields
    that must change together can (`model.downsample=4 model.channel_mult=[1,2,4]`); a key
    given twice takes its last value."""
    tree: dict = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value")
        key, text = (part.strip() for part in item.split("=", 1))
        *parents, leaf = key.split(".")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {key!r} conflicts with an override of its parent")
        if isinstance(node.get(leaf), dict):
            raise ConfigError(f"override {key!r} conflicts with an override of one of its fields")
        node[leaf] = text
    return _apply_tree(config, tree, "")


def _apply_tree(config, tree: dict, prefix: str):
    cls = type(config)
    changes = {}
    for name, sub in tree.items():
        full_key = prefix + name
        if name not in _field_names(cls):
            raise ConfigError(
                f"unknown config key {full_key!r} for {cls.__name__}; valid keys: "
                f"{', '.join(_field_names(cls))}"
            )
        if isinstance(sub, dict):
            child = getattr(config, name)
            if not dataclasses.is_dataclass(child):
                raise ConfigError(f"{full_key!r}: {cls.__name__}.{name} is not a nested config")
            changes[name] = _apply_tree(child, sub, full_key + ".")
        else:
            changes[name] = parse_value(sub, _type_hints(cls)[name], where=f"{cls.__name__}.{name}")
    try:
        return dataclasses.replace(config, **changes)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        given = ", ".join(f"{k}={v}" for k, v in tree.items() if not isinstance(v, dict))
        raise ConfigError(f"{prefix}{given}: {e}") from e


def to_dict(config: Any) -> dict:
    """JSON-ready dict (tuples become lists)."""
    return dataclasses.asdict(config)


def from_dict(cls: type[T], data: dict, *, where: str | None = None) -> T:
    """Build `cls` from a dict, rejecting unknown keys and wrong types by name."""
    where = where or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    names, hints = _field_names(cls), _type_hints(cls)
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(names)}"
        )
    values = {k: _check_value(v, hints[k], where=f"{where}.{k}") for k, v in data.items()}
    return cls(**values)


def describe_fields(config, prefix: str = "") -> str:
    """`key=default  (type)` per field of a (nested) config, each with its help: the field's
    `metadata["help"]`, else the comment its source gives (the lines above the field and the
    one beside it); nested configs' fields as `parent.key`. The `-h` text of the commands."""
    lines, comments = [], {}
    for cls in reversed(type(config).__mro__):  # a subclass's comment wins over its base's
        if dataclasses.is_dataclass(cls):
            comments.update(_field_comments(cls))
    hints = _type_hints(type(config))
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            lines.append(describe_fields(value, f"{prefix}{f.name}."))
            continue
        lines.append(f"{prefix}{f.name}={_format_default(value)}  ({_type_name(hints[f.name])})")
        text = f.metadata.get("help") or comments.get(f.name)
        if text:
            lines += textwrap.wrap(text, 96, initial_indent="    ", subsequent_indent="    ")
    return "\n".join(lines)


def _type_name(tp) -> str:
    if typing.get_origin(tp) is Literal:
        return _describe(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if typing.get_args(tp):
        return str(tp).replace("typing.", "")
    return "None" if tp is type(None) else getattr(tp, "__name__", str(tp))


def _format_default(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return "[" + ",".join(str(v) for v in value) + "]"
    return str(value)


@functools.cache
def _field_comments(cls) -> dict[str, str]:
    """{field: its source comment} for the fields that have one; {} where the source can't be
    read or parsed (an installed zip, a class built at run time)."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
        body = ast.parse(source).body[0].body
        tokens = list(tokenize.generate_tokens(io.StringIO(source).readline))
    except (OSError, TypeError, SyntaxError, tokenize.TokenError):
        return {}
    code_lines = {t.start[0] for t in tokens if t.type not in _NON_CODE}
    comment_of = {
        t.start[0]: t.string.lstrip("#").strip() for t in tokens if t.type == tokenize.COMMENT
    }
    out = {}
    for node in body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        above, row = [], node.lineno - 1  # comment-only lines just above, up to anything else
        while row in comment_of and row not in code_lines:
            above.insert(0, comment_of[row])
            row -= 1
        beside = [comment_of[r] for r in range(node.lineno, node.end_lineno + 1) if r in comment_of]
        text = " ".join(part for part in (*above, *beside) if part)
        if text:
            out[node.target.id] = text
    return out


# Tokens that do not make a line a line of code (a comment-only line has just these).
_NON_CODE = (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)
