"""Shapes and dtypes of encode / decode, gradients through the quantiser, config validation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gr2jax.config import ConfigError, apply_overrides, get_preset
from gr2jax.tokenizer import decode, encode, init_tokenizer, synthetic_frames
from gr2jax.tokenizer.config import TokenizerConfig
from gr2jax.tokenizer.losses import reconstruction_loss
from gr2jax.tokenizer.model import autoencode, frames_to_float

TINY = get_preset("tokenizer", "tiny")


def _norm(tree):
    return float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(tree)))


@pytest.mark.parametrize("quantizer", ["fsq", "vq"])
def test_encode_decode_shapes_and_dtypes(quantizer):
    cfg = dataclasses.replace(TINY, quantizer=quantizer)
    params = init_tokenizer(jax.random.PRNGKey(0), cfg)
    frames = synthetic_frames(6, size=32).reshape(2, 3, 32, 32, 3)
    codes = encode(params, jnp.asarray(frames), cfg)
    assert codes.shape == (2, 3, 4, 4) and codes.dtype == jnp.uint16
    assert int(codes.max()) < cfg.codebook_size
    out = decode(params, codes, cfg)
    assert out.shape == (2, 3, 32, 32, 3) and out.dtype == jnp.uint8
    out_f = decode(params, codes, cfg, output="float")
    assert out_f.dtype == jnp.float32 and 0.0 <= float(out_f.min()) <= float(out_f.max()) <= 1.0
    # the default 8x geometry: 64x64 frames -> 8x8 codes
    assert encode(params, jnp.zeros((1, 64, 64, 3), jnp.uint8), cfg).shape == (1, 8, 8)


@pytest.mark.parametrize("quantizer", ["fsq", "vq"])
def test_straight_through_gradient_reaches_the_encoder(quantizer):
    cfg = dataclasses.replace(TINY, quantizer=quantizer)
    ae = init_tokenizer(jax.random.PRNGKey(0), cfg)["shared"]
    x = frames_to_float(jnp.asarray(synthetic_frames(2, size=32)))

    def loss(ae):
        x_hat, _, aux = autoencode(ae, x, cfg)
        return reconstruction_loss(x_hat, x, l1=1.0, l2=1.0)[0]

    grads = jax.jit(jax.grad(loss))(ae)  # jitted: op by op, the conv backward took 4x longer
    assert _norm(grads["encoder"]["conv_in"]) > 0
    assert _norm(grads["encoder"]["conv_out"]) > 0
    assert _norm(grads["decoder"]) > 0


def test_a_shared_tokenizer_compiles_encode_once_for_all_views():
    from gr2jax.tokenizer import model

    params = init_tokenizer(jax.random.PRNGKey(0), TINY)
    frames = jnp.asarray(synthetic_frames(2, size=32))
    before = model._encode._cache_size()
    codes = {v: encode(params, frames, TINY, view=v) for v in ("static", "wrist", None)}
    assert model._encode._cache_size() == before + 1  # one compilation, not one per view
    np.testing.assert_array_equal(codes["static"], codes["wrist"])


def test_batched_encode_pads_chunks_to_powers_of_two_and_keeps_every_frame():
    from gr2jax.tokenizer.report import _call_size, decode_codes, encode_frames

    assert [_call_size(n, 256) for n in (1, 2, 3, 12, 128, 129, 256)] == [
        1,
        2,
        4,
        16,
        128,
        256,
        256,
    ]
    params = init_tokenizer(jax.random.PRNGKey(0), TINY)
    frames = synthetic_frames(7, size=32)  # chunks of 4 and 3 (padded to 4): one shape
    codes = encode_frames(params, frames, TINY, None, batch=4)
    np.testing.assert_array_equal(codes, np.asarray(encode(params, jnp.asarray(frames), TINY)))
    out = decode_codes(params, codes, TINY, None, batch=4)
    np.testing.assert_array_equal(out, np.asarray(decode(params, jnp.asarray(codes), TINY)))


def test_per_view_tokenizers_have_their_own_params_and_need_a_view():
    cfg = dataclasses.replace(TINY, views=("static", "gripper"), shared_views=False)
    params = init_tokenizer(jax.random.PRNGKey(0), cfg)
    assert set(params) == {"static", "gripper"}
    frames = jnp.asarray(synthetic_frames(2, size=32))
    a = encode(params, frames, cfg, view="static")
    b = encode(params, frames, cfg, view="gripper")
    assert a.shape == b.shape and not np.array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="one model per view"):
        encode(params, frames, cfg)


def test_frames_not_divisible_by_downsample_are_refused():
    params = init_tokenizer(jax.random.PRNGKey(0), TINY)
    with pytest.raises(ValueError, match="not divisible.*downsample=8"):
        encode(params, jnp.zeros((1, 36, 32, 3), jnp.uint8), TINY)


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError, match="channel_mult has 4 entries but downsample=16 needs 5"):
        TokenizerConfig(downsample=16)
    with pytest.raises(ConfigError, match="uint16"):
        TokenizerConfig(quantizer="vq", vq_codebook_size=70000)
    # load_tokenizer(dtype=) goes through dataclasses.replace, which the command line never checks
    with pytest.raises(ConfigError, match=r"TokenizerConfig.dtype: 'bf16' is not valid.*bfloat16"):
        dataclasses.replace(TINY, dtype="bf16")
    cfg = apply_overrides(
        get_preset("tokenizer_train", "default"), ["model.fsq_levels=8,8,8,5,5,5", "steps=10"]
    )
    assert cfg.model.codebook_size == 64000 and cfg.steps == 10
    assert get_preset("tokenizer", "default").codebook_size == 1000


@pytest.mark.parametrize(
    "override, message",
    [
        ("lr=0", "TokenizerTrainConfig.lr must be > 0, got 0.0"),  # trained silently before
        ("max_grad_norm=0", "max_grad_norm must be > 0"),  # would scale every gradient to 0
        ("adv_weight=-1", "adv_weight must be >= 0"),
        ("keep_checkpoints=0", "keep_checkpoints must be >= 1"),  # kept all of them before
        ("b2=1", r"b2 must be in \[0, 1\)"),
    ],
)
def test_training_values_are_refused_naming_the_field(override, message):
    with pytest.raises(ConfigError, match=message):
        apply_overrides(get_preset("tokenizer_train", "tiny"), [override])
    with pytest.raises(ConfigError, match="l1_weight and l2_weight are both 0"):
        apply_overrides(get_preset("tokenizer_train", "tiny"), ["l1_weight=0", "l2_weight=0"])


def test_default_preset_codes_a_64x64_frame_as_16x16_and_f8_as_8x8():
    f4, f8 = get_preset("tokenizer_train", "f4"), get_preset("tokenizer_train", "f8")
    default = get_preset("tokenizer_train", "default")
    # f4 and f8 differ from the default only in the model: the same steps, augmentation, loss
    # weights and optimiser
    assert dataclasses.replace(f8, model=default.model) == default
    assert dataclasses.replace(f4, model=default.model) == default
    assert dataclasses.replace(f8.model, downsample=4, channel_mult=(1, 2, 4)) == f4.model
    # the shipped tokenizer (checkpoints/tokenizer_default): f4 with a narrower coarsest level
    assert dataclasses.replace(f4.model, channel_mult=(1, 2, 2)) == default.model
    # the run that met issue 5's targets on an H100 (tokenizer_f4_h100_video_2048x120_8000steps)
    assert (default.steps, default.batch_size, default.max_frames) == (8000, 64, 60000)
    assert (default.l1_weight, default.l2_weight, default.augment_shift) == (1.0, 4.0, 4)
    frames = jax.ShapeDtypeStruct((2, 64, 64, 3), jnp.uint8)
    for cfg, side in ((default.model, 16), (f4.model, 16), (f8.model, 8)):
        params = jax.eval_shape(lambda k, c=cfg: init_tokenizer(k, c), jax.random.PRNGKey(0))
        codes = jax.eval_shape(lambda p, x, c=cfg: encode(p, x, c), params, frames)
        assert codes.shape == (2, side, side) and codes.dtype == jnp.uint16
        out = jax.eval_shape(lambda p, c_, c=cfg: decode(p, c_, c), params, codes)
        assert out.shape == (2, 64, 64, 3) and out.dtype == jnp.uint8


def test_the_lean_encoder_halves_the_encoders_flops_and_keeps_the_decoder():
    """`lean` = the default with one residual block per resolution in the encoder: the data
    engine encodes every live frame, and there the encoder is half a world-step's time."""
    from gr2jax.tokenizer.checkpoints import config_differences
    from gr2jax.tokenizer.model import encoder, init_encoder

    default, lean = get_preset("tokenizer", "default"), get_preset("tokenizer", "lean")
    assert dataclasses.replace(lean, encoder_res_blocks=0) == default
    x = jax.ShapeDtypeStruct((1, 64, 64, 3), jnp.float32)

    def gflop(cfg):
        params = jax.eval_shape(lambda: init_encoder(jax.random.PRNGKey(0), cfg))
        cost = jax.jit(lambda p, f: encoder(p, f, cfg)).lower(params, x).cost_analysis()
        return float((cost[0] if isinstance(cost, list) else cost)["flops"]) / 1e9

    full, half = gflop(default), gflop(lean)
    assert 2.8 < full < 3.2 and half < 0.6 * full  # 3.0 vs 1.6 GFLOP a 64x64 frame
    p_default = init_tokenizer(jax.random.PRNGKey(0), default)["shared"]
    p_lean = init_tokenizer(jax.random.PRNGKey(0), lean)["shared"]
    assert jax.tree.structure(p_lean["decoder"]) == jax.tree.structure(p_default["decoder"])
    assert len(p_lean["encoder"]["levels"][0]["blocks"]) == 1
    frames = jnp.zeros((2, 64, 64, 3), jnp.uint8)
    assert encode({"shared": p_lean}, frames, lean).shape == (2, 16, 16)
    # a checkpoint written before the field existed was the default's encoder
    saved = {k: v for k, v in dataclasses.asdict(default).items() if k != "encoder_res_blocks"}
    assert config_differences(saved, default) == []
    assert config_differences(saved, lean) == ["encoder_res_blocks: 0 -> 1"]
    with pytest.raises(ConfigError, match="encoder_res_blocks must be >= 0"):
        dataclasses.replace(default, encoder_res_blocks=-1)
