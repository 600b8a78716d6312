"""Known-answer tests of sparse_enhance.core.projection."""

import numpy as np
import pytest

from sparse_enhance.core.projection import (cull_to_frustum, depth_keys, MAX_POINTS, pixel_of,
                                            project_points, project_rows, transform_rows,
                                            zbuffer)
from sparse_enhance.errors import ConfigError

K = np.array([[100.0, 0.0, 20.0], [0.0, 100.0, 10.0], [0.0, 0.0, 1.0]])
SIZE = (40, 20)


def test_project_points_known_answer_and_drops_outside():
    points = np.array([[1.0, 0.5, 10.0],     # u = 30, v = 15
                       [0.0, 0.0, -1.0],     # behind
                       [5.0, 0.0, 10.0],     # u = 70: outside
                       [-0.2, -0.1, 1.0]])   # u = 0, v = 0
    uv, depth, index = project_points(points, K, SIZE)
    np.testing.assert_array_equal(index, [0, 3])
    np.testing.assert_allclose(uv, [[30.0, 15.0], [0.0, 0.0]], atol=1e-5)
    np.testing.assert_allclose(depth, [10.0, 1.0])


def test_cull_to_frustum_margin_keeps_points_just_outside():
    points = np.array([[2.3, 0.0, 10.0], [0.0, 0.0, 0.05], [0.0, 0.0, 10.0]])  # u = 43
    np.testing.assert_array_equal(cull_to_frustum(points, K, SIZE), [False, False, True])
    np.testing.assert_array_equal(cull_to_frustum(points, K, SIZE, margin_px=5.0),
                                  [True, False, True])


def test_zbuffer_nearest_point_wins():
    uv = np.array([[5.2, 5.1], [4.8, 4.9], [10.0, 3.0]], np.float32)
    depth = np.array([8.0, 3.0, 5.0], np.float32)
    depth_image, winner = zbuffer(uv, depth, SIZE)
    assert winner[5, 5] == 1 and depth_image[5, 5] == pytest.approx(3.0)
    assert winner[3, 10] == 2
    assert (winner >= 0).sum() == 2 and depth_image[0, 0] == 0.0 and winner[0, 0] == -1


def test_zbuffer_of_no_points_is_empty():
    depth_image, winner = zbuffer(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), SIZE)
    assert depth_image.shape == (20, 40) and not depth_image.any() and (winner == -1).all()


def test_depth_keys_are_exact_and_ordered():
    keys = depth_keys(np.array([2.0, 1.0, 1.0]))
    assert keys[1] < keys[2] < keys[0]
    np.testing.assert_array_equal(keys.astype(np.int64) & MAX_POINTS, [0, 1, 2])
    with pytest.raises(ConfigError, match='z-buffer limit'):
        depth_keys(np.zeros(MAX_POINTS + 1, np.float32))


def test_transform_rows_matches_matrix_product():
    rng = np.random.default_rng(0)
    T = np.eye(4)
    angle = 0.3
    T[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                 [0, 0, 1]]
    T[:3, 3] = [1.0, -2.0, 0.5]
    points = rng.normal(size=(50, 3)).astype(np.float32)
    expected = points @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(transform_rows(T, points.T).T, expected, atol=1e-5)


def test_project_rows_matches_project_points():
    """The fast kernel keeps the reference's points, at float32 rounding of (u, v)."""
    rng = np.random.default_rng(0)
    points = np.stack([rng.uniform(-8, 8, 3000), rng.uniform(-3, 3, 3000),
                       rng.uniform(-5, 40, 3000)], axis=1).astype(np.float32)
    points[::97] = np.nan
    sweep = (np.arange(3000) % 5).astype(np.int16)
    out = project_rows(points.T, sweep, K, SIZE, min_depth_m=0.5)
    uv, depth, index = project_points(points, K, SIZE, min_depth_m=0.5)
    # Points within float32 rounding of the image border may go either way.
    near = np.abs(np.concatenate([uv - -0.5, uv - (np.array(SIZE) - 0.5)], axis=1)).min(1)
    assert abs(out.rows.shape[1] - len(index)) <= np.count_nonzero(near < 1e-3)
    assert out.rows.shape[1] > 100
    same = np.flatnonzero(near >= 1e-3)
    # Every reference point away from the border is among the fast path's (no KeyError).
    fast = dict(zip(map(tuple, out.rows[:3].T.tolist()), range(out.rows.shape[1])))
    at = np.array([fast[tuple(points[i].tolist())] for i in index[same]])
    np.testing.assert_allclose(out.rows[3:5, at].T, uv[same], atol=1e-3)
    np.testing.assert_array_equal(out.rows[2, at], depth[same])
    np.testing.assert_array_equal(out.sweep_id[at], sweep[index[same]])
    col, row = pixel_of(out.rows[3:5].T, SIZE)
    np.testing.assert_array_equal(out.col, col)
    np.testing.assert_array_equal(out.row, row)
