"""Frame sources for the tokenizer: the episode store, a .npz of frames, or synthetic frames.

Everything downstream sees `{view: uint8 [N, H, W, 3]}` (frames) or, per episode,
`(episode_index, {view: uint8 [T, H, W, 3]})`. The source string picks the reader:

    "path/to/store"      gr2jax.data.store.open_dataset(path): .meta["cameras"], .episode(i)
    "frames.npz"         every uint8 [N, H, W, 3] array in the file is a view (e.g. key "frames"),
                         read as a single episode
    "synthetic:N"        N procedurally drawn 64x64 frames, view "synthetic" (tests, smoke runs)
"""

from __future__ import annotations

import itertools
import tokenize
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gr2jax.errors import InputError

SYNTHETIC_VIEW = "synthetic"
SYNTHETIC_PREFIX = "synthetic:"


def is_synthetic(source: str | Path) -> bool:
    """Whether `source` names procedurally drawn frames ("synthetic:N") rather than a file."""
    return str(source).startswith(SYNTHETIC_PREFIX)


class DataError(InputError):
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


# What numpy raises on a corrupt member of an .npz: a bad zip entry, a bad deflate stream, a
# garbled .npy header (parsed with Python's tokenizer), a short read, an unknown compression.
_DAMAGED_MEMBER = (
    ValueError,
    EOFError,
    OSError,
    zipfile.BadZipFile,
    zlib.error,
    tokenize.TokenError,
    SyntaxError,
    NotImplementedError,
)


def _npz_views(path: Path) -> dict[str, np.ndarray]:
    try:
        f = np.load(path, allow_pickle=False)
    except _DAMAGED_MEMBER as e:  # truncated, pickled, not numpy
        raise DataError(f"{path}: not a readable .npz of frames ({e})") from None
    if not isinstance(f, np.lib.npyio.NpzFile):  # a bare .npy under an .npz name
        raise DataError(f"{path}: one array, not an .npz archive (save with np.savez)")
    with f:
        try:
            out = {k: f[k] for k in f.files if f[k].dtype == np.uint8 and f[k].ndim == 4}
        except _DAMAGED_MEMBER as e:
            raise DataError(f"{path}: a damaged array in the archive ({e})") from None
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
    if is_synthetic(source):
        return [SYNTHETIC_VIEW]
    path = Path(source)
    if not path.exists():
        raise DataError(f"frame source {source!r} does not exist")
    if path.suffix == ".npz":
        return list(_npz_views(path))
    return list(_open_store(path).meta["cameras"])


