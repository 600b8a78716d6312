"""Tests of sparse_enhance.core.feedback: known answers of the recursive temporal feedback."""

import numpy as np
import pytest
from sparse_enhance.core.feedback import (AGREEMENT_SIGMA, noise_gain, NOISE_KERNEL,
                                          noise_level, NOISE_RAMP, temporal_feedback)

H, W = 24, 32


def _grid(shift_x=0.0):
    x, y = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    return np.dstack([x + np.float32(shift_x), y])


def _flat(level):
    return np.full((H, W, 3), level, np.uint8)


def _valid(value=True):
    return np.full((H, W), value, bool)


def test_the_previous_output_pulls_each_pixel_by_gain_times_the_agreement():
    # Flat 100 and a previous 102: the grey cell means differ by 2 levels everywhere, so the
    # agreement is exp(-(2 / 255 / sigma)^2) = 0.906 and the pixel moves 0.5 x 0.906 x 2 =
    # 0.91 levels: 101 after rounding.
    agreement = np.exp(-((2 / 255) / AGREEMENT_SIGMA) ** 2)
    assert 0.90 < agreement < 0.91
    out = temporal_feedback(_flat(100), _flat(102), _grid(), _valid(), 0.5, 4)
    np.testing.assert_array_equal(out, 101)
    # Gain 0 or no flow to frame t-1: frame t's output as it is.
    np.testing.assert_array_equal(temporal_feedback(_flat(100), _flat(102), _grid(), _valid(),
                                                    0.0, 4), 100)
    np.testing.assert_array_equal(temporal_feedback(_flat(100), _flat(102), _grid(),
                                                    _valid(False), 0.9, 4), 100)


def test_a_previous_output_that_disagrees_is_not_blended_in():
    # 60 levels apart: the agreement is exp(-(60 / 255 / 0.025)^2), nothing.
    out = temporal_feedback(_flat(100), _flat(160), _grid(), _valid(), 0.9, 255)
    np.testing.assert_array_equal(out, 100)


def test_the_clamp_keeps_a_pixel_within_its_neighbours_range_in_frame_t():
    # One bright pixel of the previous output (a moving object's edge, say) in an otherwise
    # agreeing frame: the agreement over cells stays high, but the clamp lets it pull the
    # pixel no further than clamp levels beyond frame t's 3 x 3 range (100 .. 100).
    previous = _flat(100)
    previous[10, 12] = 250
    clamped = temporal_feedback(_flat(100), previous, _grid(), _valid(), 0.9, 4)
    assert 101 <= clamped[10, 12, 0] <= 104
    clamped[10, 12] = 100
    np.testing.assert_array_equal(clamped, 100)
    free = temporal_feedback(_flat(100), previous, _grid(), _valid(), 0.9, 255)
    assert free[10, 12, 0] > 150


def test_the_previous_output_is_sampled_where_the_map_says():
    # Frame t's output is a texture; the previous output is the same texture moved 3 px
    # right and 2 levels brighter. With the map p + (3, 0) the warp finds it (the agreement
    # of a 2-level offset, 0.906), with the identity map it does not (a texture 3 px off).
    rng = np.random.default_rng(0)
    output = rng.integers(40, 200, (H, W, 3), dtype=np.uint8)
    previous = np.ascontiguousarray(np.roll(output, 3, axis=1) + 2)
    out = temporal_feedback(output, previous, _grid(3.0), _valid(), 0.5, 4)
    inside = np.s_[2:-2, 2:-6]
    np.testing.assert_array_equal(out[inside], output[inside] + 1)
    wrong = temporal_feedback(output, previous, _grid(), _valid(), 0.5, 4)
    assert np.abs(wrong.astype(int) - output).mean() < 0.5
    # In place (out=output): the same values.
    inplace = output.copy()
    assert temporal_feedback(inplace, previous, _grid(3.0), _valid(), 0.5, 4,
                             out=inplace) is inplace
    np.testing.assert_array_equal(inplace, out)


def test_the_noise_estimate_reads_white_noise_and_ignores_planes():
    # A ramp (a plane) reads 0; white noise of sigma 10 per channel reads its grey share,
    # 10 x sqrt(0.299^2 + 0.587^2 + 0.114^2) = 6.68 levels.
    x, y = np.meshgrid(np.arange(320.0), np.arange(240.0))
    plane = np.repeat((40 + 0.3 * x + 0.2 * y)[..., None], 3, axis=2)
    assert noise_level(np.rint(plane).astype(np.uint8)) < 0.6
    noisy = np.random.default_rng(0).normal(plane, 10.0)
    noisy = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    level = noise_level(noisy)
    assert abs(level - 6.68) < 0.35
    # The kernel's definition, through OpenCV: the same mean absolute response.
    import cv2
    grey = cv2.cvtColor(noisy, cv2.COLOR_RGB2GRAY).astype(np.float32)
    response = cv2.filter2D(grey, cv2.CV_32F, NOISE_KERNEL.astype(np.float32))[1:-1, 1:-1]
    assert level == pytest.approx(np.sqrt(np.pi / 2) / 6 * np.abs(response).mean(), rel=1e-5)
    assert abs(noise_level(noisy, row_step=4) - level) < 0.2


def test_the_gain_ramps_with_the_noise():
    low, high = NOISE_RAMP
    assert noise_gain(0.0) == noise_gain(low) == 0.0
    assert noise_gain(high) == noise_gain(50.0) == 1.0
    assert noise_gain((low + high) / 2) == pytest.approx(0.5)


@pytest.mark.parametrize('change, match', [
    ({'output': np.zeros((H, W, 3), np.float32)}, 'uint8'),
    ({'previous': np.zeros((H, W + 1, 3), np.uint8)}, 'shape'),
    ({'sample_map': np.zeros((H, W, 3), np.float32)}, 'do not fit'),
    ({'valid': np.zeros((H + 1, W), bool)}, 'do not fit'),
    ({'gain': 1.0}, 'gain'),
    ({'clamp': -1}, 'clamp'),
    ({'out': np.zeros((H, W, 3), np.float32)}, 'out must'),
])
def test_bad_arguments_are_clear_errors(change, match):
    args = {'output': _flat(1), 'previous': _flat(1), 'sample_map': _grid(),
            'valid': _valid(), 'gain': 0.5, 'clamp': 4}
    args.update(change)
    with pytest.raises(ValueError, match=match):
        temporal_feedback(**args)
