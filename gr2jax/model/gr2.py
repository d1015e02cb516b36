"""GR-2: a GPT-style causal transformer over text, state and image-code tokens, with a video
head (future-frame codes of every view) and a cVAE action-trajectory head.

Shapes: B batch, T history steps, V views, N = grid^2 codes per view, D width, C codebook,
k action chunk; n = (grid / code_patch)^2 image tokens per view, each carrying P = code_patch^2
codes (n = N with the default code_patch 1). A batch (numpy or jax arrays):

    text         [B, 384]        frozen MiniLM sentence embedding of the instruction
    codes        [B, T, V, N]    image codes of each history frame (int)
    step_mask    [B, T]          True for real steps (histories are right-aligned: the newest
                                 step is always T-1, missing older steps are padding)
    target_codes [B, T, V, N]    codes of the frame delta_t steps after each step    (video loss)
    target_mask  [B, T]          True where that future frame exists                 (video loss)
    state        [B, T, 7]       TCP xyz + euler (normalised) + gripper (+1 open / -1 closed)
    actions      [B, T, k, 7]    normalised relative arm actions + gripper (+1 / -1)  (action loss)
    action_mask  [B, T, k]       True where the action exists                         (action loss)

Pre-training uses text, codes, step_mask and targets only (no state/action tokens); fine-tuning
uses everything. Both share every backbone and image-token weight, so pre-trained weights move
to fine-tuning unchanged (`transfer_pretrained`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax import nn
from gr2jax.model import cvae
from gr2jax.model.config import GR2Config
from gr2jax.model.layout import (
    ACTION_QUERY,
    FRAME_QUERY,
    IMAGE,
    LANG,
    STATE,
    Layout,
)

DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float16": jnp.float16}


def compute_dtype(cfg: GR2Config):
    return DTYPES[cfg.backbone.dtype]


def make_layout(cfg: GR2Config, *, finetune: bool, frames: bool = True) -> Layout:
    return Layout(
        history=cfg.history,
        views=len(cfg.views),
        tokens_per_view=cfg.tokens_per_view,
        with_state=finetune,
        with_action=finetune,
        with_frames=frames,
    )


# --- parameters ----------------------------------------------------------------------------------
def init_params(key, cfg: GR2Config, *, finetune: bool = True) -> dict:
    """All trainable parameters (fp32). `finetune=False` gives the pre-training subset."""
    d = cfg.width
    keys = iter(jax.random.split(key, 16))
    emb = lambda shape: nn.truncated_normal(next(keys), shape, 0.02)  # noqa: E731
    params = {
        "text_proj": nn.init_dense(next(keys), cfg.text_dim, d),
        "code_embed": nn.init_embedding(next(keys), _code_vocab(cfg), d),
        "view_embed": {"table": emb((len(cfg.views), d))},
        "row_embed": {"table": emb((cfg.token_grid, d))},
        "col_embed": {"table": emb((cfg.token_grid, d))},
        "time_embed": {"table": emb((cfg.history, d))},
        "type_embed": {"table": emb((5, d))},
        "frame_query": {"table": emb((1, d))},
        "backbone": nn.init_stack(
            next(keys), cfg.backbone.depth, d, mlp_ratio=cfg.backbone.mlp_ratio
        ),
        "ln_f": nn.init_layernorm(d),
        "video_head": _init_video_head(next(keys), cfg),
    }
    if finetune:
        params["state"] = {
            "pose": nn.init_dense(next(keys), cfg.arm_dim, d),
            "gripper": nn.init_embedding(next(keys), 2, d),
            "fuse": nn.init_dense(next(keys), 2 * d, d),
        }
        params["action_head"] = cvae.init_cvae(next(keys), cfg)
    return params


def code_tables(cfg: GR2Config) -> int:
    """How many code vocabularies the model embeds and predicts: one per view or one shared."""
    return len(cfg.views) if cfg.per_view_codes else 1


def _codes_per_token(cfg: GR2Config) -> int:
    """P: codes one image token embeds and one frame query predicts."""
    return cfg.code_patch * cfg.code_patch


def _code_vocab(cfg: GR2Config) -> int:
    """Rows of the code embedding table: C per code table and position within a token's block
    (one token sums its P codes' rows, so each position needs its own rows to stay apart)."""
    return code_tables(cfg) * _codes_per_token(cfg) * cfg.codebook_size


def _init_video_head(key, cfg: GR2Config) -> dict:
    """{"w": [D, P * C], "b": [P * C]} shared by the views, or [V, D, P * C] / [V, P * C] with
    per-view codes: a frame query's logits for each of the P codes of its block."""
    out = _codes_per_token(cfg) * cfg.codebook_size
    if not cfg.per_view_codes:
        return nn.init_dense(key, cfg.width, out, std=0.02)
    keys = jax.random.split(key, len(cfg.views))
    return jax.vmap(lambda k: nn.init_dense(k, cfg.width, out, std=0.02))(keys)


def patch_codes(codes, cfg: GR2Config):
    """[..., N] codes (row-major grid x grid) -> [..., n, P]: the code_patch x code_patch block
    of each image token (tokens and the codes within a block both row-major)."""
    p, g = cfg.code_patch, cfg.token_grid
    lead = codes.shape[:-1]
    blocks = jnp.swapaxes(codes.reshape(*lead, g, p, g, p), -3, -2)  # [..., g, g, p, p]
    return blocks.reshape(*lead, g * g, p * p)


def unpatch_codes(x, cfg: GR2Config):
    """The inverse of `patch_codes` over the two axes before the last: [..., n, P, C] ->
    [..., N, C] (the last axis, e.g. logits over the codebook, rides along)."""
    p, g = cfg.code_patch, cfg.token_grid
    lead, last = x.shape[:-3], x.shape[-1]
    grid = jnp.swapaxes(x.reshape(*lead, g, g, p, p, last), -4, -3)  # [..., g, p, g, p, C]
    return grid.reshape(*lead, g * p * g * p, last)


def count_params(params) -> int:
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(params)))


