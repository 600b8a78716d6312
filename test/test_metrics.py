"""metrics: PSNR and SSIM with known answers."""

import math

import numpy as np
import pytest
from sparse_enhance import metrics


def test_psnr_known_answers():
    a = np.zeros((4, 4, 3), np.uint8)
    assert metrics.psnr(a, a) == math.inf
    b = a.copy()
    b[...] = 1   # MSE 1: 20 log10(255)
    assert metrics.psnr(b, a) == pytest.approx(20 * math.log10(255.0), abs=1e-12)
    c = a.copy()
    c[0, 0, 0] = 255   # MSE 255^2 / 48; uint8 differences do not wrap around
    assert metrics.psnr(a, c) == pytest.approx(10 * math.log10(48.0), abs=1e-12)
    assert metrics.psnr(c, a) == metrics.psnr(a, c)


def test_psnr_from_mse_and_peak():
    assert metrics.psnr_from_mse(0.0) == math.inf
    assert metrics.psnr_from_mse(255.0 ** 2) == 0.0
    assert metrics.psnr_from_mse(1e-2, peak=1.0) == pytest.approx(20.0, abs=1e-12)
    x = np.full((2, 3, 5, 5), 0.5)
    assert metrics.psnr(x + 0.1, x, peak=1.0) == pytest.approx(20.0, abs=1e-9)


def test_ssim_of_identical_images_is_one():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (32, 40, 3), dtype=np.uint8)
    assert metrics.ssim(image, image) == pytest.approx(1.0, abs=1e-12)
    noisy = np.clip(image + rng.normal(0, 20, image.shape), 0, 255).astype(np.uint8)
    assert metrics.ssim(noisy, image) < 0.99


def test_ssim_of_a_constant_offset_is_the_luminance_term():
    # Constant images: no variance, so SSIM is (2 a b + C1) / (a^2 + b^2 + C1), C1 = (0.01 L)^2.
    a, b = 100.0, 130.0
    c1 = (0.01 * 255) ** 2
    expected = (2 * a * b + c1) / (a * a + b * b + c1)
    x = np.full((24, 24, 3), a, np.uint8)
    y = np.full((24, 24, 3), b, np.uint8)
    assert metrics.ssim(y, x) == pytest.approx(expected, abs=1e-12)


def test_ssim_settings_are_wang_2004():
    from skimage.metrics import structural_similarity
    rng = np.random.default_rng(1)
    x = rng.integers(0, 256, (30, 30, 3), dtype=np.uint8)
    y = np.clip(x + rng.normal(0, 15, x.shape), 0, 255).astype(np.uint8)
    wang = structural_similarity(x, y, channel_axis=2, data_range=255, gaussian_weights=True,
                                 sigma=1.5, use_sample_covariance=False)
    assert metrics.ssim(y, x) == wang
    assert metrics.psnr_ssim(y, x) == (metrics.psnr(y, x), wang)
    # The 7x7 uniform window (skimage's default) is a different figure.
    assert metrics.ssim(y, x) != structural_similarity(x, y, channel_axis=2, data_range=255)
