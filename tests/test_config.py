import dataclasses

import jax
import pytest

from gr2jax.config import (
    ConfigError,
    TransformerConfig,
    apply_overrides,
    describe_fields,
    from_dict,
    get_preset,
    preset_names,
    to_dict,
)


@dataclasses.dataclass(frozen=True)
class _Train:
    lr: float = 1e-3
    steps: int = 10
    name: str = "run"
    shuffle: bool = True
    views: tuple[str, ...] = ("static", "wrist")
    resume: str | None = None
    model: TransformerConfig = TransformerConfig()


def test_presets_exist_and_unknown_is_listed():
    import gr2jax.model.config  # noqa: F401  (registers the gr2 presets)

    assert preset_names("gr2") == ("tiny", "XS", "S", "B", "L", "XL")
    assert get_preset("gr2", "B").width == 768
    with pytest.raises(ConfigError, match="choose one of tiny, XS, S, B, L, XL"):
        get_preset("gr2", "M")
    with pytest.raises(ConfigError, match="known kinds"):
        get_preset("nothing", "S")


def test_overrides_parse_types_and_nested_keys():
    cfg = apply_overrides(
        _Train(),
        [
            "lr=3e-4",
            "steps=5",
            "shuffle=false",
            "views=static",
            "resume=runs/a",
            "model.width=128",
            "model.attention=cudnn",
        ],
    )
    assert cfg.lr == 3e-4 and cfg.steps == 5 and cfg.shuffle is False and cfg.views == ("static",)
    assert cfg.resume == "runs/a" and cfg.model.width == 128 and cfg.model.attention == "cudnn"
    assert apply_overrides(cfg, ["resume=none"]).resume is None
    hash(cfg)  # usable as a jit static argument
    jax.jit(lambda x, c: x * c.steps, static_argnums=1)(1.0, cfg)


def test_bad_overrides_name_the_problem():
    with pytest.raises(ConfigError, match="unknown config key 'lrr'.*valid keys: lr, steps"):
        apply_overrides(_Train(), ["lrr=1"])
    with pytest.raises(ConfigError, match="'ten' is not a valid int"):
        apply_overrides(_Train(), ["steps=ten"])
    with pytest.raises(ConfigError, match="expected one of 'xla', 'cudnn'"):
        apply_overrides(_Train(), ["model.attention=flash"])
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides(_Train(), ["steps"])
    with pytest.raises(ConfigError, match="divisible by heads"):
        apply_overrides(_Train(), ["model.heads=3"])
    with pytest.raises(ConfigError, match="scan_unroll must be >= 0"):
        apply_overrides(_Train(), ["model.scan_unroll=-2"])
    with pytest.raises(ConfigError, match="expected one of 'loop', 'batched'"):
        apply_overrides(_Train(), ["model.step_attention=fused"])
    # built in code rather than parsed: dataclasses.replace and the constructor check too
    with pytest.raises(ConfigError, match="TransformerConfig.dtype: 'fp8' is not valid"):
        dataclasses.replace(TransformerConfig(), dtype="fp8")
    with pytest.raises(ConfigError, match="TransformerConfig.remat: 'all' is not valid"):
        TransformerConfig(remat="all")


def test_fields_that_change_together_are_validated_once():
    import gr2jax.tokenizer.config  # noqa: F401  (registers the tokenizer presets)

    cfg = get_preset("tokenizer_train", "f8")  # 8x8 codes: downsample 8, four levels
    # downsample and channel_mult must agree: applied one by one, either order is invalid.
    for order in (
        ["model.channel_mult=[1,2,4]", "model.downsample=4"],
        ["model.downsample=4", "model.channel_mult=[1,2,4]"],
    ):
        got = apply_overrides(cfg, order)
        assert (got.model.downsample, got.model.channel_mult) == (4, (1, 2, 4))
    with pytest.raises(ConfigError, match="has 4 entries but downsample=4 needs 3"):
        apply_overrides(cfg, ["model.downsample=4"])
    assert apply_overrides(_Train(), ["steps=5", "steps=7"]).steps == 7  # the last one wins
    with pytest.raises(ConfigError, match="conflicts with an override of one of its fields"):
        apply_overrides(_Train(), ["model.width=128", "model=x"])
    with pytest.raises(ConfigError, match="unknown config key 'model.widht'"):
        apply_overrides(_Train(), ["model.widht=128"])


def test_weight_config_drops_only_the_execution_fields():
    import gr2jax.model  # noqa: F401  (registers the gr2 presets)
    from gr2jax.config import EXECUTION_FIELDS, weight_config

    base = to_dict(get_preset("gr2", "B"))
    old = weight_config(base)
    assert set(base["backbone"]) - set(old["backbone"]) == set(EXECUTION_FIELDS)
    fast = dict(base, backbone=dict(base["backbone"], remat="dots", scan_unroll=13))
    del fast["backbone"]["step_attention"]  # as saved before the field existed
    assert weight_config(fast) == old
    deeper = dict(base, backbone=dict(base["backbone"], depth=14))
    assert weight_config(deeper) != old
    assert weight_config(None) is None


def test_dict_round_trip_and_validation():
    cfg = apply_overrides(_Train(), ["model.depth=3"])
    assert from_dict(_Train, to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="unknown key.*bogus"):
        from_dict(TransformerConfig, {"bogus": 1})
    with pytest.raises(ConfigError, match="TransformerConfig.depth: expected int"):
        from_dict(TransformerConfig, {"depth": "2"})


@dataclasses.dataclass(frozen=True)
class _Commented:
    # Two lines above
    # the field.
    steps: int = 10  # and one beside
    views: tuple[str, ...] = ("static", "wrist")
    model: TransformerConfig = TransformerConfig()


@dataclasses.dataclass(frozen=True)
class _Redefined(_Commented):
    steps: int = 20  # a subclass's own default, no comment of its own above
    colour: str = "#fff"  # a '#' in the default is not the comment


def test_describe_fields_gives_defaults_types_and_help():
    """-h's text: key=default (type), the field's metadata help or else its source comments,
    nested configs' fields under their parent's name."""
    lines = describe_fields(_Commented()).splitlines()
    assert lines[:4] == [
        "steps=10  (int)",
        "    Two lines above the field. and one beside",
        "views=[static,wrist]  (tuple[str, ...])",
        "model.depth=2  (int)",
    ]
    assert "model.attention=xla  (one of 'xla', 'cudnn')" in lines
    assert len([x for x in lines if x.startswith("model.")]) == len(
        dataclasses.fields(TransformerConfig)
    )
    lines = describe_fields(_Redefined()).splitlines()
    assert lines[:2] == [
        "steps=20  (int)",
        "    a subclass's own default, no comment of its own above",
    ]
    assert lines[-2:] == ["colour=#fff  (str)", "    a '#' in the default is not the comment"]

    @dataclasses.dataclass(frozen=True)
    class _WithHelp:
        seed: int | None = dataclasses.field(default=None, metadata={"help": "from metadata"})

    assert describe_fields(_WithHelp()).splitlines() == [
        "seed=None  (int | None)",
        "    from metadata",
    ]