def transfer_pretrained(finetune_params: dict, pretrained: dict) -> dict:
    """Fine-tuning parameters with every pre-trained weight copied in (shapes must match)."""
    out = dict(finetune_params)
    for name, sub in pretrained.items():
        if name not in out:
            raise ValueError(f"pre-trained parameter group {name!r} does not exist in the model")
        want = jax.tree_util.tree_map(jnp.shape, out[name])
        have = jax.tree_util.tree_map(jnp.shape, sub)
        if want != have:
            raise ValueError(
                f"pre-trained group {name!r} has shapes {have}, the model expects {want}"
            )
        out[name] = sub
    return out


# --- token embedding -----------------------------------------------------------------------------
def _image_position(params, cfg: GR2Config, dtype):
    """[V, n, D]: view embedding + 2-D (row + column) position embedding of each image token."""
    rows = jnp.repeat(params["row_embed"]["table"], cfg.token_grid, axis=0)
    cols = jnp.tile(params["col_embed"]["table"], (cfg.token_grid, 1))
    pos = (rows + cols)[None] + params["view_embed"]["table"][:, None]
    return pos.astype(dtype)


def _state_tokens(params, state, dtype):
    """state [B, T, 7] -> [B, T, D] (pose linear + gripper one-hot embedding, fused)."""
    pose = nn.dense(params["state"]["pose"], state[..., :-1], dtype=dtype)
    grip = nn.embedding(
        params["state"]["gripper"], (state[..., -1] > 0).astype(jnp.int32), dtype=dtype
    )
    return nn.dense(params["state"]["fuse"], jnp.concatenate([pose, grip], -1), dtype=dtype)


def embed_window(params, cfg: GR2Config, batch, layout: Layout):
    """Token embeddings of a window: [B, T * S, D] in the compute dtype."""
    dtype = compute_dtype(cfg)
    codes = batch["codes"]
    b, t = codes.shape[:2]
    d, v, n = cfg.width, len(cfg.views), cfg.tokens_per_view
    type_table = params["type_embed"]["table"].astype(dtype)
    image_pos = _image_position(params, cfg, dtype)

    parts = {}
    lang = nn.dense(params["text_proj"], batch["text"], dtype=dtype)
    parts[LANG] = jnp.broadcast_to(lang[:, None, None], (b, t, 1, d))
    if layout.with_state:
        parts[STATE] = _state_tokens(params, batch["state"], dtype)[:, :, None]
    # Code c at position j of its token's block, in view v: row ((v * P) + j) * C + c of the
    # table, v = 0 for every view when the views share one code table.
    p_codes = _codes_per_token(cfg)
    index = patch_codes(codes.astype(jnp.int32), cfg)  # [B, T, V, n, P]
    table = jnp.arange(p_codes, dtype=jnp.int32)[None]  # [1, P]
    if cfg.per_view_codes:
        table = table + (jnp.arange(v, dtype=jnp.int32) * p_codes)[:, None]  # [V, P]
    index = index + (table * cfg.codebook_size)[:, None]
    image = jnp.sum(nn.embedding(params["code_embed"], index, dtype=dtype), axis=-2) + image_pos
    parts[IMAGE] = image.reshape(b, t, v * n, d)
    if layout.with_action:
        parts[ACTION_QUERY] = jnp.zeros((b, t, 1, d), dtype)
    if layout.with_frames:
        query = params["frame_query"]["table"][0].astype(dtype) + image_pos
        parts[FRAME_QUERY] = jnp.broadcast_to(query.reshape(1, 1, v * n, d), (b, t, v * n, d))

    order = [k for k in (LANG, STATE, IMAGE, ACTION_QUERY, FRAME_QUERY) if k in parts]
    tokens = jnp.concatenate([parts[k] + type_table[k] for k in order], axis=2)
    tokens = tokens + params["time_embed"]["table"][:t].astype(dtype)[None, :, None]
    return tokens.reshape(b, t * layout.step_len, d)


