"""Concrete layouts of CALVIN's symbolic initial states: state dicts -> batched env.ResetSpec.

calvin.md's "Concrete layout": slider 0.28 if left else 0, drawer 0.22 if open else 0, button
released, switch on its "on" side when the lightbulb is on, blocks in the slider at the fixed
left/right shelf spots, blocks on the table in the fixed slots (red first, then blue, then pink),
each block's yaw uniform in pi/2 +- pi/8 from a seed derived from the state. The numbers live in
`env.Env.layout_qpos`; this module only turns symbolic dicts (gr2jax/eval/sequences.py) into
`ResetSpec`s through `env.make_spec`, and picks the yaw seed.

Yaw seed: the state's index among the 192 initial states (the seed CALVIN's generator uses for
that state's task draws), so the same symbolic state always gets the same concrete layout, and
different states differ. A state outside the 192 (e.g. a block in the drawer, for debugging)
gets 192 + a CRC32 of its canonical form.
"""

from __future__ import annotations

import functools
import zlib
from collections.abc import Mapping, Sequence

import jax
import numpy as np

from gr2jax.eval.sequences import INITIAL_STATE_VALUES, symbolic_initial_states
from gr2jax.sim import env as sim_env
from gr2jax.sim import scene

DEFAULT_VARIANT = "D"
_KEYS = tuple(k for k in INITIAL_STATE_VALUES if k != "grasped")
_LAYOUT_PLACES = ("table", "slider_right", "slider_left", "drawer")


@functools.cache
def _initial_index() -> dict[tuple, int]:
    return {_canonical(s): i for i, s in enumerate(symbolic_initial_states())}


def _canonical(state: Mapping[str, object]) -> tuple:
    return tuple((k, state[k]) for k in _KEYS)


def yaw_seed(state: Mapping[str, object]) -> int:
    """The layout seed of a symbolic state (see the module docstring)."""
    missing = [k for k in _KEYS if k not in state]
    if missing:
        raise KeyError(f"symbolic state {dict(state)} lacks {', '.join(missing)}")
    key = _canonical(state)
    index = _initial_index().get(key)
    if index is not None:
        return index
    return len(_initial_index()) + zlib.crc32(repr(key).encode()) % (1 << 20)


def state_spec(
    state: Mapping[str, object], variant: str | int = DEFAULT_VARIANT, seed: int | None = None
) -> sim_env.ResetSpec:
    """The ResetSpec (scalar leaves) of one symbolic state; `seed` overrides the yaw seed."""
    if state.get("grasped", 0):
        raise ValueError(f"cannot lay out a state with a grasped block: {dict(state)}")
    for block in ("red_block", "blue_block", "pink_block"):
        if state[block] not in _LAYOUT_PLACES:
            raise ValueError(
                f"cannot lay out {block}={state[block]!r}; a reset places blocks only in "
                f"{', '.join(_LAYOUT_PLACES)}"
            )
    if isinstance(variant, str) and variant not in scene.VARIANTS:
        raise ValueError(f"variant={variant!r}; expected one of {', '.join(scene.VARIANTS)}")
    return sim_env.make_spec(
        variant,
        led=int(state["led"]),
        lightbulb=int(state["lightbulb"]),
        slider=state["slider"],
        drawer=state["drawer"],
        red=state["red_block"],
        blue=state["blue_block"],
        pink=state["pink_block"],
        seed=yaw_seed(state) if seed is None else int(seed),
    )


def stack_specs(specs: Sequence[sim_env.ResetSpec]) -> sim_env.ResetSpec:
    """Stack scalar ResetSpecs into one with a leading world axis (numpy leaves)."""
    if not specs:
        raise ValueError("stack_specs: no specs")
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *specs)


def layout_specs(
    states: Sequence[Mapping[str, object]], variant: str | int = DEFAULT_VARIANT
) -> sim_env.ResetSpec:
    """A batched ResetSpec ([W] leaves, block_place [W, 3]) for a list of symbolic states."""
    return stack_specs([state_spec(s, variant) for s in states])
