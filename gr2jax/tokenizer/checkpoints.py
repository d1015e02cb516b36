"""The tokenizer's training state and its checkpoints: the optimisers and `init_state`, a
resumed state checked against the config (`restore_state`), and loading for inference
(`load_tokenizer`: a training checkpoint, or an exported one of parameters only).

    tok = load_tokenizer("checkpoints/tokenizer_default")      # latest step
    codes = tok.encode(frames_uint8, view="static")             # [..., h, w] uint16
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gr2jax import checkpoint, optim
from gr2jax.config import from_dict, to_dict
from gr2jax.tokenizer import losses
from gr2jax.tokenizer.config import TokenizerConfig, TokenizerTrainConfig
from gr2jax.tokenizer.model import decode, encode, init_tokenizer

CHECKPOINT_KIND = "gr2jax.tokenizer"
# Fields that may differ between a checkpoint and the config that resumes or loads it.
_COMPATIBLE_FIELDS = ("dtype",)


# --- optimisers and state ------------------------------------------------------------------------
def generator_optimizer(cfg: TokenizerTrainConfig, params: dict) -> optim.Optimizer:
    """AdamW on the autoencoder; the quantiser subtree (VQ codebook + EMA stats) is frozen."""
    frozen = tuple(f"{g}/quantizer" for g in cfg.model.param_groups())
    return optim.adamw(
        cfg.lr_schedule(),
        b1=cfg.b1,
        b2=cfg.b2,
        weight_decay=cfg.weight_decay,
        trainable=optim.mask_by_prefix(params, frozen),
        max_grad_norm=cfg.max_grad_norm,
    )


def discriminator_optimizer(cfg: TokenizerTrainConfig) -> optim.Optimizer:
    # b1 = 0.5 as in most GAN recipes: momentum makes the two-player game oscillate.
    return optim.adamw(cfg.disc_lr, b1=0.5, b2=0.9, max_grad_norm=cfg.max_grad_norm)


def init_state(key: jax.Array, cfg: TokenizerTrainConfig) -> dict:
    kg, kd = jax.random.split(key)
    params = init_tokenizer(kg, cfg.model)
    state = {
        "params": params,
        "opt": generator_optimizer(cfg, params).init(params),
        "step": jnp.zeros((), jnp.int32),
    }
    if cfg.adv_weight > 0:
        groups = cfg.model.param_groups()
        keys = jax.random.split(kd, len(groups))
        disc = {
            g: losses.init_discriminator(k, cfg.disc_channels, cfg.disc_layers)
            for g, k in zip(groups, keys, strict=True)
        }
        state["disc"] = disc
        state["disc_opt"] = discriminator_optimizer(cfg).init(disc)
        state["lecam"] = {"real": jnp.zeros((), jnp.float32), "fake": jnp.zeros((), jnp.float32)}
    return state


# --- checkpoints ---------------------------------------------------------------------------------
def config_differences(saved: dict, cfg: TokenizerConfig) -> list[str]:
    """'field: saved -> now' for every model field that changes the tokenizer (dtype excluded)."""
    now = to_dict(cfg)
    # A field newer than the checkpoint was what its default says (encoder_res_blocks=0: the
    # encoder had num_res_blocks, as every checkpoint before the field).
    defaults = {f.name: f.default for f in dataclasses.fields(TokenizerConfig)}
    out = []
    for name, value in now.items():
        if name in _COMPATIBLE_FIELDS:
            continue
        old = saved.get(name, defaults.get(name))
        if (list(old) if isinstance(old, list | tuple) else old) != (
            list(value) if isinstance(value, tuple) else value
        ):
            out.append(f"{name}: {old!r} -> {value!r}")
    return out


def first_mismatch(have, want, prefix: str) -> str | None:
    """A sentence naming the first leaf of `want` that `have` lacks or holds with another shape."""
    flat = lambda tree: {  # noqa: E731
        "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path): leaf
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]
    }
    got = flat(have)
    for name, leaf in flat(want).items():
        full = f"{prefix}/{name}"
        if name not in got:
            return f"parameter {full!r} is missing from the checkpoint"
        if tuple(np.shape(got[name])) != tuple(leaf.shape):
            return (
                f"parameter {full!r} has shape {tuple(np.shape(got[name]))} in the checkpoint "
                f"but {tuple(leaf.shape)} in the configured tokenizer"
            )
    extra = sorted(set(got) - set(flat(want)))
    return f"checkpoint has parameter {prefix}/{extra[0]!r} the tokenizer lacks" if extra else None


def restore_state(
    path: str | Path, cfg: TokenizerTrainConfig, *, verified: bool = False
) -> tuple[dict, dict]:
    """Restore a training state for `cfg`; refuse, naming fields and parameters, if it differs.
    `verified`: the caller has just checked the checksums (`checkpoint.latest_intact_step`)."""
    step_path = checkpoint.resolve_step_dir(path, "tokenizer checkpoint")
    meta = checkpoint.read_meta(step_path)
    saved_model = meta.get("config", {}).get("model", {})
    diffs = config_differences(saved_model, cfg.model)
    hint = f" (tokenizer config differs: {'; '.join(diffs)})" if diffs else ""
    target = jax.eval_shape(lambda: init_state(jax.random.PRNGKey(0), cfg))
    raw, _ = checkpoint.restore(step_path, verified=verified)
    # The model parameters first, so the message names e.g. 'params/shared/encoder/conv_in/w'
    # rather than the first optimizer moment that happens to sort earlier.
    problem = first_mismatch(raw.get("params", {}), target["params"], "params")
    if problem:
        raise checkpoint.CheckpointError(
            f"incompatible tokenizer checkpoint {step_path}: {problem}{hint}"
        )
    try:
        state, meta = checkpoint.restore(step_path, target=target, verified=True)  # just read
    except checkpoint.CheckpointError as e:
        raise checkpoint.CheckpointError(f"incompatible tokenizer checkpoint: {e}{hint}") from e
    if diffs:
        raise checkpoint.CheckpointError(
            f"incompatible tokenizer checkpoint {step_path}: config differs: {'; '.join(diffs)}"
        )
    return jax.tree_util.tree_map(jnp.asarray, state), meta


@dataclasses.dataclass(frozen=True)
class Tokenizer:
    """A loaded tokenizer: config, params, and where they came from."""

    cfg: TokenizerConfig
    params: dict
    step: int
    path: str

    def encode(self, frames, view: str | None = None) -> jax.Array:
        """uint8 [..., H, W, 3] -> uint16 [..., h, w]."""
        return encode(self.params, jnp.asarray(frames), self.cfg, view)

    def decode(self, codes, view: str | None = None, output: str = "uint8") -> jax.Array:
        """[..., h, w] -> uint8 [..., H, W, 3] (output="float": float32 in [0, 1])."""
        return decode(self.params, jnp.asarray(codes), self.cfg, view, output)


def load_tokenizer(path: str | Path, *, dtype: str | None = None) -> Tokenizer:
    """Load the params of a tokenizer checkpoint (a run dir: its latest step, or a step dir)."""
    step_path = checkpoint.resolve_step_dir(path, "tokenizer checkpoint")
    meta = checkpoint.read_meta(step_path)
    if meta.get("metadata", {}).get("kind") != CHECKPOINT_KIND:
        raise checkpoint.CheckpointError(f"{step_path} is not a tokenizer checkpoint (kind)")
    cfg = from_dict(TokenizerTrainConfig, meta["config"], where=f"{step_path}/meta.json config")
    if dtype is not None:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, dtype=dtype))
    if "opt" in meta["structure"].get("dict", {}):
        state, meta = restore_state(step_path, cfg)
        params = state["params"]
    else:  # an exported checkpoint (experiments/export_tokenizer.py): parameters only, maybe bf16
        params = restore_params(step_path, cfg)
    return Tokenizer(cfg.model, params, int(meta["step"]), str(step_path.resolve()))


def restore_params(step_path: Path, cfg: TokenizerTrainConfig) -> dict:
    """The parameters of an exported (parameters-only) checkpoint, as float32 (bf16 widens
    exactly); refused, naming the parameter, if they do not fit `cfg`'s model."""
    diffs = config_differences(
        checkpoint.read_meta(step_path)["config"].get("model", {}), cfg.model
    )
    target = jax.eval_shape(lambda: init_state(jax.random.PRNGKey(0), cfg))["params"]
    raw, _ = checkpoint.restore(step_path)
    problem = first_mismatch(raw.get("params", {}), target, "params")
    if problem or diffs:
        why = problem or f"config differs: {'; '.join(diffs)}"
        raise checkpoint.CheckpointError(f"incompatible tokenizer checkpoint {step_path}: {why}")
    as_float = lambda have, want: jnp.asarray(have, jnp.float32)  # noqa: E731
    return jax.tree_util.tree_map(as_float, raw["params"], target)
