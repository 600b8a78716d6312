"""Tests of the blind Gaussian deconvolution (core/deconvolve.py) on synthetic frames."""

import cv2
import numpy as np
import pytest
from sparse_enhance.core import deconvolve as dc


def _scene(seed=0, shape=(160, 240)):
    """Return a frame of flat patches with step edges, as sharp as a camera gives them."""
    rng = np.random.default_rng(seed)
    small = rng.integers(20, 236, (shape[0] // 16, shape[1] // 16, 3)).astype(np.uint8)
    blocks = cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    return cv2.GaussianBlur(blocks.astype(np.float32), (0, 0), 0.8)


def _blurred(frame, sigma):
    out = frame if sigma == 0 else cv2.GaussianBlur(frame, (0, 0), sigma)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _psnr(x, y):
    return 10 * np.log10(255.0 ** 2 / np.mean((x.astype(np.float64) - y) ** 2))


def test_the_estimate_grows_as_the_blur_in_quadrature():
    # The estimate is sqrt(total^2 - SHARP_SIGMA^2), total^2 = what the frame had + sigma^2:
    # est(sigma)^2 - est(0)^2 = sigma^2, whatever the frame's own blur.
    frame = _scene()
    base = dc.estimate_blur_sigma(_blurred(frame, 0)) ** 2
    for sigma in (1.0, 2.0, 3.0):
        est = dc.estimate_blur_sigma(_blurred(frame, sigma))
        assert est ** 2 - base == pytest.approx(sigma ** 2, rel=0.12), sigma
    grey = cv2.cvtColor(_blurred(frame, 2.0), cv2.COLOR_RGB2GRAY)
    assert dc.estimate_blur_sigma(grey) == pytest.approx(
        dc.estimate_blur_sigma(_blurred(frame, 2.0)), abs=1e-6)


def test_a_frame_without_edges_has_no_blur_to_undo():
    flat = np.full((64, 80, 3), 120, np.uint8)
    assert dc.estimate_blur_sigma(flat) == 0.0
    np.testing.assert_array_equal(dc.blind_deconvolve(flat), flat)
    assert dc.estimate_blur_sigma(np.zeros((4, 4, 3), np.uint8)) == 0.0


def test_the_deconvolution_with_the_known_blur_restores_the_frame():
    frame = _scene(1)
    sharp = _blurred(frame, 0)
    for sigma in (1.0, 2.0, 3.0):
        blurred = _blurred(frame, sigma)
        out = dc.wiener_deconvolve(blurred, sigma)
        assert out.dtype == np.uint8 and out.shape == blurred.shape
        assert _psnr(out, sharp) > _psnr(blurred, sharp) + 2.5, sigma
    # Blind: the estimated blur does nearly as well as the known one.
    blurred = _blurred(frame, 2.0)
    blind = dc.blind_deconvolve(blurred)
    assert _psnr(blind, sharp) > _psnr(dc.wiener_deconvolve(blurred, 2.0), sharp) - 1.5
    assert _psnr(blind, sharp) > _psnr(blurred, sharp) + 2.5


def test_the_filter_keeps_flat_frames_and_small_blurs_as_they_are():
    flat = np.full((50, 70, 3), 200, np.uint8)
    np.testing.assert_array_equal(dc.wiener_deconvolve(flat, 2.0), flat)   # gain 1/(1+lambda)
    frame = _blurred(_scene(2), 1.0)
    np.testing.assert_array_equal(dc.wiener_deconvolve(frame, dc.MIN_SIGMA / 2), frame)
    # Above MAX_SIGMA the filter is MAX_SIGMA's; one grey plane like a colour channel.
    np.testing.assert_array_equal(dc.wiener_deconvolve(frame, 9.0),
                                  dc.wiener_deconvolve(frame, dc.MAX_SIGMA))
    grey = np.ascontiguousarray(frame[..., 1])
    np.testing.assert_array_equal(dc.wiener_deconvolve(grey, 2.0),
                                  dc.wiener_deconvolve(frame, 2.0)[..., 1])


def test_gradient_sparsity_known_answers():
    assert dc.gradient_sparsity(np.full((20, 30), 77, np.uint8)) == 0.0
    step = np.zeros((20, 30), np.uint8)
    step[:, 15:] = 100
    # One vertical edge: Sobel x is 400 in two columns of every row (the reflected border
    # keeps the edge), Sobel y 0: 40 equal values, l1 / l2 = sqrt(40).
    assert dc.gradient_sparsity(step) == pytest.approx(np.sqrt(40.0), rel=1e-6)
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (20, 30)).astype(np.uint8)
    assert dc.gradient_sparsity(noise) > 3 * dc.gradient_sparsity(step)


def test_a_deconvolution_that_rings_is_not_kept(monkeypatch):
    # The right Gaussian sharpens the frame (its gradients as sparse as before); a kernel the
    # blur is not (here: sigma 3 for a sigma-1 blur, as a Gaussian's inverse behaves on a long
    # motion blur) rings, and the frame goes on as it is.
    frame = _scene(3)
    blurred = _blurred(frame, 1.0)
    right = dc.wiener_deconvolve(blurred, 1.0)
    wrong = dc.wiener_deconvolve(blurred, 3.0)
    before = dc.gradient_sparsity(blurred)
    assert dc.gradient_sparsity(right) < dc.MAX_SPARSITY_RATIO * before
    assert dc.gradient_sparsity(wrong) > dc.MAX_SPARSITY_RATIO * before
    monkeypatch.setattr(dc, '_estimate', lambda *gradients: 1.0)
    np.testing.assert_array_equal(dc.blind_deconvolve(blurred), right)
    monkeypatch.setattr(dc, '_estimate', lambda *gradients: 3.0)
    np.testing.assert_array_equal(dc.blind_deconvolve(blurred), blurred)


def test_small_frames_pass_through_the_padding():
    # Frames smaller than the reflect padding keep their shape and dtype.
    rng = np.random.default_rng(4)
    for height, width in ((8, 11), (20, 23)):
        frame = cv2.GaussianBlur(rng.integers(0, 256, (height, width, 3)).astype(np.uint8),
                                 (0, 0), 2.0)
        out = dc.wiener_deconvolve(frame, 2.0)
        assert out.shape == frame.shape and out.dtype == np.uint8
        assert dc.blind_deconvolve(frame).shape == frame.shape
