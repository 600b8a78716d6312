"""Tests of sparse_enhance.core.area: OpenCV's INTER_AREA cell means, as numba kernels."""

import cv2
import numpy as np
import pytest

from sparse_enhance.core.area import area_means, area_weights, depth_means, masked_gray_means

# (height, width) of the source and (h, w) of the grid: KITTI's fractional 4-pixel cells,
# an exact 4x downscale, odd small sizes, the fill's ceil grid and a one-cell grid.
SHAPES = [(375, 1242, 93, 310), (372, 1240, 93, 310), (375, 1242, 94, 311), (10, 7, 3, 2),
          (9, 9, 9, 9), (5, 6, 1, 1)]


def test_area_weights_of_an_exact_downscale_are_the_cell_means():
    first, first_w, second, second_w = area_weights(8, 2)
    np.testing.assert_array_equal(first, [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_allclose(first_w, 0.25)
    np.testing.assert_array_equal(second, -1)
    np.testing.assert_array_equal(second_w, 0)


def test_area_weights_split_a_pixel_cut_by_a_cell_border():
    # 5 pixels into 2 cells of 2.5: pixel 2 is half in each.
    first, first_w, second, second_w = area_weights(5, 2)
    np.testing.assert_array_equal(first, [0, 0, 0, 1, 1])
    np.testing.assert_array_equal(second, [-1, -1, 1, -1, -1])
    np.testing.assert_allclose(first_w, [0.4, 0.4, 0.2, 0.4, 0.4], rtol=1e-6)
    np.testing.assert_allclose(second_w, [0, 0, 0.2, 0, 0], rtol=1e-6)
    # Every cell's weights sum to 1 (a mean).
    sums = np.zeros(2)
    np.add.at(sums, first, first_w)
    np.add.at(sums, second[second >= 0], second_w[second >= 0])
    np.testing.assert_allclose(sums, 1.0, rtol=1e-6)


@pytest.mark.parametrize('src, dst', [(4, 5), (4, 0)])
def test_area_weights_refuse_an_upscale(src, dst):
    with pytest.raises(ValueError, match='cells <= pixels'):
        area_weights(src, dst)


@pytest.mark.parametrize('height, width, h, w', SHAPES)
@pytest.mark.parametrize('channels', [None, 1, 3])
def test_area_means_equal_cv2_inter_area(height, width, h, w, channels):
    rng = np.random.default_rng(0)
    shape = (height, width) if channels is None else (height, width, channels)
    planes = (rng.random(shape) * 255).astype(np.float32)
    expected = cv2.resize(planes, (w, h), interpolation=cv2.INTER_AREA)
    got = area_means(planes, (w, h))
    assert got.shape == expected.reshape(got.shape).shape
    np.testing.assert_allclose(got, expected.reshape(got.shape), rtol=1e-6, atol=1e-4)


def test_area_means_of_a_constant_are_the_constant():
    np.testing.assert_allclose(area_means(np.full((375, 1242), 7.5, np.float32), (310, 93)),
                               7.5, rtol=1e-6)


@pytest.mark.parametrize('height, width, h, w', SHAPES[:4])
def test_masked_gray_means_equal_the_resize_of_the_weighted_planes(height, width, h, w):
    rng = np.random.default_rng(1)
    gray_t = rng.integers(0, 256, (height, width), np.uint8)
    gray_k = rng.integers(0, 256, (height, width), np.uint8)
    mask = rng.random((height, width)) < 0.7
    mask[:height // 3] = False      # whole rows without a valid pixel are skipped
    weight = mask.view(np.uint8)
    planes = cv2.merge([weight, gray_t * weight, gray_k * weight]).astype(np.float32)
    expected = cv2.resize(planes, (w, h), interpolation=cv2.INTER_AREA).reshape(h, w, 3)
    np.testing.assert_allclose(masked_gray_means(gray_t, gray_k, mask, (w, h)), expected,
                               rtol=1e-6, atol=1e-4)


def test_masked_gray_means_refuse_colour_images():
    image = np.zeros((4, 4, 3), np.uint8)
    with pytest.raises(ValueError, match='uint8 grey images'):
        masked_gray_means(image, image, np.ones((4, 4), bool), (2, 2))


def test_depth_means_equal_two_resizes_and_ignore_uncovered_pixels():
    rng = np.random.default_rng(2)
    depth = (rng.random((375, 1242)) * 50).astype(np.float32)
    depth[rng.random(depth.shape) < 0.5] = 0.0
    depth[0, :4] = -1.0             # not covered, whatever its value
    depth[1, :4] = np.nan
    covered = (depth > 0).astype(np.float32)
    mean_depth, share = depth_means(depth, (311, 94))
    np.testing.assert_allclose(
        mean_depth, cv2.resize(np.where(depth > 0, depth, 0).astype(np.float32), (311, 94),
                               interpolation=cv2.INTER_AREA), rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(share, cv2.resize(covered, (311, 94),
                                                 interpolation=cv2.INTER_AREA),
                               rtol=1e-6, atol=1e-6)
