"""Known-answer tests of the Eq. 1 flow and the confidence cues (sparse_enhance.core.flow)."""

import cv2
import numpy as np
import pytest

from sparse_enhance.core.flow import (depth_flow, flow_confidence, gray_float,
                                      photometric_confidence, sweep_confidence)
from sparse_enhance.core.geometry import euler_to_matrix

K = np.array([[700.0, 0.0, 320.0], [0.0, 690.0, 120.0], [0.0, 0.0, 1.0]])
SIZE = (640, 240)


def _random_points(rng: np.random.Generator, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    uv = np.stack([rng.uniform(0, 639, n), rng.uniform(0, 239, n)], axis=1)
    depth = rng.uniform(2.0, 60.0, n)
    rays = np.linalg.solve(K, np.concatenate([uv, np.ones((n, 1))], axis=1).T).T
    return rays * depth[:, None], uv


def test_identity_motion_gives_zero_flow():
    points, _ = _random_points(np.random.default_rng(0))
    flow, valid = depth_flow(points, np.eye(4), K, SIZE)
    assert valid.all()
    np.testing.assert_array_equal(flow, 0.0)


def test_pure_rotation_gives_the_homography():
    points, uv = _random_points(np.random.default_rng(1))
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(0.01, -0.02, 0.015)
    flow, valid = depth_flow(points, T, K)
    H = K @ T[:3, :3] @ np.linalg.inv(K)
    mapped = (H @ np.concatenate([uv, np.ones((len(uv), 1))], axis=1).T).T
    expected = mapped[:, :2] / mapped[:, 2:] - uv
    assert valid.all()
    np.testing.assert_allclose(flow, expected, atol=2e-3)


@pytest.mark.parametrize('t', [(0.5, 0.0, 0.0), (0.2, -0.1, 1.0), (0.0, 0.0, -0.8)])
def test_translation_on_fronto_parallel_plane_gives_analytic_flow(t):
    d = 10.0
    u, v = np.meshgrid(np.arange(0, 640, 37.0), np.arange(0, 240, 29.0))
    u, v = u.ravel(), v.ravel()
    points = np.stack([(u - K[0, 2]) * d / K[0, 0], (v - K[1, 2]) * d / K[1, 1],
                       np.full_like(u, d)], axis=1)
    T = np.eye(4)
    T[:3, 3] = t
    flow, valid = depth_flow(points, T, K)
    # A plane Z = d moved by t: u' - cx = ((u - cx) d + fx tx) / (d + tz), same for v.
    expected_u = ((u - K[0, 2]) * d + K[0, 0] * t[0]) / (d + t[2]) + K[0, 2] - u
    expected_v = ((v - K[1, 2]) * d + K[1, 1] * t[1]) / (d + t[2]) + K[1, 2] - v
    assert valid.all()
    np.testing.assert_allclose(flow[:, 0], expected_u, atol=2e-3)
    np.testing.assert_allclose(flow[:, 1], expected_v, atol=2e-3)


def test_points_leaving_frame_k_are_invalid_with_zero_flow():
    points = np.array([[0.0, 0.0, 10.0], [4.3, 0.0, 10.0]])   # u = 320 and 621
    T = np.eye(4)
    T[0, 3] = 0.5                                            # +35 px
    flow, valid = depth_flow(points, T, K, SIZE)
    np.testing.assert_array_equal(valid, [True, False])
    np.testing.assert_allclose(flow[0], [35.0, 0.0], atol=1e-4)
    np.testing.assert_array_equal(flow[1], 0.0)
    T[2, 3] = -10.0                                          # both behind camera k
    assert not depth_flow(points, T, K)[1].any()


def test_sweep_confidence_flags_a_moving_object():
    size = (64, 32)
    u, v = np.meshgrid(np.arange(64.0), np.arange(32.0))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    wall = np.full(len(uv), 20.0)
    car = (u.ravel() >= 16) & (u.ravel() < 32) & (v.ravel() >= 8) & (v.ravel() < 24)
    depth_now = np.where(car, 8.0, wall)            # reference sweep: car at 8 m
    depth_before = np.where(car, 6.0, wall)         # older sweep: the car was at 6 m
    conf = sweep_confidence(np.concatenate([uv, uv]), np.concatenate([depth_before, depth_now]),
                            np.repeat([0, 1], len(uv)), 1, size, cell=8)
    assert conf.shape == (32, 64)
    np.testing.assert_array_equal(conf[8:24, 16:32], 0.0)
    np.testing.assert_array_equal(conf[:, 40:], 1.0)
    # A static scene registers onto itself: full confidence.
    static = sweep_confidence(np.concatenate([uv, uv]), np.concatenate([wall, wall]),
                              np.repeat([0, 1], len(uv)), 1, size, cell=8)
    np.testing.assert_array_equal(static, 1.0)


def test_photometric_confidence_flags_a_wrong_patch():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 100, (64, 96, 3), dtype=np.uint8)
    warped = image.copy()
    warped[16:48, 32:64] += 120
    mask = np.ones((64, 96), bool)
    mask[:, :8] = False
    conf = photometric_confidence(image, warped, mask, scale=4)
    assert conf[:, 70:].min() > 0.99 and conf[24:40, 40:56].max() < 0.1
    assert not conf[:, :8].any()


