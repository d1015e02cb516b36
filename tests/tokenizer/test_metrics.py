"""PSNR and SSIM against known values and an independent SciPy reference; the PNG writer."""

import zlib

import numpy as np
import pytest

from gr2jax.tokenizer import image_io, metrics


def _texture(seed=0, shape=(2, 32, 40, 3)):
    return np.random.default_rng(seed).uniform(0.2, 0.8, shape)


def test_psnr_identical_is_capped_and_known_offset_is_20db():
    x = _texture()
    assert np.all(metrics.psnr(x, x) == metrics.PSNR_CAP_DB)
    np.testing.assert_allclose(metrics.psnr(x, x + 0.1), 20.0, atol=1e-9)  # mse = 0.01


def test_psnr_of_uint8_frames_uses_the_255_range():
    a = np.full((1, 16, 16, 3), 100, np.uint8)
    b = a + np.uint8(5)  # mse = (5 / 255)^2
    np.testing.assert_allclose(metrics.psnr(a, b), 20 * np.log10(255 / 5), atol=1e-9)


def test_ssim_identical_is_one():
    x = _texture()
    np.testing.assert_allclose(metrics.ssim(x, x), 1.0, atol=1e-12)


def test_ssim_of_flat_images_matches_the_luminance_formula():
    a, b = np.full((20, 20, 3), 0.3), np.full((20, 20, 3), 0.5)
    c1 = 0.01**2
    want = (2 * 0.3 * 0.5 + c1) / (0.3**2 + 0.5**2 + c1)  # sigma = 0: only luminance is left
    np.testing.assert_allclose(metrics.ssim(a, b), want, rtol=1e-9)


def test_ssim_of_gaussian_noise_on_a_flat_image():
    rng = np.random.default_rng(0)
    a = np.full((128, 128, 3), 0.5)
    sigma = 0.1
    b = a + rng.normal(0, sigma, a.shape)
    c2 = 0.03**2
    # Luminance ~ 1, so SSIM ~ E[c2 / (v + c2)] over the windowed variance estimate v, whose mean
    # is m = sigma^2 (1 - sum w^2) and variance ~ 2 sigma^4 sum w^2 (w: the 2-D window); to second
    # order E[c2 / (v + c2)] = c2 / (m + c2) * (1 + Var v / (m + c2)^2).
    w2 = np.sum(np.outer(metrics.gaussian_window(), metrics.gaussian_window()) ** 2)
    m, var_v = sigma**2 * (1 - w2), 2 * sigma**4 * w2
    want = c2 / (m + c2) * (1 + var_v / (m + c2) ** 2)
    np.testing.assert_allclose(metrics.ssim(a, b), want, rtol=0.02)


def test_ssim_matches_scipy_reference_on_textures():
    ndimage = pytest.importorskip("scipy.ndimage")
    a = _texture(1, (24, 30, 3))
    b = np.clip(a + np.random.default_rng(2).normal(0, 0.05, a.shape), 0, 1)
    w = np.outer(metrics.gaussian_window(), metrics.gaussian_window())

    def filt(x):  # 'valid' positions of a full correlation
        out = np.stack([ndimage.correlate(x[..., c], w, mode="constant") for c in range(3)], -1)
        return out[5:-5, 5:-5]

    mu_a, mu_b = filt(a), filt(b)
    va, vb, cov = filt(a * a) - mu_a**2, filt(b * b) - mu_b**2, filt(a * b) - mu_a * mu_b
    c1, c2 = 0.01**2, 0.03**2
    ref = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (va + vb + c2))
    np.testing.assert_allclose(metrics.ssim(a, b), ref.mean(), rtol=1e-10)
    assert 0.3 < float(metrics.ssim(a, b)) < 0.99


def test_codebook_stats():
    s = metrics.codebook_stats(np.array([0, 1, 2, 3] * 5), 8)
    assert s["usage"] == 0.5 and s["used_codes"] == 4
    np.testing.assert_allclose(s["perplexity"], 4.0)
    with pytest.raises(ValueError, match="outside a codebook of 8"):
        metrics.codebook_stats(np.array([0, 8]), 8)  # would have read as more than 100% usage


def _decode_png(data: bytes) -> np.ndarray:
    """A minimal reader for our own unfiltered 8-bit RGB PNGs."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w, h = 8, b"", 0, 0
    while pos < len(data):
        n = int.from_bytes(data[pos : pos + 4], "big")
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        crc = int.from_bytes(data[pos + 8 + n : pos + 12 + n], "big")
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF
        if kind == b"IHDR":
            w, h = int.from_bytes(body[:4], "big"), int.from_bytes(body[4:8], "big")
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert np.all(rows[:, 0] == 0)
    return rows[:, 1:].reshape(h, w, 3)


def test_png_round_trip(tmp_path):
    img = np.random.default_rng(0).integers(0, 256, (7, 5, 3), dtype=np.uint8)
    path = image_io.write_png(tmp_path / "x.png", img)
    np.testing.assert_array_equal(_decode_png(path.read_bytes()), img)
    try:
        from PIL import Image
    except ImportError:
        return
    np.testing.assert_array_equal(np.asarray(Image.open(path).convert("RGB")), img)


def test_comparison_grid_layout():
    a = np.zeros((3, 4, 4, 3), np.uint8)
    b = np.full((3, 4, 4, 3), 9, np.uint8)
    g = image_io.comparison_grid(a, b, pad=1)
    assert g.shape == (2 * 5 + 1, 3 * 5 + 1, 3)
    assert np.all(g[1:5, 1:5] == 0) and np.all(g[6:10, 1:5] == 9)


def test_training_psnr_is_the_held_out_estimator():
    """The training batches' logged PSNR is the mean of per-frame PSNR, as the report's."""
    import jax.numpy as jnp

    from gr2jax.tokenizer.losses import reconstruction_loss

    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (3, 8, 8, 3)).astype(np.float32)
    noise = np.array([0.01, 0.2, 0.0], np.float32)[:, None, None, None]  # frame 2 is exact
    x_hat = np.clip(x + noise * rng.standard_normal(x.shape).astype(np.float32), -1, 1)
    _, parts = reconstruction_loss(jnp.asarray(x_hat), jnp.asarray(x), l1=1.0, l2=1.0)
    per_frame = metrics.psnr((x_hat + 1) / 2, (x + 1) / 2)  # float [0, 1]
    assert per_frame[2] == 100.0
    np.testing.assert_allclose(float(parts["psnr"]), per_frame.mean(), rtol=1e-4)
    # PSNR of the mean MSE, the old estimator, is far lower on such a batch.
    assert 10 * np.log10(4 / float(parts["mse"])) < per_frame.mean() - 20