def attention_mask(layout: Layout, step_mask):
    """[B, 1, L, L]: the layout's block mask, minus keys of padded steps.

    Rows of padded steps keep the plain layout mask so no row is ever empty; their outputs are
    ignored and no real token attends to them.
    """
    base = jnp.asarray(layout.mask())
    token_valid = jnp.repeat(step_mask.astype(bool), layout.step_len, axis=1)  # [B, L]
    keep = token_valid[:, None, :] | ~token_valid[:, :, None]
    return (base[None] & keep)[:, None]


def attention_pattern(layout: Layout, step_mask, schedule: str = "loop") -> nn.StepCausal:
    """The layout's mask for the backbone, as a StepCausal (no [B, 1, L, L] tensor; see
    nn/attention.py). Equal to `attention_mask` on every row of a real step, provided the real
    steps of each sample are one contiguous run (right- or left-aligned windows, histories)."""
    key_slots = np.nonzero(~layout.token_is_query()[: layout.step_len])[0]
    return nn.StepCausal.from_step_mask(
        layout.history, layout.step_len, key_slots, step_mask, schedule
    )


def forward(params, cfg: GR2Config, batch, layout: Layout):
    """Backbone outputs [B, T, S, D] (after the final LayerNorm)."""
    x = embed_window(params, cfg, batch, layout)
    bb = cfg.backbone
    mask = attention_pattern(layout, batch["step_mask"], bb.step_attention)
    h = nn.stack(
        params["backbone"],
        x,
        heads=bb.heads,
        mask=mask,
        implementation=bb.attention,
        dtype=compute_dtype(cfg),
        remat=bb.remat,
        unroll=bb.scan_unroll,
    )
    h = nn.layernorm(params["ln_f"], h)
    b, t = batch["codes"].shape[:2]
    return h.reshape(b, t, layout.step_len, cfg.width)


def video_logits(params, cfg: GR2Config, hidden, layout: Layout):
    """hidden [B, T, S, D] -> fp32 logits [B, T, V, N, C] at the frame queries (each query's
    P = code_patch^2 codes put back in their places on the grid)."""
    b, t, _, d = hidden.shape
    v, n = len(cfg.views), cfg.tokens_per_view
    q = hidden[:, :, layout.slot(FRAME_QUERY)].reshape(b, t, v, n, d)
    head = params["video_head"]
    # In the compute dtype, accumulated and returned in at least fp32 (nn.stats_dtype):
    # design.md's logits and losses in fp32, without an fp32 copy of the queries.
    out = nn.stats_dtype(q)
    if not cfg.per_view_codes:
        logits = nn.dense(head, q, out_dtype=out)
    else:  # [V, D, P * C]: each view's queries through its own head (a view loop: XLA's CPU
        # backend has no batched bf16 x bf16 -> fp32 dot)
        views = [{"w": head["w"][i], "b": head["b"][i]} for i in range(v)]
        logits = jnp.stack([nn.dense(h, q[:, :, i], out_dtype=out) for i, h in enumerate(views)], 2)
    logits = logits.reshape(b, t, v, n, _codes_per_token(cfg), cfg.codebook_size)
    return unpatch_codes(logits, cfg)


# --- losses --------------------------------------------------------------------------------------
def _denominator(count, axis_name: str | None):
    """The count a masked sum is divided by. In per-device code of a data-parallel step
    (`axis_name` set) it is the mean count over the devices, so that the step's `pmean` of the
    per-device results is the mean over the real entries of the whole global batch, however
    they are spread over the devices (a plain per-device mean would weigh a shard with few real
    targets as much as a full one). No real entry anywhere: 1 (the sum is 0 then)."""
    count = count.astype(jnp.float32)
    if axis_name is not None:
        count = jax.lax.pmean(count, axis_name)
    return jnp.where(count > 0, count, 1.0)