def iter_episodes(
    source: str, views: tuple[str, ...] | list[str] = (), *, skip_frameless: bool = False
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield (episode index, {view: uint8 [T, H, W, 3]}) in episode order. An episode stored
    without frames (make_data frames=sample) is a DataError, or skipped with skip_frameless
    (a frame sample for tokenizer training)."""
    if not source:
        raise DataError("no frame source given (set data=<store dir | frames.npz | synthetic:N>)")
    if is_synthetic(source):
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
        if not ds.has_frames(i):
            if skip_frameless:
                continue
            raise DataError(
                f"{path} episode {i} was written without frames (make_data frames=sample): "
                "its codes exist only in the token store made in the same pass; regenerate "
                "the dataset with frames=all to encode it with another tokenizer"
            )
        # The episode's sha256 is checked first, so a store is never built from an episode
        # changed on disk since it was written.
        frames = ds.episode(i, mmap=True, verify=True)["frames"]
        yield (
            i,
            {
                v: _check_frames(np.asarray(frames[v]), f"{path} episode {i} view {v!r}")
                for v in chosen
            },
        )


def _single_episode(source: str) -> bool:
    return is_synthetic(source) or Path(source).suffix == ".npz"


def _scene_ids(ds) -> dict[int, int]:
    """{episode index: scene id} of an episode store. The episodes cut from one simulated
    rollout share its randomised colours, lights and camera pose (same variant and seed in
    meta.json), so they are one scene; an episode without a seed (an imported video) is its
    own scene.

    Scenes are numbered variant by variant (A's in corpus order, then B's, ...; unseeded
    episodes last) so that `holdout_scenes`' every-k-th scene is a sample of every variant in
    proportion: the video corpus cycles the variants rollout by rollout, so numbered in corpus
    order every 20th scene would tend to share one variant (all of them, when no rollout is
    skipped).
    """
    first_seen: dict[tuple, int] = {}
    key_of = []
    for i in range(len(ds)):
        r = ds.record(i)
        seed = r.get("seed")
        key = (1, "", i) if seed is None else (0, str(r.get("variant")), seed)
        key_of.append(key)
        first_seen.setdefault(key, len(first_seen))
    order = sorted(first_seen, key=lambda k: (k[:2], first_seen[k]))
    scene_id = {k: n for n, k in enumerate(order)}
    return {i: scene_id[k] for i, k in enumerate(key_of)}


def spanning_stride(lengths: list[int], max_frames: int) -> int:
    """The smallest stride whose every-k-th frames of all episodes fit in max_frames.

    Frames are taken in episode order until max_frames, so with stride 1 a large corpus fills
    the budget from its first episodes alone: few scenes to learn from, and held-out episodes
    whose randomised colours, lights and camera poses training never saw.
    """
    longest = max(lengths, default=1)
    stride = min(max(1, -(-sum(lengths) // max_frames)), longest)
    # Every episode gives at least its first frame, so with more episodes than max_frames no
    # stride fits: the longest episode's length (one frame each) is the most a stride can do.
    while stride < longest and sum(-(-n // stride) for n in lengths) > max_frames:
        stride += 1
    return stride


def load_frames(
    source: str,
    views: tuple[str, ...] | list[str] = (),
    max_frames: int = 20000,
    *,
    stride: int = 0,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """({view: uint8 [N, H, W, 3]}, scene [N] int): every `stride`-th frame of each episode,
    in episode order, at most `max_frames` per view; stride 0 = `spanning_stride`, so the frames
    cover the whole dataset. `scene` names the scene (see `_scene_ids`) of each frame."""
    if stride < 0:
        raise DataError(f"frame stride must be >= 0 (0 = span the dataset), got {stride}")
    episodes = iter_episodes(source, views, skip_frameless=True)  # a frame sample serves
    first = next(episodes, None)  # iter_episodes checks the source and the views first
    if _single_episode(source):  # its one episode is in memory: its length is at hand
        lengths = [] if first is None else [min(len(f) for f in first[1].values())]
        scene_of = {0: 0}
    else:  # a store: lengths and scenes from its meta.json, no frames read
        ds = _open_store(Path(source))
        framed = [i for i in range(len(ds)) if ds.has_frames(i)]
        lengths, scene_of = [int(ds.episode_lengths[i]) for i in framed], _scene_ids(ds)
    if stride == 0:
        stride = spanning_stride(lengths, max_frames)
    chunks: dict[str, list[np.ndarray]] = {}
    scene: list[np.ndarray] = []
    total = 0
    for index, frames_of in itertools.chain([first] if first else [], episodes):
        take = None
        for v, frames in frames_of.items():
            sel = np.asarray(frames[::stride])
            take = min(len(sel), max_frames - total) if take is None else take
            chunks.setdefault(v, []).append(sel[:take])
        scene.append(np.full(take or 0, scene_of.get(index, index), np.int64))
        total += take or 0
        if total >= max_frames:
            break
    if not chunks or total == 0:
        raise DataError(f"{source}: no frames found")
    out = {v: np.concatenate(c) for v, c in chunks.items()}
    for v, arr in out.items():
        _check_frames(arr, f"{source} view {v!r}")
    return out, np.concatenate(scene)


def frames_from_dataset(
    source: str,
    views: tuple[str, ...] | list[str] = (),
    max_frames: int = 20000,
    *,
    stride: int = 0,
) -> dict[str, np.ndarray]:
    """{view: uint8 [N, H, W, 3]}: `load_frames` without the scene of each frame."""
    return load_frames(source, views, max_frames, stride=stride)[0]


def holdout_scenes(scene: np.ndarray, holdout: int, every: int = 20) -> list[int]:
    """The scenes held out of training: every `every`-th (spread over the corpus and, as
    `_scene_ids` numbers them, over the variants, so all variants and randomisations are
    judged; the last one when there are fewer), plus more from the end until they hold
    `holdout` frames; at least one scene stays for training."""
    if every < 2:
        raise DataError(f"holdout every={every}: must be >= 2 (every k-th scene held out)")
    ids = [int(i) for i in np.unique(scene)]
    if len(ids) < 2:
        raise DataError(f"holding out whole scenes needs at least 2 scenes, have {len(ids)}")
    held = ids[every - 1 :: every] or [ids[-1]]
    counts = dict(zip(*np.unique(scene, return_counts=True), strict=True))
    for extra in reversed(ids):
        if sum(counts[i] for i in held) >= holdout or len(held) >= len(ids) - 1:
            break
        if extra not in held:
            held.append(extra)
    if sum(counts[i] for i in held) < holdout:
        raise DataError(
            f"holdout_frames={holdout}: the held-out scenes {sorted(held)} have only "
            f"{sum(counts[i] for i in held)} frames (at least one scene must stay for "
            "training); lower holdout_frames or use more episodes"
        )
    return sorted(held)


def even_indices(total: int, n: int) -> np.ndarray:
    """n indices spread evenly over range(total), first and last included (n <= total)."""
    return np.round(np.linspace(0, total - 1, n)).astype(np.int64)


def evenly_picked(frames: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """n frames per view spread evenly over each view's frames (a sample across the corpus)."""
    return {v: f[even_indices(len(f), min(n, len(f)))] for v, f in frames.items()}


def holdout_rows(
    scene: np.ndarray, holdout: int, every: int = 20
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """(held-out scene ids, bool [N] frames of those scenes, the `holdout` rows picked evenly
    among them): `split_holdout`'s choice, for callers that label the held-out frames."""
    scene = np.asarray(scene)
    held_ids = holdout_scenes(scene, holdout, every)
    # The held-out scenes' frames that are not picked are used by neither side.
    held = np.isin(scene, held_ids)
    rows = np.flatnonzero(held)
    return held_ids, held, rows[even_indices(len(rows), holdout)]


def scene_variants(source: str) -> dict[int, str | None]:
    """{scene id (as `load_frames` numbers them): its variant}; None for an episode without a
    seed or variant, and for every frame source that is not an episode store."""
    if _single_episode(source):
        return {0: None}
    ds = _open_store(Path(source))
    out: dict[int, str | None] = {}
    for index, sid in _scene_ids(ds).items():
        r = ds.record(index)
        out[sid] = r.get("variant") if r.get("seed") is not None else None
    return out


def split_holdout(
    frames: dict[str, np.ndarray],
    holdout: int,
    scene: np.ndarray | None = None,
    *,
    every: int = 20,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], list[int] | None]:
    """(train, held-out {view: [holdout, H, W, 3]}, held-out scene ids or None).

    With `scene` (the scene of each frame, from `load_frames`) the held-out frames are
    `holdout` frames picked evenly from the `holdout_scenes`, whole scenes training never sees.
    Without it (or with a single scene) the last `holdout` frames are held out (ids: None).
    """
    n = min(len(f) for f in frames.values())
    if n < holdout + 1:
        raise DataError(f"need more than holdout_frames={holdout} frames per view, have {n}")
    frames = {v: f[:n] for v, f in frames.items()}
    if scene is None or len(np.unique(scene[:n])) < 2:
        return (
            {v: f[: n - holdout] for v, f in frames.items()},
            {v: f[n - holdout :] for v, f in frames.items()},
            None,
        )
    held_ids, held, pick = holdout_rows(scene[:n], holdout, every)
    return (
        {v: f[~held] for v, f in frames.items()},
        {v: f[pick] for v, f in frames.items()},
        held_ids,
    )
