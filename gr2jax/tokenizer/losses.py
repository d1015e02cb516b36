"""Reconstruction loss, the patch discriminator, hinge losses and LeCam regularisation.

The discriminator is PatchGAN-like (Isola et al.): stride-2 4x4 convs with GroupNorm (batch-free,
so it stays a pure function of its input) and leaky ReLU, ending in a 1-channel logit map; each
logit judges one receptive-field patch. LeCam (Tseng et al. 2021) pulls D's outputs on real data
toward the EMA of its outputs on fakes and vice versa, which keeps D from running away on small
datasets.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gr2jax import nn
from gr2jax.tokenizer.metrics import PSNR_CAP_DB  # identical frames: this, not inf

Array = jax.Array


def reconstruction_loss(x_hat: Array, x: Array, *, l1: float, l2: float) -> tuple[Array, dict]:
    """x_hat, x [B, H, W, 3] in [-1, 1] -> (l1 * mean|d| + l2 * mean d^2, parts).

    parts["psnr"] is the mean over frames of each frame's PSNR on the [0, 1] scale: the
    estimator of the held-out report (`metrics.psnr` per frame, then the mean), so the training
    and held-out curves compare like with like (PSNR of the mean MSE is lower: Jensen)."""
    d = x_hat.astype(jnp.float32) - x.astype(jnp.float32)
    mae, mse = jnp.mean(jnp.abs(d)), jnp.mean(jnp.square(d))
    frame_mse = jnp.mean(jnp.square(d), axis=(-3, -2, -1))  # [B], on the [-1, 1] scale
    frame_psnr = 10.0 * jnp.log10(4.0 / jnp.maximum(frame_mse, 1e-30))  # 4: range 2 -> 1
    psnr = jnp.mean(jnp.minimum(frame_psnr, PSNR_CAP_DB))
    return l1 * mae + l2 * mse, {"l1": mae, "mse": mse, "psnr": psnr}


def init_discriminator(key: Array, channels: int, layers: int) -> dict:
    keys = jax.random.split(key, layers + 2)
    convs, norms, c = [nn.init_conv2d(keys[0], 3, channels, kernel=4)], [], channels
    for i in range(layers - 1):
        w = channels * min(2 ** (i + 1), 8)
        convs.append(nn.init_conv2d(keys[i + 1], c, w, kernel=4))
        norms.append(nn.init_groupnorm(w))
        c = w
    return {"convs": convs, "norms": norms, "out": nn.init_conv2d(keys[-1], c, 1, kernel=4)}


def discriminator(params: dict, x: Array, *, dtype=jnp.float32) -> Array:
    """x [B, H, W, 3] in [-1, 1] -> patch logits [B, H/2^layers, W/2^layers] float32."""
    h = jax.nn.leaky_relu(nn.conv2d(params["convs"][0], x.astype(dtype), stride=2), 0.2)
    for conv, norm in zip(params["convs"][1:], params["norms"], strict=True):
        h = nn.conv2d(conv, h, stride=2)
        h = jax.nn.leaky_relu(nn.groupnorm(norm, h, groups=min(8, h.shape[-1])), 0.2)
    return nn.conv2d(params["out"], h)[..., 0].astype(jnp.float32)


def hinge_d_loss(logits_real: Array, logits_fake: Array) -> Array:
    return jnp.mean(jax.nn.relu(1.0 - logits_real)) + jnp.mean(jax.nn.relu(1.0 + logits_fake))


def hinge_g_loss(logits_fake: Array) -> Array:
    return -jnp.mean(logits_fake)


def lecam_loss(logits_real: Array, logits_fake: Array, ema_real: Array, ema_fake: Array) -> Array:
    """mean(relu(D(x) - ema_fake)^2) + mean(relu(ema_real - D(G(z)))^2)."""
    return jnp.mean(jnp.square(jax.nn.relu(logits_real - ema_fake))) + jnp.mean(
        jnp.square(jax.nn.relu(ema_real - logits_fake))
    )