def _masked_mean(x, mask, axis_name: str | None = None):
    mask = mask.astype(jnp.float32)
    return jnp.sum(x * mask) / _denominator(jnp.sum(mask), axis_name)


def video_loss(logits, target_codes, target_mask, axis_name: str | None = None):
    """Cross-entropy per view, averaged over real targets: -> [V] and token accuracy [V]."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    target = target_codes.astype(jnp.int32)
    nll = -jnp.take_along_axis(logp, target[..., None], axis=-1)[..., 0]  # [B, T, V, N]
    mask = target_mask[:, :, None, None] & jnp.ones(nll.shape, bool)
    count = _denominator(jnp.sum(mask, axis=(0, 1, 3)), axis_name)  # [V]
    per_view = jnp.sum(nll * mask, axis=(0, 1, 3)) / count
    correct = (jnp.argmax(logits, -1) == target) & mask
    acc = jnp.sum(correct, axis=(0, 1, 3)) / count
    return per_view, acc


def per_sample_keys(key, batch_size: int):
    """[B] typed PRNG keys: a scalar key is split by sample index, [B] keys pass through."""
    if key.ndim == 0:
        return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, jnp.arange(batch_size))
    if key.shape != (batch_size,):
        raise ValueError(f"expected a scalar key or {batch_size} per-sample keys, got {key.shape}")
    return key


def action_loss(
    params, cfg: GR2Config, action_out, actions, action_mask, key, axis_name=None, state=None
):
    """cVAE losses for every step's action query. action_out [B, T, D], actions [B, T, k, 7];
    key: a scalar key or [B] per-sample keys (the training step passes those, so that a
    sample's noise does not depend on how the batch is split across devices); axis_name: see
    `_denominator`; state [B, T, 7]: for cfg.state_in_action_head."""
    b, t = action_out.shape[:2]
    ctx = action_out.reshape(b * t, -1)
    step_state = None if state is None else state.reshape(b * t, -1).astype(jnp.float32)
    acts = actions.reshape(b * t, cfg.chunk, -1).astype(jnp.float32)
    mask = action_mask.reshape(b * t, cfg.chunk)
    dtype = compute_dtype(cfg)
    mu, logvar = cvae.encode_posterior(params["action_head"], cfg, ctx, acts, mask, dtype=dtype)
    draw = lambda k: jax.random.normal(k, (t, cfg.latent_dim))  # noqa: E731
    eps = jax.vmap(draw)(per_sample_keys(key, b)).reshape(mu.shape)  # [B * T, latent]
    z = mu + jnp.exp(0.5 * logvar) * eps
    arm, grip_logit = cvae.decode_actions(
        params["action_head"], cfg, ctx, z, step_state, dtype=dtype
    )
    arm_err = jnp.mean(cvae.smooth_l1(arm - acts[..., : cfg.arm_dim]), -1)
    arm_l = _masked_mean(arm_err, mask, axis_name)
    grip_target = (acts[..., -1] > 0).astype(jnp.float32)
    bce = (
        jnp.maximum(grip_logit, 0)
        - grip_logit * grip_target
        + jnp.log1p(jnp.exp(-jnp.abs(grip_logit)))
    )
    grip_l = _masked_mean(bce, mask, axis_name)
    kl = _masked_mean(cvae.kl_to_standard_normal(mu, logvar), jnp.any(mask, -1), axis_name)
    return arm_l, grip_l, kl


def _forward_and_video_loss(params, cfg: GR2Config, batch, finetune: bool, axis_name):
    """The backbone pass and the video cross-entropy both losses share:
    (hidden, layout, per-view CE [V], per-view accuracy [V]); future frames past an episode's
    end (target_mask) and padded steps (step_mask) do not count."""
    layout = make_layout(cfg, finetune=finetune)
    hidden = forward(params, cfg, batch, layout)
    per_view, acc = video_loss(
        video_logits(params, cfg, hidden, layout),
        batch["target_codes"],
        batch["target_mask"] & batch["step_mask"],
        axis_name,
    )
    return hidden, layout, per_view, acc


def pretrain_loss(params, cfg: GR2Config, batch, key=None, *, axis_name=None):
    """Language-conditioned video prediction: mean cross-entropy over views.

    axis_name: set by a data-parallel step, so that the means are over the global batch's real
    targets (`_denominator`)."""
    del key
    _, _, per_view, acc = _forward_and_video_loss(params, cfg, batch, False, axis_name)
    loss = jnp.mean(per_view)
    return loss, {"loss": loss, "video_ce": loss, "video_acc": jnp.mean(acc)}


def finetune_loss(params, cfg: GR2Config, batch, key, *, axis_name=None):
    """Video + action: smooth-L1 arm + w_g BCE gripper + beta KL + w_v CE per view.

    key: a scalar key or [B] per-sample keys for the cVAE's posterior sample (`action_loss`);
    axis_name: as in `pretrain_loss`."""
    hidden, layout, per_view, acc = _forward_and_video_loss(params, cfg, batch, True, axis_name)
    action_out = hidden[:, :, layout.slot(ACTION_QUERY)[0]]
    action_mask = batch["action_mask"] & batch["step_mask"][..., None]
    arm_l, grip_l, kl = action_loss(
        params, cfg, action_out, batch["actions"], action_mask, key, axis_name, batch["state"]
    )
    loss = (
        arm_l
        + cfg.gripper_weight * grip_l
        + cfg.kl_weight * kl
        + cfg.video_weight * jnp.sum(per_view)
    )
    metrics = {
        "loss": loss,
        "arm_l1": arm_l,
        "gripper_bce": grip_l,
        "kl": kl,
        "video_ce": jnp.mean(per_view),
        "video_acc": jnp.mean(acc),
    }
    return loss, metrics


# --- inference -----------------------------------------------------------------------------------
def action_outputs(params, cfg: GR2Config, obs, text):
    """(arm [B, k, 6] normalised, gripper_logit [B, k]) for the newest step (T-1), z = 0: one
    short pass without frame queries. `predict_actions` without the gripper's threshold."""
    layout = make_layout(cfg, finetune=True, frames=False)
    batch = dict(obs, text=text)
    hidden = forward(params, cfg, batch, layout)
    ctx = hidden[:, -1, layout.slot(ACTION_QUERY)[0]]
    z = jnp.zeros((ctx.shape[0], cfg.latent_dim), jnp.float32)
    return cvae.decode_actions(
        params["action_head"],
        cfg,
        ctx,
        z,
        obs["state"][:, -1].astype(jnp.float32),
        dtype=compute_dtype(cfg),
    )


@functools.partial(jax.jit, static_argnames=("cfg",))
def predict_actions(params, cfg: GR2Config, obs, text):
    """The action chunk for the newest step (T-1), z = 0: one short pass without frame queries.

    obs: {"codes" [B, T, V, N], "state" [B, T, 7], "step_mask" [B, T]}; text [B, 384].
    Returns [B, k, 7]: normalised arm actions and the gripper as +1 (open) / -1 (close).
    """
    arm, grip_logit = action_outputs(params, cfg, obs, text)
    return jnp.concatenate([arm, jnp.where(grip_logit > 0, 1.0, -1.0)[..., None]], -1)


def next_frame_codes(params, cfg: GR2Config, obs, text, *, finetune: bool):
    """Greedy codes of the frame delta_t after the newest step: [B, V, N] int32."""
    layout = make_layout(cfg, finetune=finetune)
    hidden = forward(params, cfg, dict(obs, text=text), layout)
    return jnp.argmax(video_logits(params, cfg, hidden, layout)[:, -1], -1).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("cfg", "steps", "finetune"))
