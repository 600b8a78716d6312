"""Tests of scripts/temporal_bounds.py: the classical multi-frame bounds, known answers."""

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / 'scripts' / 'temporal_bounds.py'
_SPEC = importlib.util.spec_from_file_location('temporal_bounds', _PATH)
tb = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(tb)


def _smooth(shape, seed=0):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(0, 255, shape), (0, 0), 2.0) * 3 - 255 + 128


def test_a_whole_pixel_fourier_shift_is_a_roll():
    # Odd sizes: no Nyquist bin, whose shifted phase a real image cannot hold.
    image = _smooth((33, 47, 3))
    np.testing.assert_allclose(tb.fourier_shift(image, 3, -2), np.roll(image, (-2, 3), (0, 1)),
                               atol=1e-9)
    half = tb.fourier_shift(tb.fourier_shift(image, 0.5, 0.25), -0.5, -0.25)
    np.testing.assert_allclose(half, image, atol=1e-9)


def test_the_wiener_filter_undoes_a_blur_without_noise():
    image = _smooth((40, 40, 3), 1)
    otf = tb.gaussian_otf(40, 40, 1.0)
    blurred = np.real(np.fft.ifft2(np.fft.fft2(image, axes=(0, 1)) * otf[..., None],
                                   axes=(0, 1)))
    np.testing.assert_allclose(tb.wiener(blurred, otf, 1e-12), image, atol=1e-3)


def test_three_aligned_frames_deblur_no_worse_than_one():
    clean = np.clip(_smooth((64, 80, 3), 2), 0, 255)
    out = tb.deblur_bound(clean, 2.0, np.random.default_rng(0))
    assert out['1 frame'] > out['input']
    assert out['3 frames aligned'] >= out['1 frame'] - 0.05


@pytest.mark.parametrize('kernel', ['cubic', 'area'])
def test_back_projection_of_still_frames_is_that_of_one(kernel):
    # Three identical frames and zero flows: every residual is frame t's, so three frames
    # give exactly the one-frame estimate; and that estimate re-degrades closer to the input
    # than the bicubic upsampling does.
    hr = np.clip(_smooth((48, 64, 3), 3), 0, 255).astype(np.float32)
    flag = {'cubic': cv2.INTER_CUBIC, 'area': cv2.INTER_AREA}[kernel]

    def down(x):
        return cv2.resize(x, (16, 12), interpolation=flag)

    def up(x):
        return cv2.resize(x, (64, 48), interpolation=cv2.INTER_CUBIC)

    lr = np.round(down(hr))
    zero = np.zeros((48, 64, 2), np.float32)
    one = tb.back_projection([lr], [], [], down, up)
    three = tb.back_projection([lr] * 3, [zero] * 2, [zero] * 2, down, up)
    np.testing.assert_allclose(three, one, atol=1e-3)
    assert np.abs(down(one) - lr).mean() < np.abs(down(up(lr)) - lr).mean()
    # From another start (a network's output): no iteration keeps it, each one moves it
    # towards the frames.
    start = up(lr) + 5.0
    np.testing.assert_array_equal(tb.back_projection([lr], [], [], down, up, iterations=0,
                                                     start=start), start)
    moved = tb.back_projection([lr], [], [], down, up, iterations=3, start=start)
    assert np.abs(down(moved) - lr).mean() < np.abs(down(start) - lr).mean()
