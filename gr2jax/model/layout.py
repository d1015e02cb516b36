"""The token layout of one context window and its timestep-block attention mask.

Per timestep t the sequence holds observation tokens, then query tokens:

    [language (1), state (1)?, image codes of view 0 (N), ..., view V-1 (N)]   observations
    [action query (1)?, frame queries of view 0 (N), ..., view V-1 (N)?]        queries

Rules (GR-1/GR-2): an observation token of step t attends to every observation token of steps
<= t (bidirectional inside a step); a query of step t attends to the observation tokens of steps
<= t; nothing attends to a query. Queries therefore never influence other outputs, so action
inference can drop the frame queries and run one short pass, and pre-training (no state, no
action) uses the same positions for everything it has.
"""

from __future__ import annotations

import dataclasses

import numpy as np

LANG, STATE, IMAGE, ACTION_QUERY, FRAME_QUERY = range(5)
TOKEN_KINDS = ("lang", "state", "image", "action_query", "frame_query")


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static description of one window: `kinds` [S] per step, and derived index arrays."""

    history: int
    views: int
    tokens_per_view: int
    with_state: bool
    with_action: bool
    with_frames: bool

    @property
    def step_kinds(self) -> np.ndarray:
        """[S] kind of each slot within one timestep."""
        n = self.views * self.tokens_per_view
        kinds = [LANG] + ([STATE] if self.with_state else []) + [IMAGE] * n
        kinds += [ACTION_QUERY] if self.with_action else []
        kinds += [FRAME_QUERY] * n if self.with_frames else []
        return np.asarray(kinds, np.int32)

    @property
    def step_len(self) -> int:
        return len(self.step_kinds)

    @property
    def length(self) -> int:
        return self.history * self.step_len

    def slot(self, kind: int) -> np.ndarray:
        """Indices within a step of the slots of `kind`."""
        return np.nonzero(self.step_kinds == kind)[0]

    def token_time(self) -> np.ndarray:
        """[L] timestep of every token."""
        return np.repeat(np.arange(self.history), self.step_len)

    def token_is_query(self) -> np.ndarray:
        kinds = np.tile(self.step_kinds, self.history)
        return (kinds == ACTION_QUERY) | (kinds == FRAME_QUERY)

    def mask(self) -> np.ndarray:
        """[L, L] bool, True where query token i may attend to key token j."""
        time = self.token_time()
        key_is_obs = ~self.token_is_query()
        return (time[None, :] <= time[:, None]) & key_is_obs[None, :]


def render_mask(layout: Layout) -> str:
    """The mask as text (one row per token, '#' = attends), for tests and docs."""
    names = {LANG: "L", STATE: "S", IMAGE: "I", ACTION_QUERY: "A", FRAME_QUERY: "F"}
    kinds = np.tile(layout.step_kinds, layout.history)
    time = layout.token_time()
    rows = []
    for i, row in enumerate(layout.mask()):
        label = f"{names[kinds[i]]}{time[i]}"
        rows.append(f"{label:>4} " + "".join("#" if m else "." for m in row))
    return "\n".join(rows)
