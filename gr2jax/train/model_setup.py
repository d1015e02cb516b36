"""A job's GR-2 config: the preset fitted to its token store (views, codebook, code grid, codes
per image token). The checks that a fine-tune's model can take its pre-trained weights are in
train/provenance.py."""

from __future__ import annotations

import dataclasses

from gr2jax.config import ConfigError, get_preset
from gr2jax.model import GR2Config
from gr2jax.train.job_config import JobConfig


def auto_code_patch(grid: int, preset_grid: int, saved_model: dict | None = None) -> int:
    """code_patch=0's choice: a saved model's block (the run's own checkpoint when resuming,
    else the pre-trained model a fine-tune starts from) on the same grid, else the block that
    gives the preset's image tokens per view on this code grid (16 on an 8x8 preset: 2), else
    1 (a token per code)."""
    if saved_model is not None and saved_model.get("grid", preset_grid) == grid:
        return int(saved_model.get("code_patch", 1))  # saved before code blocks existed: 1
    if grid > preset_grid and grid % preset_grid == 0:
        return grid // preset_grid
    return 1


def grid_notice(cfg: JobConfig, model_cfg: GR2Config) -> str | None:
    """A note when the token store's code grid is not the preset's: what each image token
    carries, and the option that changes it."""
    preset_grid = get_preset("gr2", cfg.preset).grid
    if model_cfg.grid == preset_grid:
        return None
    p, n = model_cfg.code_patch, model_cfg.tokens_per_view
    how = "chosen by code_patch=0" if cfg.code_patch == 0 else "as asked"
    if p > 1:
        other = "code_patch=1 gives a token per code"
    else:
        other = f"code_patch=P gives each token a PxP block (P dividing {model_cfg.grid})"
    return (
        f"note: the token store has {model_cfg.grid}x{model_cfg.grid} codes per view (preset "
        f"{cfg.preset!r}: {preset_grid}x{preset_grid}); {p}x{p} codes per image token ({how}), "
        f"{n} image tokens per view; {other}"
    )


def model_config(
    cfg: JobConfig, store_meta: dict, grid: int, saved_model: dict | None = None
) -> GR2Config:
    """The job's preset fitted to its token store: its views (static and wrist where it has
    them, else all), its codebook size, one code table per view when each view has its own
    tokenizer, and its code grid (checked against the job's `grid` if one is given), with
    `code_patch` codes per image token (0: `auto_code_patch`, given `saved_model`: the model
    config of the checkpoint being resumed, or of the pre-trained one a fine-tune starts from)."""
    views = tuple(v for v in ("static", "wrist") if v in store_meta["views"])
    views = views or tuple(store_meta["views"])
    tokenizer = store_meta["tokenizer"]
    base = cfg.model_preset()  # the preset with the job's model.<key>= overrides
    if cfg.model_overridden("grid") and grid != base.grid:
        raise ConfigError(
            f"the token store has {grid}x{grid} codes per view, this run asks for grid="
            f"{base.grid}: leave grid= out to train on the store's codes, or use a tokenizer "
            f"with downsample image_size/{base.grid}"
        )
    preset_grid = get_preset("gr2", cfg.preset).grid
    code_patch = cfg.code_patch or auto_code_patch(grid, preset_grid, saved_model)
    if grid % code_patch:
        raise ConfigError(
            f"code_patch={code_patch} does not divide the token store's {grid}x{grid} code "
            f"grid: each image token takes a code_patch x code_patch block of codes"
        )
    return dataclasses.replace(
        base,
        grid=grid,
        code_patch=code_patch,
        codebook_size=tokenizer["codebook_size"],
        views=views,
        per_view_codes=not tokenizer["config"].get("shared_views", True),
    )
