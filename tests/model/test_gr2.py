"""GR-2 model: mask, causality, shapes per preset, losses falling on tiny overfits, transfer."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gr2jax import optim
from gr2jax.config import ConfigError, TransformerConfig, get_preset
from gr2jax.model import (
    PRESET_TARGETS,
    GR2Config,
    count_params,
    finetune_loss,
    init_params,
    make_layout,
    predict_actions,
    predict_frames,
    pretrain_loss,
    render_mask,
    transfer_pretrained,
)
from gr2jax.model.gr2 import embed_window, forward, patch_codes, unpatch_codes, video_logits
from gr2jax.model.layout import ACTION_QUERY, FRAME_QUERY, IMAGE, Layout

# One compile per (config, layout, shapes), shared by the tests below: op by op, a forward
# pass of even this tiny model took seconds on a 2-core CPU.
jit_forward = jax.jit(forward, static_argnums=(1, 3))

CFG = GR2Config(
    backbone=TransformerConfig(depth=2, width=32, heads=4),
    grid=2,
    codebook_size=16,
    history=3,
    chunk=3,
    latent_dim=4,
    cvae_width=16,
    cvae_depth=1,
    cvae_heads=2,
    text_dim=8,
)


def _batch(cfg=CFG, b=4, seed=0):
    rng = np.random.default_rng(seed)
    t, v, n, k = cfg.history, len(cfg.views), cfg.codes_per_view, cfg.chunk
    codes = rng.integers(0, cfg.codebook_size, (b, t, v, n))
    return {
        "text": rng.normal(size=(b, cfg.text_dim)).astype(np.float32),
        "codes": codes,
        "step_mask": np.ones((b, t), bool),
        "target_codes": (codes + 1) % cfg.codebook_size,  # a learnable rule
        "target_mask": np.ones((b, t), bool),
        "state": np.concatenate(
            [rng.normal(size=(b, t, 6)), np.sign(rng.normal(size=(b, t, 1)))], -1
        ).astype(np.float32),
        "actions": np.concatenate(
            [rng.normal(size=(b, t, k, 6)) * 0.5, np.sign(rng.normal(size=(b, t, k, 1)))], -1
        ).astype(np.float32),
        "action_mask": np.ones((b, t, k), bool),
    }


def test_mask_small_case_is_the_timestep_block_pattern():
    layout = Layout(
        history=2, views=1, tokens_per_view=2, with_state=True, with_action=True, with_frames=True
    )
    text = render_mask(layout)
    print(text)
    # Per step: L S I I A F F (7 tokens); 2 steps.
    expected = "\n".join(
        [
            "  L0 ####..........",
            "  S0 ####..........",
            "  I0 ####..........",
            "  I0 ####..........",
            "  A0 ####..........",
            "  F0 ####..........",
            "  F0 ####..........",
            "  L1 ####...####...",
            "  S1 ####...####...",
            "  I1 ####...####...",
            "  I1 ####...####...",
            "  A1 ####...####...",
            "  F1 ####...####...",
            "  F1 ####...####...",
        ]
    )
    assert text == expected
    mask = layout.mask()
    assert not mask[:, layout.token_is_query()].any(), "no token may attend to a query"


def test_changing_a_future_frame_does_not_change_past_outputs():
    params = init_params(jax.random.key(0), CFG)
    batch = _batch()
    layout = make_layout(CFG, finetune=True)
    h0 = jit_forward(params, CFG, batch, layout)
    changed = dict(batch, codes=batch["codes"].copy())
    changed["codes"][:, 2] = (changed["codes"][:, 2] + 3) % CFG.codebook_size
    h1 = jit_forward(params, CFG, changed, layout)
    np.testing.assert_allclose(h0[:, :2], h1[:, :2], atol=1e-6)
    assert not np.allclose(h0[:, 2], h1[:, 2])


def test_frame_queries_do_not_change_action_outputs():
    params = init_params(jax.random.key(1), CFG)
    batch = _batch()
    full = make_layout(CFG, finetune=True)
    lean = make_layout(CFG, finetune=True, frames=False)
    a_full = jit_forward(params, CFG, batch, full)[:, :, full.slot(ACTION_QUERY)[0]]
    a_lean = jit_forward(params, CFG, batch, lean)[:, :, lean.slot(ACTION_QUERY)[0]]
    np.testing.assert_allclose(a_full, a_lean, atol=1e-5)


def test_padded_history_steps_do_not_leak():
    params = init_params(jax.random.key(2), CFG)
    batch = _batch()
    batch["step_mask"][:, 0] = False
    other = dict(batch, codes=batch["codes"].copy())
    other["codes"][:, 0] = (other["codes"][:, 0] + 5) % CFG.codebook_size
    layout = make_layout(CFG, finetune=True)
    np.testing.assert_allclose(
        jit_forward(params, CFG, batch, layout)[:, 1:],
        jit_forward(params, CFG, other, layout)[:, 1:],
        atol=1e-6,
    )


@pytest.mark.parametrize("name", ["tiny", "XS", "S", "B", "L", "XL"])
def test_preset_parameter_counts_and_shapes_without_allocation(name):
    cfg = get_preset("gr2", name)
    shapes = jax.eval_shape(lambda k: init_params(k, cfg), jax.random.key(0))
    assert abs(count_params(shapes) / PRESET_TARGETS[name] - 1) < 0.05
    batch = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), _batch(cfg, b=2))
    out = jax.eval_shape(
        lambda p, b: video_logits(
            p,
            cfg,
            forward(p, cfg, b, make_layout(cfg, finetune=True)),
            make_layout(cfg, finetune=True),
        ),
        shapes,
        batch,
    )
    assert out.shape == (2, cfg.history, 2, cfg.codes_per_view, cfg.codebook_size)
    acts = jax.eval_shape(lambda p, b: predict_actions(p, cfg, b, b["text"]), shapes, batch)
    assert acts.shape == (2, cfg.chunk, 7)


def _per_view_copy(params, cfg):
    """Per-view-code parameters that hold the shared model's tables in every view's slot."""
    v = len(cfg.views)
    out = dict(params)
    out["code_embed"] = {"table": jnp.tile(params["code_embed"]["table"], (v, 1))}
    out["video_head"] = jax.tree.map(lambda x: jnp.stack([x] * v), params["video_head"])
    return out


def test_per_view_codes_embed_and_predict_each_view_with_its_own_tables():
    per_view = dataclasses.replace(CFG, per_view_codes=True)
    v, c, d = len(CFG.views), CFG.codebook_size, CFG.width
    params = init_params(jax.random.key(9), per_view, finetune=False)
    assert params["code_embed"]["table"].shape == (v * c, d)
    assert params["video_head"]["w"].shape == (v, d, c)
    assert params["video_head"]["b"].shape == (v, c)
    layout = make_layout(CFG, finetune=False)
    batch = _batch()
    logits = jax.jit(
        lambda p, b, cfg: video_logits(p, cfg, forward(p, cfg, b, layout), layout),
        static_argnums=2,
    )
    # The same tables in every slot: the shared model, exactly.
    shared = init_params(jax.random.key(10), CFG, finetune=False)
    np.testing.assert_allclose(
        logits(_per_view_copy(shared, CFG), batch, per_view),
        logits(shared, batch, CFG),
        atol=1e-5,
    )
    # The wrist view's code k reads row C + k, and its logits come from head 1 alone.
    base = logits(params, batch, per_view)
    wrist_rows = params["code_embed"]["table"].at[c:].add(1.0)
    moved = logits(dict(params, code_embed={"table": wrist_rows}), batch, per_view)
    assert not np.allclose(moved, base)
    static_only = dict(batch, codes=batch["codes"].copy())
    static_only["codes"][:, :, 1] = 0  # every wrist code the same: rows C + 0 only
    unused = params["code_embed"]["table"].at[c + 1 :].add(1.0)  # rows no code reads now
    np.testing.assert_allclose(
        logits(dict(params, code_embed={"table": unused}), static_only, per_view),
        logits(params, static_only, per_view),
        atol=1e-6,
    )
    head = dict(params["video_head"], w=params["video_head"]["w"].at[1].add(1.0))
    other = logits(dict(params, video_head=head), batch, per_view)
    np.testing.assert_allclose(other[:, :, 0], base[:, :, 0], atol=1e-6)
    assert not np.allclose(other[:, :, 1], base[:, :, 1])


# grid 4 in 2 x 2 blocks: the same 2 x 2 image tokens per view as CFG, each carrying 4 codes.
PATCHED = dataclasses.replace(CFG, grid=4, code_patch=2)


def test_patch_codes_takes_each_tokens_block_row_major_and_unpatch_inverts_it():
    g, p = PATCHED.grid, PATCHED.code_patch
    codes = np.arange(3 * g * g).reshape(3, g * g)  # [R, N]: code id = its grid position
    blocks = np.asarray(patch_codes(jnp.asarray(codes), PATCHED))
    assert blocks.shape == (3, (g // p) ** 2, p * p)
    for r in range(g):
        for c in range(g):
            token, within = (r // p) * (g // p) + c // p, (r % p) * p + c % p
            np.testing.assert_array_equal(blocks[:, token, within], codes[:, r * g + c])
    # unpatch carries a trailing axis (logits over the codebook) back to each code's place.
    np.testing.assert_array_equal(
        np.asarray(unpatch_codes(blocks[..., None], PATCHED))[..., 0], codes
    )
    logits = np.random.default_rng(0).normal(size=(3, (g // p) ** 2, p * p, 5)).astype(np.float32)
    back = np.asarray(unpatch_codes(jnp.asarray(logits), PATCHED))  # [R, N, 5]
    for k in range(5):
        np.testing.assert_array_equal(
            np.asarray(patch_codes(jnp.asarray(back[..., k]), PATCHED)), logits[..., k]
        )


@pytest.mark.parametrize("per_view", [False, True])
def test_a_patched_token_embeds_its_blocks_codes_and_its_query_predicts_them(per_view):
    """Against a hand-written reference: image token (view v, block k) is the sum of table row
    ((v * P) + j) * C + code over the P codes j of its block (v = 0 with shared tables) plus
    its position; code (r, c)'s logits are slice j of its block's frame-query head output."""
    cfg = dataclasses.replace(PATCHED, per_view_codes=per_view)
    p_codes, c, g, d = cfg.code_patch**2, cfg.codebook_size, cfg.grid, cfg.width
    v, n = len(cfg.views), cfg.tokens_per_view
    params = init_params(jax.random.key(11), cfg, finetune=False)
    tables = v if per_view else 1
    assert params["code_embed"]["table"].shape == (tables * p_codes * c, d)
    assert params["row_embed"]["table"].shape == (cfg.token_grid, d)
    layout = make_layout(cfg, finetune=False)
    assert layout.step_len == make_layout(CFG, finetune=False).step_len  # tokens as grid 2
    batch = _batch(cfg, b=2)
    tokens = np.asarray(embed_window(params, cfg, batch, layout))
    tokens = tokens.reshape(2, cfg.history, layout.step_len, d)
    image = tokens[:, :, layout.slot(IMAGE)].reshape(2, cfg.history, v, n, d)
    no_codes = dict(params, code_embed={"table": jnp.zeros_like(params["code_embed"]["table"])})
    rest = np.asarray(embed_window(no_codes, cfg, batch, layout))  # position, type, time
    rest = rest.reshape(2, cfg.history, layout.step_len, d)[:, :, layout.slot(IMAGE)]
    table = np.asarray(params["code_embed"]["table"])
    want = rest.reshape(image.shape).copy()
    blocks = np.asarray(patch_codes(jnp.asarray(batch["codes"]), cfg))  # [B, T, V, n, P]
    for view in range(v):
        for j in range(p_codes):
            offset = ((view if per_view else 0) * p_codes + j) * c
            want[:, :, view] += table[offset + blocks[:, :, view, :, j]]
    np.testing.assert_allclose(image, want, atol=1e-6)

    hidden = jax.random.normal(jax.random.key(12), (2, cfg.history, layout.step_len, d))
    logits = np.asarray(video_logits(params, cfg, hidden, layout))
    assert logits.shape == (2, cfg.history, v, cfg.codes_per_view, c)
    q = np.asarray(hidden)[:, :, layout.slot(FRAME_QUERY)].reshape(2, cfg.history, v, n, d)
    w, b = np.asarray(params["video_head"]["w"]), np.asarray(params["video_head"]["b"])
    for view in range(v):
        wv, bv = (w[view], b[view]) if per_view else (w, b)
        for r in range(g):
            for col in range(g):
                token = (r // 2) * cfg.token_grid + col // 2
                j = (r % 2) * 2 + col % 2
                ref = q[:, :, view, token] @ wv[:, j * c : (j + 1) * c] + bv[j * c : (j + 1) * c]
                np.testing.assert_allclose(logits[:, :, view, r * g + col], ref, atol=1e-5)


@pytest.mark.parametrize("per_view", [False, True])
def test_bf16_heads_accumulate_and_return_fp32(per_view):
    """Under bf16 compute the video logits and the cVAE outputs come back in fp32 from bf16
    operands (design.md: logits and losses in fp32): equal to the products of the bf16-rounded
    operands summed in fp32, where a bf16 result is rounded to 8 mantissa bits."""
    from gr2jax.model.cvae import decode_actions

    cfg = dataclasses.replace(CFG, per_view_codes=per_view)
    params = init_params(jax.random.key(3), cfg, finetune=True)
    params = jax.tree.map(lambda x: x * 8.0, params)  # logits of a few units: visible rounding
    layout = make_layout(cfg, finetune=False)
    d, v, n = cfg.width, len(cfg.views), cfg.tokens_per_view
    hidden = jax.random.normal(jax.random.key(4), (2, cfg.history, layout.step_len, d))
    logits = video_logits(params, cfg, hidden.astype(jnp.bfloat16), layout)
    assert logits.dtype == jnp.float32
    bf = lambda x: np.asarray(jnp.asarray(x).astype(jnp.bfloat16).astype(jnp.float32))  # noqa: E731
    q = bf(hidden)[:, :, layout.slot(FRAME_QUERY)].reshape(2, cfg.history, v, n, d)
    w, b = bf(params["video_head"]["w"]), np.asarray(params["video_head"]["b"])
    want = np.stack(
        [q[:, :, i] @ (w[i] if per_view else w) + (b[i] if per_view else b) for i in range(v)], 2
    )
    np.testing.assert_allclose(np.asarray(logits), want, rtol=1e-5, atol=1e-5)
    assert np.abs(bf(want) - want).max() > 1e-3  # a bf16 result would have failed above

    ctx = jax.random.normal(jax.random.key(5), (3, d)).astype(jnp.bfloat16)
    z = jnp.zeros((3, cfg.latent_dim), jnp.bfloat16)
    arm, grip = decode_actions(params["action_head"], cfg, ctx, z, dtype=jnp.bfloat16)
    assert arm.dtype == grip.dtype == jnp.float32


def test_cvae_posterior_ignores_padded_chunk_actions():
    """The posterior encoder masks chunk steps past the episode end as keys (ACT's is_pad): new
    values there leave (mu, logvar) unchanged, a new real action changes them."""
    from gr2jax.model.cvae import encode_posterior

    params = init_params(jax.random.key(6), CFG, finetune=True)["action_head"]
    rng = np.random.default_rng(6)
    ctx = jnp.asarray(rng.normal(size=(4, CFG.width)), jnp.float32)
    acts = rng.normal(size=(4, CFG.chunk, 7)).astype(np.float32)
    real = np.arange(CFG.chunk)[None, :] < np.array([3, 2, 1, 0])[:, None]  # last: none real
    posterior = jax.jit(functools.partial(encode_posterior, cfg=CFG))
    base = posterior(params, ctx=ctx, actions=jnp.asarray(acts), action_mask=real)
    other = np.where(real[..., None], acts, acts + 5.0)  # only the padded steps change
    moved = posterior(params, ctx=ctx, actions=jnp.asarray(other), action_mask=real)
    for a, b in zip(base, moved, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
        assert np.isfinite(np.asarray(a)).all()  # a chunk with no real action: still defined
    acts[0, 0] += 1.0  # a real action
    changed = posterior(params, ctx=ctx, actions=jnp.asarray(acts), action_mask=real)
    assert np.abs(np.asarray(changed[0])[0] - np.asarray(base[0])[0]).max() > 1e-4


def test_code_patch_must_divide_the_grid():
    with pytest.raises(ConfigError, match="grid=4 is not divisible by code_patch=3"):
        dataclasses.replace(CFG, grid=4, code_patch=3)


def _overfit(loss_fn, params, steps=60, lr=3e-3, cfg=CFG):
    opt = optim.adamw(lr)
    state = opt.init(params)
    batch = jax.tree.map(jnp.asarray, _batch(cfg))

    @jax.jit
    def step(params, state, key):
        (loss, _), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, cfg, batch, key)
        updates, state = opt.update(grads, state, params)
        return optim.apply_updates(params, updates), state, loss

    losses = []
    for i in range(steps):
        params, state, loss = step(params, state, jax.random.key(i))
        losses.append(float(loss))
    return params, losses


def test_pretrain_loss_falls_on_tiny_overfit():
    params = init_params(jax.random.key(3), CFG, finetune=False)
    assert "action_head" not in params and "state" not in params
    _, losses = _overfit(pretrain_loss, params)
    assert losses[-1] < 0.3 * losses[0], losses[::10]


def test_a_patched_model_learns_every_code_of_its_blocks():
    """Four codes per token, each predicted from the one query: the overfit still drives the
    loss down (the target rule is per code, so no code of a block can be guessed from another)."""
    params = init_params(jax.random.key(3), PATCHED, finetune=False)
    _, losses = _overfit(pretrain_loss, params, cfg=PATCHED)
    assert losses[-1] < 0.3 * losses[0], losses[::10]


def test_finetune_loss_falls_and_actions_are_predicted():
    params = init_params(jax.random.key(4), CFG)
    params, losses = _overfit(finetune_loss, params, steps=80)
    assert losses[-1] < 0.5 * losses[0], losses[::10]
    batch = _batch()
    obs = {k: batch[k] for k in ("codes", "state", "step_mask")}
    acts = predict_actions(params, CFG, obs, batch["text"])
    assert acts.shape == (4, CFG.chunk, 7)
    assert set(np.unique(acts[..., -1])) <= {-1.0, 1.0}


def test_state_in_action_head_adds_a_decoder_token_that_reads_the_state():
    """Off (the reference): no state parameters in the head and decode_actions ignores the
    state. On: one more decoder token, the state reaches the gripper logit directly, the
    finetune loss trains it, and decode_actions refuses to run without the state."""
    from gr2jax.model.cvae import decode_actions

    off = init_params(jax.random.key(7), CFG)["action_head"]["decoder"]
    assert "state_in" not in off and off["queries"].shape[0] == CFG.chunk + 2
    on_cfg = dataclasses.replace(CFG, state_in_action_head=True)
    params = init_params(jax.random.key(7), on_cfg)
    dec = params["action_head"]["decoder"]
    assert dec["state_in"]["w"].shape == (7, CFG.cvae_width)
    assert dec["queries"].shape[0] == CFG.chunk + 3

    rng = np.random.default_rng(7)
    ctx = jnp.asarray(rng.normal(size=(4, CFG.width)), jnp.float32)
    z = jnp.zeros((4, CFG.latent_dim))
    state = jnp.asarray(rng.normal(size=(4, 7)), jnp.float32)
    flipped = state.at[:, 6].multiply(-1.0)
    head = params["action_head"]
    _, g0 = decode_actions(head, on_cfg, ctx, z, state)
    _, g1 = decode_actions(head, on_cfg, ctx, z, flipped)
    assert float(jnp.max(jnp.abs(g1 - g0))) > 1e-4
    with pytest.raises(ValueError, match="needs the state"):
        decode_actions(head, on_cfg, ctx, z)
    ref = init_params(jax.random.key(7), CFG)["action_head"]
    np.testing.assert_array_equal(  # off: the state is not read
        decode_actions(ref, CFG, ctx, z, state)[1], decode_actions(ref, CFG, ctx, z, flipped)[1]
    )

    batch = jax.tree.map(jnp.asarray, _batch(on_cfg))
    grads = jax.grad(lambda p: finetune_loss(p, on_cfg, batch, jax.random.key(0))[0])(params)
    assert float(jnp.abs(grads["action_head"]["decoder"]["state_in"]["w"]).max()) > 0
    obs = {k: batch[k] for k in ("codes", "state", "step_mask")}
    assert predict_actions(params, on_cfg, obs, batch["text"]).shape == (4, CFG.chunk, 7)


def test_predict_frames_rolls_forward():
    params = init_params(jax.random.key(5), CFG, finetune=False)
    batch = _batch()
    obs = {"codes": batch["codes"], "step_mask": batch["step_mask"]}
    frames = predict_frames(params, CFG, obs, batch["text"], steps=3)
    assert frames.shape == (4, 3, 2, CFG.codes_per_view) and frames.dtype == jnp.int32
    assert int(frames.max()) < CFG.codebook_size
    # Reference roll, by hand: the greedy codes of the newest step's frame queries become the
    # newest observed step, the oldest step drops out, and the model is asked again.
    layout = make_layout(CFG, finetune=False)
    codes, mask, expected = np.asarray(obs["codes"]), np.asarray(obs["step_mask"]), []
    for _ in range(3):
        window = {
            "codes": jnp.asarray(codes),
            "step_mask": jnp.asarray(mask),
            "text": batch["text"],
        }
        logits = video_logits(params, CFG, forward(params, CFG, window, layout), layout)
        step = np.asarray(jnp.argmax(logits[:, -1], -1))
        expected.append(step)
        codes = np.concatenate([codes[:, 1:], step[:, None].astype(codes.dtype)], 1)
        mask = np.concatenate([mask[:, 1:], np.ones_like(mask[:, :1])], 1)
    np.testing.assert_array_equal(frames, np.stack(expected, 1))
    assert not np.array_equal(expected[0], expected[1])  # the roll moved: a real check


def test_transfer_keeps_every_pretrained_weight():
    pre = init_params(jax.random.key(6), CFG, finetune=False)
    fine = transfer_pretrained(init_params(jax.random.key(7), CFG), pre)
    for name in pre:
        for a, b in zip(jax.tree.leaves(pre[name]), jax.tree.leaves(fine[name]), strict=True):
            np.testing.assert_array_equal(a, b)
    assert "action_head" in fine
    other = GR2Config(
        backbone=TransformerConfig(depth=3, width=32, heads=4),
        grid=2,
        codebook_size=16,
        history=3,
        text_dim=8,
    )
    with pytest.raises(ValueError, match="backbone"):
        transfer_pretrained(init_params(jax.random.key(8), other), pre)


@pytest.mark.parametrize(
    ("align", "schedule"), [("right", "loop"), ("left", "loop"), ("right", "batched")]
)
def test_backbone_pattern_equals_the_dense_layout_mask(monkeypatch, align, schedule):
    """forward's StepCausal gives the outputs (and loss gradients) of the dense [B, 1, L, L]
    mask on every real step, for right-aligned (padding first) and left-aligned windows, under
    both kernel schedules."""
    import gr2jax.model.gr2 as gr2

    cfg = dataclasses.replace(
        CFG, backbone=dataclasses.replace(CFG.backbone, step_attention=schedule)
    )
    params = init_params(jax.random.key(5), cfg, finetune=True)
    batch = _batch(b=3)
    if align == "right":
        batch["step_mask"][0, :2] = False
        batch["step_mask"][1, :1] = False
    else:
        batch["step_mask"][0, 1:] = False
    layout = make_layout(cfg, finetune=True)

    def outputs_and_grads(params):  # jitted anew for each pattern: traced after the patch
        grads = jax.grad(lambda p: finetune_loss(p, cfg, batch, jax.random.key(0))[0])(params)
        return forward(params, cfg, batch, layout), grads

    fast, g_fast = jax.jit(outputs_and_grads)(params)
    monkeypatch.setattr(
        gr2, "attention_pattern", lambda layout, mask, schedule: gr2.attention_mask(layout, mask)
    )
    dense, g_dense = jax.jit(outputs_and_grads)(params)
    real = batch["step_mask"]
    np.testing.assert_allclose(np.asarray(fast)[real], np.asarray(dense)[real], atol=2e-5)
    for a, b in zip(jax.tree.leaves(g_fast), jax.tree.leaves(g_dense), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-6)
