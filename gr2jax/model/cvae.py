"""The cVAE action-trajectory head (GR-MG / ACT style).

Encoder (training only): [summary token, context token, k embedded ground-truth actions]
-> transformer -> mu, log sigma^2 of z. The context token is the backbone's action-query output,
so the posterior is q(z | actions, observation), a conditional VAE proper.
Decoder: [linear(z), linear(action-query output), k learned queries] -> transformer -> per step
arm (6, normalised) and a gripper logit. At inference z = 0 (the prior's mean).
With `GR2Config.state_in_action_head` the decoder also takes linear(state of the step) as a
token before the queries, as ACT's decoder sees the joint state: the current gripper then
reaches the gripper logit in one hop instead of through the backbone's attention to the state
token (benchmarks/results/gripper_cpu.md measures what that changes).

Shapes: ctx [M, D] (M = B*T action queries), actions [M, k, 7], z [M, latent], state [M, 7].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gr2jax import nn
from gr2jax.model.config import GR2Config


def init_cvae(key, cfg: GR2Config) -> dict:
    w, k = cfg.cvae_width, cfg.chunk
    keys = jax.random.split(key, 10)
    act_dim = cfg.arm_dim + 1
    return {
        "encoder": {
            "action_in": nn.init_dense(keys[0], act_dim, w),
            "ctx_in": nn.init_dense(keys[1], cfg.width, w),
            "summary": nn.truncated_normal(keys[2], (w,), 0.02),
            "pos": nn.truncated_normal(keys[3], (k + 2, w), 0.02),
            "blocks": nn.init_stack(keys[4], cfg.cvae_depth, w),
            "ln": nn.init_layernorm(w),
            "out": nn.init_dense(keys[5], w, 2 * cfg.latent_dim),
        },
        "decoder": {
            "z_in": nn.init_dense(keys[6], cfg.latent_dim, w),
            "ctx_in": nn.init_dense(keys[7], cfg.width, w),
            "queries": nn.truncated_normal(keys[8], (k + _lead_tokens(cfg), w), 0.02),
            "blocks": nn.init_stack(keys[9], cfg.cvae_depth, w),
            "ln": nn.init_layernorm(w),
            "arm": nn.init_dense(jax.random.fold_in(key, 1), w, cfg.arm_dim),
            "gripper": nn.init_dense(jax.random.fold_in(key, 2), w, 1),
            **(
                {"state_in": nn.init_dense(jax.random.fold_in(key, 3), act_dim, w)}
                if cfg.state_in_action_head
                else {}
            ),
        },
    }


def _lead_tokens(cfg: GR2Config) -> int:
    """Decoder tokens before the k action queries: z, context (and the state)."""
    return 3 if cfg.state_in_action_head else 2


def encode_posterior(
    params: dict, cfg: GR2Config, ctx, actions, action_mask=None, *, dtype=jnp.float32
):
    """ctx [M, D], actions [M, k, 7] -> (mu, logvar) [M, latent].

    action_mask [M, k] bool: the chunk's real actions. Padded ones (past the episode's end, the
    last action repeated) are masked as attention keys, as ACT's encoder masks `is_pad`, so the
    posterior depends on real actions only; the summary and context tokens are always keys."""
    p = params["encoder"]
    m = ctx.shape[0]
    summary = jnp.broadcast_to(p["summary"], (m, 1, cfg.cvae_width)).astype(dtype)
    tokens = jnp.concatenate(
        [
            summary,
            nn.dense(p["ctx_in"], ctx, dtype=dtype)[:, None],
            nn.dense(p["action_in"], actions, dtype=dtype),
        ],
        axis=1,
    ) + p["pos"].astype(dtype)
    mask = None
    if action_mask is not None:
        keys = jnp.concatenate([jnp.ones((m, 2), bool), jnp.asarray(action_mask, bool)], 1)
        mask = keys[:, None, None, :]  # [M, 1, 1, k + 2]: every query, every head
    h = nn.stack(p["blocks"], tokens, heads=cfg.cvae_heads, mask=mask, dtype=dtype)
    stats = nn.dense(p["out"], nn.layernorm(p["ln"], h[:, 0]), out_dtype=nn.stats_dtype(h))
    mu, logvar = jnp.split(stats, 2, axis=-1)
    return mu, jnp.clip(logvar, -10.0, 10.0)


def decode_actions(params: dict, cfg: GR2Config, ctx, z, state=None, *, dtype=jnp.float32):
    """ctx [M, D], z [M, latent] (, state [M, 7]: the step's normalised state, needed with
    cfg.state_in_action_head) -> (arm [M, k, 6] normalised, gripper_logit [M, k]) in fp32."""
    p = params["decoder"]
    m = ctx.shape[0]
    lead = _lead_tokens(cfg)
    pos = p["queries"].astype(dtype)
    lead_tokens = [
        nn.dense(p["z_in"], z, dtype=dtype)[:, None] + pos[0],
        nn.dense(p["ctx_in"], ctx, dtype=dtype)[:, None] + pos[1],
    ]
    if cfg.state_in_action_head:
        if state is None:
            raise ValueError("GR2Config.state_in_action_head: decode_actions needs the state")
        lead_tokens.append(nn.dense(p["state_in"], state, dtype=dtype)[:, None] + pos[2])
    queries = jnp.broadcast_to(pos[lead:], (m, cfg.chunk, cfg.cvae_width))
    tokens = jnp.concatenate([*lead_tokens, queries], axis=1)
    h = nn.layernorm(p["ln"], nn.stack(p["blocks"], tokens, heads=cfg.cvae_heads, dtype=dtype))[
        :, lead:
    ]
    arm = nn.dense(p["arm"], h, out_dtype=nn.stats_dtype(h))
    gripper = nn.dense(p["gripper"], h, out_dtype=nn.stats_dtype(h))[..., 0]
    return arm, gripper


def kl_to_standard_normal(mu, logvar):
    """KL(N(mu, sigma^2) || N(0, 1)) summed over the latent: [M, latent] -> [M]."""
    return 0.5 * jnp.sum(jnp.square(mu) + jnp.exp(logvar) - 1.0 - logvar, axis=-1)


def smooth_l1(x, beta: float = 1.0):
    ax = jnp.abs(x)
    return jnp.where(ax < beta, 0.5 * jnp.square(x) / beta, ax - 0.5 * beta)
