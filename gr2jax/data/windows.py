"""Random training windows from episodes, as NumPy on the host.

A window is h consecutive history steps t = s .. s+h-1 of one episode. For each history step it
gathers the observation (views, robot_obs) at t, the future-frame target at t + delta_t, and the
action chunk actions[t : t+k]. Windows never cross episode boundaries: a position outside the
episode repeats its nearest step (the first before the start, the last past the end) and is
masked out of the loss.

Alignment (WindowConfig.align):
    "right" (default, what gr2jax.model expects): the newest step is always position h-1; near an
        episode's start the older positions are padding (mask False), as at inference, where the
        policy's history is cleared at each subtask. With full_history=False every step of every
        episode is the newest step of exactly one window.
    "left": windows start at an episode step s; positions past the end are padding.
full_history=True keeps only windows whose h steps all lie in the episode (for episodes shorter
than h: the one window that covers it, aligned as asked).

An episode is any mapping with
    "views":             {view: [T, ...]}   frames uint8 [T, H, W, 3] or codes uint16 [T, h, w]
    "robot_obs":         [T, D]             optional
    "actions":           [T, A]             optional
    "instruction_index": int                optional (-1 when absent)
and arrays may be memory maps: only the gathered rows are read. `dataset_episodes` adapts a
`Dataset` (frames from the store, or token codes from a token store via `views=`).

Batch n of a sampler depends only on (seed, n), so a resumed run or a prefetching thread draws
exactly the same batches.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from gr2jax.data.store import Dataset, DatasetError


@dataclasses.dataclass(frozen=True)
class WindowConfig:
    """history h (steps per window), delta_t (future-frame offset), chunk k (actions per step)."""

    history: int = 10
    delta_t: int = 3
    chunk: int = 5
    align: str = "right"  # "right": newest step at position h-1; "left": oldest at 0
    full_history: bool = False  # True: only windows whose h steps all lie inside the episode

    def __post_init__(self):
        if self.align not in ("right", "left"):
            raise ValueError(f"WindowConfig.align must be 'right' or 'left', got {self.align!r}")
        for name in ("history", "delta_t", "chunk"):
            least = 0 if name == "delta_t" else 1  # delta_t 0: the step's own frame
            if getattr(self, name) < least:
                raise ValueError(
                    f"WindowConfig.{name} must be >= {least}, got {getattr(self, name)}"
                )


class _DatasetEpisodes(Sequence):
    """A lazy Sequence of episode mappings over a Dataset (memory-mapped on access)."""

    def __init__(self, ds: Dataset, views, cameras, cache_size: int):
        self.ds, self.views, self.cameras, self.cache_size = ds, views, cameras, cache_size
        self._cache: dict[int, dict] = {}
        if views is not None and len(views) != len(ds):
            raise DatasetError(
                ds.path, "views", f"{len(views)} episodes of views", f"{len(ds)} (one per episode)"
            )

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> dict:
        # Opening an episode (its JSON, five .npy headers) costs ~1 ms: keep recent ones open.
        if i in self._cache:
            return self._cache[i]
        out = self._open(i)
        if len(self._cache) >= self.cache_size:
            self._cache.pop(next(iter(self._cache)))  # oldest first (dicts keep insertion order)
        self._cache[i] = out
        return out

    def _open(self, i: int) -> dict:
        ep = self.ds.episode(i, mmap=True)
        if self.views is None:
            if ep["frames"] is None:
                raise DatasetError(
                    self.ds.path,
                    f"episode {i}",
                    "written without frames (make_data frames=sample)",
                    "its codes: pass the token store made with it (token_store=)",
                )
            views = {c: ep["frames"][c] for c in (self.cameras or ep["frames"])}
        else:
            views = dict(self.views[i])
            for name, arr in views.items():
                if arr.shape[0] != ep["length"]:
                    raise DatasetError(
                        f"views[{i}]", name, f"{arr.shape[0]} steps", f"{ep['length']} (episode)"
                    )
        out = {"views": views, "instruction_index": ep["instruction_index"]}
        out.update({k: ep[k] for k in ("robot_obs", "actions") if k in ep})
        return out


def dataset_episodes(
    ds: Dataset,
    *,
    views: Sequence[Mapping[str, Any]] | None = None,
    cameras: Sequence[str] | None = None,
    cache_size: int = 256,
) -> Sequence[dict]:
    """Episodes of `ds` for a WindowSampler, loaded lazily (memory-mapped).

    views: optional per-episode {view: array [T, ...]} to use instead of the frames, e.g. token
    codes uint16 [T, h, w] from a token store (np.load(..., mmap_mode="r") keeps them lazy).
    cameras: the subset of frame cameras to use (default: all).
    cache_size: how many opened (memory-mapped) episodes to keep; each holds ~5 file maps.
    """
    return _DatasetEpisodes(ds, views, cameras, cache_size)


def _episode_length(ep: Mapping) -> int:
    lengths = {a.shape[0] for a in ep["views"].values()}
    lengths |= {ep[k].shape[0] for k in ("robot_obs", "actions") if k in ep}
    if len(lengths) != 1:
        raise DatasetError("<episode>", "views", f"arrays of lengths {sorted(lengths)}", "one T")
    return lengths.pop()


class WindowSampler:
    """Deterministic random windows: `sample(n)` is batch n; iterating yields batch 0, 1, ...

    Windows are drawn uniformly over all valid (episode, start) pairs, so long episodes give
    proportionally more windows. lengths: [E] episode lengths, if known without loading (e.g.
    `Dataset.episode_lengths`); otherwise each episode is opened once to read its arrays' shapes.
    """

    def __init__(
        self,
        episodes: Sequence[Mapping],
        config: WindowConfig,
        batch_size: int,
        *,
        seed: int,
        lengths: Sequence[int] | None = None,
    ):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if len(episodes) == 0:
            raise ValueError("WindowSampler needs at least one episode")
        self.episodes, self.config, self.batch_size, self.seed = episodes, config, batch_size, seed
        if lengths is None:
            lengths = [_episode_length(ep) for ep in episodes]
        self.lengths = np.asarray(lengths, np.int64)
        if self.lengths.shape != (len(episodes),) or (self.lengths < 1).any():
            raise ValueError(f"lengths must be {len(episodes)} positive ints, got {lengths}")
        h = config.history
        # [E] windows per episode: L - h + 1 full ones (at least 1), or one per step (L).
        self.num_starts = (
            np.maximum(self.lengths - h + 1, 1) if config.full_history else self.lengths
        )
        # [E] first step of window 0: right alignment shifts short or partial windows back.
        if config.align == "left":
            self._first = np.zeros_like(self.lengths)
        elif config.full_history:
            self._first = np.minimum(self.lengths - h, 0)
        else:
            self._first = np.full_like(self.lengths, 1 - h)
        self._cum = np.cumsum(self.num_starts)

    @property
    def num_windows(self) -> int:
        return int(self._cum[-1])

    def draw(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(episode [B], start [B]) of batch `step`: a pure function of (seed, step).

        start is the window's first step, negative for right-aligned windows near an episode's
        start."""
        rng = np.random.default_rng([self.seed, step])
        flat = rng.integers(0, self.num_windows, size=self.batch_size)
        episode = np.searchsorted(self._cum, flat, side="right")
        start = flat - (self._cum[episode] - self.num_starts[episode]) + self._first[episode]
        return episode, start

    def window(self, episode: int, start: int) -> dict:
        """One window (no batch axis): see `sample` for the keys and shapes."""
        cfg, ep = self.config, self.episodes[episode]
        length = int(self.lengths[episode])
        t = start + np.arange(cfg.history)  # [T]
        future = t + cfg.delta_t  # [T]
        chunk = t[:, None] + np.arange(cfg.chunk)  # [T, k]
        inside = (t >= 0) & (t < length)  # [T]
        # One gather of steps s .. s+h+delta_t-1 serves both the observations and the targets,
        # which overlap in all but delta_t steps (reads from a memory map are the cost here).
        span = np.clip(start + np.arange(cfg.history + cfg.delta_t), 0, length - 1)
        rows = {v: a[span] for v, a in ep["views"].items()}
        out = {
            "views": {v: r[: cfg.history] for v, r in rows.items()},
            "future_views": {v: r[cfg.delta_t :] for v, r in rows.items()},
            "mask": inside,
            "future_mask": inside & (future < length),
            "instruction": np.int32(ep.get("instruction_index", -1)),
            "episode": np.int32(episode),
            "start": np.int32(start),
        }
        if "robot_obs" in ep:
            obs_rows = np.clip(t, 0, length - 1)
            out["robot_obs"] = np.asarray(ep["robot_obs"][obs_rows], np.float32)
        if "actions" in ep:
            act_rows = np.clip(chunk, 0, length - 1)
            out["actions"] = np.asarray(ep["actions"][act_rows], np.float32)
            out["action_mask"] = inside[:, None] & (chunk < length)
        return out

    def sample(self, step: int) -> dict:
        """Batch `step`, with B = batch_size, T = history, k = chunk:

        views        {view: [B, T, ...]}      observation at t (frames uint8 or codes uint16)
        future_views {view: [B, T, ...]}      target at t + delta_t
        mask         bool [B, T]              t inside the episode (the model's step_mask)
        future_mask  bool [B, T]              t and t + delta_t inside the episode
        robot_obs    float32 [B, T, D]        at t (if the episodes have it)
        actions      float32 [B, T, k, A]     actions[t + j], j < k (if the episodes have them)
        action_mask  bool [B, T, k]           t and t + j inside the episode
        instruction  int32 [B]                index into the dataset's instruction list (-1: none)
        episode      int32 [B], start int32 [B]   where each window came from (start: step at
                                              position 0, negative when right-aligned padding)
        """
        episode, start = self.draw(step)
        wins = [self.window(int(e), int(s)) for e, s in zip(episode, start, strict=True)]
        return _stack(wins)

    def batches(self, start: int = 0, stop: int | None = None) -> Iterator[dict]:
        """Batches start, start+1, ... (forever when stop is None)."""
        step = start
        while stop is None or step < stop:
            yield self.sample(step)
            step += 1

    def __iter__(self) -> Iterator[dict]:
        return self.batches()


def _stack(items: list[Any]) -> Any:
    """Stack a list of equally-structured dicts of arrays along a new leading axis."""
    if isinstance(items[0], Mapping):
        return {k: _stack([it[k] for it in items]) for k in items[0]}
    return np.stack(items)
