"""Image quality (PSNR, SSIM) and codebook statistics, in NumPy (float64), for reports and tests.

SSIM follows Wang et al. 2004: an 11x11 Gaussian window (sigma 1.5), K1 = 0.01, K2 = 0.03,
statistics over the 'valid' window positions, per channel, averaged over channels and positions.
"""

from __future__ import annotations

import numpy as np

PSNR_CAP_DB = 100.0  # PSNR of identical images (mse = 0) is reported as this, not inf


def _to_unit(x: np.ndarray) -> np.ndarray:
    """uint8 [0, 255] or float [0, 1] -> float64 [0, 1]."""
    x = np.asarray(x)
    return x.astype(np.float64) / 255.0 if x.dtype == np.uint8 else x.astype(np.float64)


def psnr(a: np.ndarray, b: np.ndarray, *, cap: float = PSNR_CAP_DB) -> np.ndarray:
    """PSNR in dB per image of a, b [..., H, W, C] (uint8, or float in [0, 1]) -> [...]."""
    a, b = _to_unit(a), _to_unit(b)
    mse = np.mean(np.square(a - b), axis=(-3, -2, -1))
    with np.errstate(divide="ignore"):
        db = 10.0 * np.log10(1.0 / mse)
    return np.minimum(db, cap)


def gaussian_window(size: int = 11, sigma: float = 1.5) -> np.ndarray:
    """1-D normalised Gaussian taps [size] (the 2-D window is its outer product)."""
    t = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-0.5 * np.square(t / sigma))
    return g / g.sum()


def _filter_valid(x: np.ndarray, taps: np.ndarray) -> np.ndarray:
    """Separable 'valid' filter of x [..., H, W, C] -> [..., H-k+1, W-k+1, C]."""
    k = len(taps)
    h, w = x.shape[-3], x.shape[-2]
    rows = sum(t * x[..., i : h - k + 1 + i, :, :] for i, t in enumerate(taps))
    return sum(t * rows[..., :, i : w - k + 1 + i, :] for i, t in enumerate(taps))


def ssim(
    a: np.ndarray, b: np.ndarray, *, window: int = 11, sigma: float = 1.5, k1=0.01, k2=0.03
) -> np.ndarray:
    """Mean SSIM per image of a, b [..., H, W, C] (uint8, or float in [0, 1]) -> [...]."""
    a, b = _to_unit(a), _to_unit(b)
    if a.shape != b.shape:
        raise ValueError(f"ssim: shapes differ, {a.shape} vs {b.shape}")
    if min(a.shape[-3:-1]) < window:
        raise ValueError(f"ssim: images {a.shape[-3:-1]} smaller than the {window}x{window} window")
    taps = gaussian_window(window, sigma)
    c1, c2 = k1**2, k2**2  # data range 1
    mu_a, mu_b = _filter_valid(a, taps), _filter_valid(b, taps)
    var_a = _filter_valid(a * a, taps) - mu_a**2
    var_b = _filter_valid(b * b, taps) - mu_b**2
    cov = _filter_valid(a * b, taps) - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    return np.mean(num / den, axis=(-3, -2, -1))


def codebook_stats(codes: np.ndarray, codebook_size: int) -> dict:
    """Usage (fraction of codes seen at least once) and perplexity exp(H) of a code histogram."""
    flat = np.asarray(codes).reshape(-1).astype(np.int64)
    if flat.size and (flat.min() < 0 or flat.max() >= codebook_size):
        raise ValueError(  # a bug upstream (a code table mix-up), not an input error
            f"codes span [{flat.min()}, {flat.max()}], outside a codebook of {codebook_size}"
        )
    counts = np.bincount(flat, minlength=codebook_size)
    p = counts / max(counts.sum(), 1)
    nz = p[p > 0]
    return {
        "usage": float(np.count_nonzero(counts) / codebook_size),
        "used_codes": int(np.count_nonzero(counts)),
        "perplexity": float(np.exp(-np.sum(nz * np.log(nz)))),
        "codebook_size": int(codebook_size),
        "tokens": int(counts.sum()),
    }
