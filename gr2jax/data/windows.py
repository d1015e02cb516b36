"""Random training windows from episodes, as NumPy on the host.

A window starts at step s of one episode and covers the h history steps t = s .. s+h-1. For each
history step it gathers the observation (views, robot_obs) at t, the future-frame target at
t + delta_t, and the action chunk actions[t : t+k]. Windows never cross episode boundaries:
positions past the episode's end repeat its last step and are masked out of the loss.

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
    chunk: int = 10
    full_history: bool = True  # starts only where h steps fit (episodes shorter than h: s = 0)

    def __post_init__(self):
        for name in ("history", "delta_t", "chunk"):
            if getattr(self, name) < (0 if name == "delta_t" else 1):
                raise ValueError(f"WindowConfig.{name} must be positive, got {getattr(self, name)}")


class _DatasetEpisodes(Sequence):
    """A lazy Sequence of episode mappings over a Dataset (memory-mapped on access)."""

    def __init__(self, ds: Dataset, views: Sequence[Mapping[str, Any]] | None, cameras):
        self.ds, self.views, self.cameras = ds, views, cameras
        if views is not None and len(views) != len(ds):
            raise DatasetError(
                ds.path, "views", f"{len(views)} episodes of views", f"{len(ds)} (one per episode)"
            )

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> dict:
        ep = self.ds.episode(i, mmap=True)
        if self.views is None:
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
) -> Sequence[dict]:
    """Episodes of `ds` for a WindowSampler, loaded lazily (memory-mapped).

    views: optional per-episode {view: array [T, ...]} to use instead of the frames, e.g. token
    codes uint16 [T, h, w] from a token store (np.load(..., mmap_mode="r") keeps them lazy).
    cameras: the subset of frame cameras to use (default: all).
    """
    return _DatasetEpisodes(ds, views, cameras)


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
        starts = self.lengths - config.history + 1 if config.full_history else self.lengths
        self.num_starts = np.maximum(starts, 1)  # [E] valid window starts per episode
        self._cum = np.cumsum(self.num_starts)

    @property
    def num_windows(self) -> int:
        return int(self._cum[-1])

    def draw(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(episode [B], start [B]) of batch `step`: a pure function of (seed, step)."""
        rng = np.random.default_rng([self.seed, step])
        flat = rng.integers(0, self.num_windows, size=self.batch_size)
        episode = np.searchsorted(self._cum, flat, side="right")
        start = flat - (self._cum[episode] - self.num_starts[episode])
        return episode, start

    def window(self, episode: int, start: int) -> dict:
        """One window (no batch axis): see `sample` for the keys and shapes."""
        cfg, ep = self.config, self.episodes[episode]
        length = int(self.lengths[episode])
        t = start + np.arange(cfg.history)  # [T]
        future = t + cfg.delta_t  # [T]
        chunk = t[:, None] + np.arange(cfg.chunk)  # [T, k]
        last = length - 1
        out = {
            "views": {v: a[np.minimum(t, last)] for v, a in ep["views"].items()},
            "future_views": {v: a[np.minimum(future, last)] for v, a in ep["views"].items()},
            "mask": t < length,
            "future_mask": future < length,
            "instruction": np.int32(ep.get("instruction_index", -1)),
            "episode": np.int32(episode),
            "start": np.int32(start),
        }
        if "robot_obs" in ep:
            out["robot_obs"] = np.asarray(ep["robot_obs"][np.minimum(t, last)], np.float32)
        if "actions" in ep:
            out["actions"] = np.asarray(ep["actions"][np.minimum(chunk, last)], np.float32)
            out["action_mask"] = chunk < length
        return out

    def sample(self, step: int) -> dict:
        """Batch `step`, with B = batch_size, T = history, k = chunk:

        views        {view: [B, T, ...]}      observation at t (frames uint8 or codes uint16)
        future_views {view: [B, T, ...]}      target at t + delta_t
        mask         bool [B, T]              t inside the episode
        future_mask  bool [B, T]              t + delta_t inside the episode
        robot_obs    float32 [B, T, D]        at t (if the episodes have it)
        actions      float32 [B, T, k, A]     actions[t + j], j < k (if the episodes have them)
        action_mask  bool [B, T, k]           t + j inside the episode
        instruction  int32 [B]                index into the dataset's instruction list (-1: none)
        episode      int32 [B], start int32 [B]   where each window came from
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
