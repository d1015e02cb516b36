"""Frame sources for the tokenizer: the episode store, a .npz of frames, or synthetic frames.

Everything downstream sees `{view: uint8 [N, H, W, 3]}` (frames) or, per episode,
`(episode_index, {view: uint8 [T, H, W, 3]})`. The source string picks the reader:

    "path/to/store"      gr2jax.data.store.open_dataset(path): .meta["cameras"], .episode(i)
    "frames.npz"         every uint8 [N, H, W, 3] array in the file is a view (e.g. key "frames"),
                         read as a single episode
    "synthetic:N"        N procedurally drawn 64x64 frames, view "synthetic" (tests, smoke runs)
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

SYNTHETIC_VIEW = "synthetic"


class DataError(ValueError):
    """A frame source is missing, malformed, or lacks the asked-for views."""


# --- synthetic frames ----------------------------------------------------------------------------
def synthetic_frames(n: int, *, size: int = 64, seed: int = 0) -> np.ndarray:
    """uint8 [n, size, size, 3]: 1-4 coloured rectangles and discs on a smooth textured background.

    A desk-like mix of flat colour regions, sharp edges and low-contrast texture: hard enough that
    a constant or blurry reconstruction scores badly, easy enough to overfit quickly.
    """
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    frames = np.empty((n, size, size, 3), np.uint8)
    for i in range(n):
        base = rng.uniform(0.2, 0.8, 3)
        fx, fy, ph = rng.uniform(2, 6), rng.uniform(2, 6), rng.uniform(0, 2 * np.pi)
        wave = 0.08 * np.sin(2 * np.pi * (fx * xx + fy * yy) + ph)
        img = base[None, None, :] + wave[..., None] + rng.normal(0, 0.02, (size, size, 3))
        for _ in range(rng.integers(1, 5)):
            colour = rng.uniform(0, 1, 3)
            cx, cy = rng.uniform(0.1, 0.9, 2)
            rx, ry = rng.uniform(0.06, 0.25, 2)
            if rng.random() < 0.5:
                mask = (np.abs(xx - cx) < rx) & (np.abs(yy - cy) < ry)
            else:
                mask = ((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2 < 1
            img[mask] = colour
        frames[i] = np.round(np.clip(img, 0, 1) * 255).astype(np.uint8)
    return frames


# --- readers -------------------------------------------------------------------------------------
def _check_frames(arr: np.ndarray, where: str) -> np.ndarray:
    if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
        raise DataError(f"{where}: expected uint8 frames [N, H, W, 3], got {arr.dtype} {arr.shape}")
    return arr


def _select_views(
    available: list[str], views: tuple[str, ...] | list[str], where: str
) -> list[str]:
    if not views:
        return list(available)
    missing = [v for v in views if v not in available]
    if missing:
        raise DataError(f"{where}: no view(s) {missing}; available: {available}")
    return list(views)


def _npz_views(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        out = {k: f[k] for k in f.files if f[k].dtype == np.uint8 and f[k].ndim == 4}
    if not out:
        raise DataError(f"{path}: no uint8 [N, H, W, 3] array (expected e.g. key 'frames')")
    return {k: _check_frames(v, f"{path}[{k!r}]") for k, v in out.items()}


def _open_store(path: Path):
    try:
        from gr2jax.data.store import open_dataset
    except ImportError as e:
        raise DataError(
            f"{path}: reading an episode store needs gr2jax.data.store ({e}); "
            "pass a .npz of uint8 frames [N, H, W, 3] (key 'frames') or 'synthetic:N' instead"
        ) from e
    return open_dataset(path)


def dataset_views(source: str) -> list[str]:
    """The camera / view names a source offers."""
    if source.startswith("synthetic:"):
        return [SYNTHETIC_VIEW]
    path = Path(source)
    if not path.exists():
        raise DataError(f"frame source {source!r} does not exist")
    if path.suffix == ".npz":
        return list(_npz_views(path))
    return list(_open_store(path).meta["cameras"])


def iter_episodes(
    source: str, views: tuple[str, ...] | list[str] = ()
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield (episode index, {view: uint8 [T, H, W, 3]}) in episode order."""
    if not source:
        raise DataError("no frame source given (set data=<store dir | frames.npz | synthetic:N>)")
    if source.startswith("synthetic:"):
        try:
            n = int(source.split(":", 1)[1])
        except ValueError:
            raise DataError(f"{source!r}: expected synthetic:<number of frames>") from None
        _select_views([SYNTHETIC_VIEW], views, source)
        yield 0, {SYNTHETIC_VIEW: synthetic_frames(n)}
        return
    path = Path(source)
    if not path.exists():
        raise DataError(f"frame source {source!r} does not exist")
    if path.suffix == ".npz":
        arrays = _npz_views(path)
        chosen = _select_views(list(arrays), views, str(path))
        yield 0, {v: arrays[v] for v in chosen}
        return
    ds = _open_store(path)
    chosen = _select_views(list(ds.meta["cameras"]), views, str(path))
    for i in range(len(ds)):
        frames = ds.episode(i, mmap=True)["frames"]  # read only the rows we take
        yield (
            i,
            {
                v: _check_frames(np.asarray(frames[v]), f"{path} episode {i} view {v!r}")
                for v in chosen
            },
        )


def frames_from_dataset(
    path: str, views: tuple[str, ...] | list[str] = (), max_frames: int = 20000, *, stride: int = 1
) -> dict[str, np.ndarray]:
    """{view: uint8 [N, H, W, 3]}: every `stride`-th frame of each episode, in episode order,
    at most `max_frames` per view (so the tail of the result comes from the last episodes)."""
    chunks: dict[str, list[np.ndarray]] = {}
    total = 0
    for _, episode in iter_episodes(path, views):
        take = None
        for v, frames in episode.items():
            sel = np.asarray(frames[::stride])
            take = min(len(sel), max_frames - total) if take is None else take
            chunks.setdefault(v, []).append(sel[:take])
        total += take or 0
        if total >= max_frames:
            break
    if not chunks or total == 0:
        raise DataError(f"{path}: no frames found")
    out = {v: np.concatenate(c) for v, c in chunks.items()}
    for v, arr in out.items():
        _check_frames(arr, f"{path} view {v!r}")
    return out


def split_holdout(
    frames: dict[str, np.ndarray], holdout: int
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(train, held-out): the last `holdout` frames of each view are held out (last episodes)."""
    n = min(len(f) for f in frames.values())
    if n < holdout + 1:
        raise DataError(f"need more than holdout_frames={holdout} frames per view, have {n}")
    return (
        {v: f[: n - holdout] for v, f in frames.items()},
        {v: f[n - holdout : n] for v, f in frames.items()},
    )
