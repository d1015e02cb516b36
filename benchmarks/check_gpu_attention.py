"""GPU check: cuDNN fused attention equals our XLA path (bf16) on the GR-2 block mask, and the
backbone's StepCausal pattern on cuDNN equals the dense mask on XLA."""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

import gr2jax  # noqa: F401
from gr2jax import nn
from gr2jax.model.layout import Layout


def main(out):
    layout = Layout(
        history=4, views=2, tokens_per_view=16, with_state=True, with_action=True, with_frames=True
    )
    mask = jnp.asarray(layout.mask())
    b, d, heads = 2, 256, 4
    params = nn.init_attention(jax.random.key(0), d)
    x = jax.random.normal(jax.random.key(1), (b, layout.length, d)).astype(jnp.bfloat16)
    step_mask = np.ones((b, layout.history), bool)
    step_mask[0, 0] = False
    tok = np.repeat(step_mask, layout.step_len, axis=1)
    full = (np.asarray(mask)[None] & (tok[:, None, :] | ~tok[:, :, None]))[:, None]
    results = {}
    for name, m in (("block_mask", mask), ("block_mask_padded", full), ("causal", None)):
        kw = dict(mask=m) if m is not None else dict(causal=True)
        ref = nn.attention(params, x, heads=heads, implementation="xla", dtype=jnp.bfloat16, **kw)
        got = nn.attention(params, x, heads=heads, implementation="cudnn", dtype=jnp.bfloat16, **kw)
        err = float(jnp.max(jnp.abs(ref.astype(jnp.float32) - got.astype(jnp.float32))))
        scale = float(jnp.max(jnp.abs(ref.astype(jnp.float32))))

        def total(p, impl, kw=kw):
            y = nn.attention(p, x, heads=heads, implementation=impl, dtype=jnp.bfloat16, **kw)
            return y.astype(jnp.float32).sum()

        g_ref = jax.grad(total)(params, "xla")
        g_got = jax.grad(total)(params, "cudnn")
        g_err = max(
            float(jnp.max(jnp.abs(a - c)) / (jnp.max(jnp.abs(a)) + 1e-9))
            for a, c in zip(jax.tree.leaves(g_ref), jax.tree.leaves(g_got), strict=True)
        )
        results[name] = {
            "max_abs_err": err,
            "max_abs_ref": scale,
            "grad_max_rel_err": g_err,
            "ok": err < 0.05 * scale + 1e-2 and g_err < 0.05,
        }
    # The StepCausal pattern the backbone uses (T prefix calls, per-sample key lengths in cuDNN)
    # against the dense padded mask on the XLA path, on real rows only (padded rows differ).
    key_slots = np.nonzero(~layout.token_is_query()[: layout.step_len])[0]
    pattern = nn.StepCausal.from_step_mask(
        layout.history, layout.step_len, key_slots, jnp.asarray(step_mask)
    )
    real = jnp.asarray(tok)[..., None]

    def total_real(p, impl, m):
        y = nn.attention(p, x, heads=heads, implementation=impl, dtype=jnp.bfloat16, mask=m)
        return jnp.where(real, y.astype(jnp.float32), 0.0).sum()

    ref = nn.attention(params, x, heads=heads, implementation="xla", dtype=jnp.bfloat16, mask=full)
    got = nn.attention(
        params, x, heads=heads, implementation="cudnn", dtype=jnp.bfloat16, mask=pattern
    )
    diff = jnp.where(real, ref.astype(jnp.float32) - got.astype(jnp.float32), 0.0)
    err, scale = float(jnp.max(jnp.abs(diff))), float(jnp.max(jnp.abs(ref.astype(jnp.float32))))
    g_ref = jax.grad(total_real)(params, "xla", full)
    g_got = jax.grad(total_real)(params, "cudnn", pattern)
    g_err = max(
        float(jnp.max(jnp.abs(a - c)) / (jnp.max(jnp.abs(a)) + 1e-9))
        for a, c in zip(jax.tree.leaves(g_ref), jax.tree.leaves(g_got), strict=True)
    )
    results["step_causal_cudnn_vs_dense_xla"] = {
        "max_abs_err": err,
        "max_abs_ref": scale,
        "grad_max_rel_err": g_err,
        "ok": err < 0.05 * scale + 1e-2 and g_err < 0.05,
    }
    results["device"] = str(jax.devices()[0].device_kind)
    print(json.dumps(results, indent=1))
    with open(out, "w") as f:
        json.dump(results, f, indent=1)
    return all(r["ok"] for r in results.values() if isinstance(r, dict))


if __name__ == "__main__":
    sys.exit(0 if main(sys.argv[1] if len(sys.argv) > 1 else "attention_check.json") else 1)