def predict_frames(params, cfg: GR2Config, obs, text, *, steps: int = 1, finetune: bool = False):
    """Roll a video forward: predict the codes of the frame delta_t after the newest step,
    append them as the newest observation (dropping the oldest), repeat `steps` times.
    Returns [B, steps, V, N] int32.

    Each imagined step is a stride of the training delta_t, while the history the model was
    trained on holds consecutive frames: with delta_t > 1 the rolled history is off the
    training distribution from the second step on (faithful roll-outs: train with delta_t=1).

    With `finetune=True` the state of the newest step is repeated for the imagined steps.
    """

    def roll(obs, _):
        codes = next_frame_codes(params, cfg, obs, text, finetune=finetune)
        shifted = {
            "codes": jnp.concatenate(
                [obs["codes"][:, 1:], codes[:, None].astype(obs["codes"].dtype)], 1
            ),
            "step_mask": jnp.concatenate(
                [obs["step_mask"][:, 1:], jnp.ones_like(obs["step_mask"][:, :1])], 1
            ),
        }
        if "state" in obs:
            shifted["state"] = jnp.concatenate([obs["state"][:, 1:], obs["state"][:, -1:]], 1)
        return shifted, codes

    _, frames = jax.lax.scan(roll, obs, None, length=steps)
    return jnp.swapaxes(frames, 0, 1)
