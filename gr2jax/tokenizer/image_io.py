"""A dependency-free PNG writer (zlib + struct) and the originals/reconstructions grid."""

from __future__ import annotations

import os
import struct
import tempfile
import zlib
from pathlib import Path

import numpy as np


def _chunk(kind: bytes, data: bytes) -> bytes:
    body = kind + data
    return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def png_bytes(image: np.ndarray) -> bytes:
    """uint8 [H, W, 3] (or [H, W]) -> PNG file bytes (8-bit RGB / grey, no filtering)."""
    image = np.asarray(image)
    if (
        image.dtype != np.uint8
        or image.ndim not in (2, 3)
        or (image.ndim == 3 and image.shape[2] != 3)
    ):
        raise ValueError(
            f"png: expected uint8 [H, W, 3] or [H, W], got {image.dtype} {image.shape}"
        )
    h, w = image.shape[:2]
    colour = 2 if image.ndim == 3 else 0
    rows = np.ascontiguousarray(image).reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()  # filter 0 per row
    header = struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(raw, 6))
        + _chunk(b"IEND", b"")
    )


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write atomically (temporary file in the same directory, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(png_bytes(image))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def comparison_grid(
    originals: np.ndarray, reconstructions: np.ndarray, *, pad: int = 2, scale: int = 1
) -> np.ndarray:
    """originals, reconstructions uint8 [N, H, W, 3] -> [2 rows of N tiles] uint8 image.

    Row 0: originals, row 1: reconstructions of the same frames, separated by white padding.
    """
    if originals.shape != reconstructions.shape:
        raise ValueError(f"grid: {originals.shape} vs {reconstructions.shape}")
    n, h, w, _ = originals.shape
    tiles = np.stack([originals, reconstructions])  # [2, N, H, W, 3]
    if scale > 1:
        tiles = tiles.repeat(scale, axis=2).repeat(scale, axis=3)
        h, w = h * scale, w * scale
    grid = np.full((2 * (h + pad) + pad, n * (w + pad) + pad, 3), 255, np.uint8)
    for r in range(2):
        for c in range(n):
            y, x = pad + r * (h + pad), pad + c * (w + pad)
            grid[y : y + h, x : x + w] = tiles[r, c]
    return grid


def stack_vertically(images: list[np.ndarray], pad: int = 4) -> np.ndarray:
    """Stack uint8 [H_i, W_i, 3] images top to bottom on a white canvas (widths may differ)."""
    width = max(im.shape[1] for im in images)
    height = sum(im.shape[0] for im in images) + pad * (len(images) - 1)
    canvas = np.full((height, width, 3), 255, np.uint8)
    y = 0
    for im in images:
        canvas[y : y + im.shape[0], : im.shape[1]] = im
        y += im.shape[0] + pad
    return canvas