def test_photometric_confidence_matches_a_plain_computation():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (40, 70, 3), dtype=np.uint8)
    warped = rng.integers(0, 255, (40, 70, 3), dtype=np.uint8)
    packed = np.zeros((40, 70, 4), bool)    # the mask as a strided view, as the front-end has
    packed[..., 1] = rng.random((40, 70)) < 0.8
    mask = packed[..., 1]
    # Reference: three separate area means, the mask applied by boolean indexing.
    weight = mask.astype(np.float32)
    gray_t = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gray_k = cv2.cvtColor(warped, cv2.COLOR_RGB2GRAY).astype(np.float32)
    w, mean_t, mean_k = (cv2.resize(a, (17, 10), interpolation=cv2.INTER_AREA)
                         for a in (weight, gray_t * weight, gray_k * weight))
    diff = cv2.blur(np.abs(mean_t - mean_k) / np.maximum(w, 1e-3), (3, 3))
    expected = cv2.resize(np.exp(-(diff / (0.08 * 255.0)) ** 2), (70, 40),
                          interpolation=cv2.INTER_LINEAR)
    expected[~mask] = 0.0
    for first in (image, gray_float(image)):
        conf = photometric_confidence(first, warped, mask, scale=4, sigma=0.08)
        assert conf.dtype == np.float32
        np.testing.assert_allclose(conf, expected, rtol=1e-6, atol=1e-7)


def test_gray_float_converts_colour_and_passes_float_grey_through():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (5, 6, 3), dtype=np.uint8)
    gray = gray_float(rgb)
    np.testing.assert_array_equal(gray, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    assert gray.dtype == np.float32 and gray_float(gray) is gray
    np.testing.assert_array_equal(gray_float(cv2.cvtColor(rgb, cv2.COLOR_RGB2RGBA)), gray)


def test_flow_confidence_combines_and_masks():
    a = np.full((2, 2), 0.5, np.float32)
    b = np.array([[1.0, 0.0], [0.5, 1.0]], np.float32)
    valid = np.array([[True, True], [True, False]])
    np.testing.assert_allclose(flow_confidence(geometric=a, photometric=b, valid=valid),
                               [[0.5, 0.0], [0.25, 0.0]])
    np.testing.assert_allclose(flow_confidence(valid=valid), valid.astype(np.float32))
    with pytest.raises(ValueError, match='at least one'):
        flow_confidence()


def test_point_flow_matches_depth_flow():
    """The fast Eq. 1 kernel gives the reference's flow and validity (float32 rounding)."""
    from sparse_enhance.core.flow import point_flow
    rng = np.random.default_rng(3)
    points, uv = _random_points(rng, 2000)
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(0.01, -0.02, 0.03)
    T[:3, 3] = [0.3, -0.1, 1.5]
    rows = np.concatenate([points.T, uv.T]).astype(np.float32)
    out = np.full((2000, 2), np.nan, np.float32)
    valid = point_flow(rows, T, K, SIZE, 0.1, out)
    ref, ref_valid = depth_flow(points.astype(np.float32), T, K, SIZE, min_depth_m=0.1)
    assert 100 < valid.sum() < 2000
    # Validity may differ within rounding of frame k's border only.
    assert np.count_nonzero(valid != ref_valid) <= 2
    both = valid & ref_valid
    np.testing.assert_allclose(out[both], ref[both], atol=2e-3)
    np.testing.assert_array_equal(out[~valid], 0.0)
    assert not np.signbit(out[~valid]).any()


def test_photometric_confidence_uint8_path_equals_the_float_path():
    """The uint8 planes (fill's path) give the float path's values bit for bit."""
    rng = np.random.default_rng(4)
    first = rng.integers(0, 256, (40, 66, 3), dtype=np.uint8)
    warped = rng.integers(0, 256, (40, 66, 4), dtype=np.uint8)
    mask = rng.random((40, 66)) < 0.7
    fast = photometric_confidence(first, warped, mask)
    plain = photometric_confidence(gray_float(first), gray_float(warped), mask)
    np.testing.assert_array_equal(fast, plain)
    # Frame t's uint8 grey, converted once for several k (the front-end's), the same again.
    once = photometric_confidence(cv2.cvtColor(first, cv2.COLOR_RGB2GRAY), warped, mask)
    np.testing.assert_array_equal(once, plain)
    loose = photometric_confidence(first, warped, mask.view(np.uint8), masked=False)
    np.testing.assert_array_equal(loose[mask], plain[mask])
    assert (plain[~mask] == 0).all() and (loose[~mask] > 0).any()
