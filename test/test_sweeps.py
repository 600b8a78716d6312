"""Tests of the sweep ring buffer (sparse_enhance.core.sweeps)."""

import numpy as np
import pytest

from sparse_enhance.core.sweeps import SweepBuffer
from sparse_enhance.errors import ConfigError, EgoMotionError

K = np.array([[100.0, 0.0, 20.0], [0.0, 100.0, 10.0], [0.0, 0.0, 1.0]])
SIZE = (40, 20)
# LiDAR x forward, y left, z up -> camera x right, y down, z forward.
T_CAM_LIDAR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                        [0.0, 0.0, 0.0, 1.0]])


def _buffer(capacity: int = 3, **kwargs) -> SweepBuffer:
    return SweepBuffer(capacity, K, SIZE, T_CAM_LIDAR, **kwargs)


def _translation(dz: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = dz
    return T


def test_add_culls_to_the_frustum_once_with_margin():
    points_lidar = np.array([[10.0, 0.0, 0.0, 0.5],     # centre of the image
                             [-5.0, 0.0, 0.0, 0.5],     # behind
                             [10.0, -2.3, 0.0, 0.5],    # u = 43: 3.5 px outside
                             [10.0, 50.0, 0.0, 0.5]])   # far outside
    assert _buffer().add(0, points_lidar) == 1
    buffer = _buffer(margin_px=5.0)
    assert buffer.add(0, points_lidar) == 2
    merged = buffer.merged(0, lambda a, b: np.eye(4))
    np.testing.assert_allclose(merged.points_cam.T, [[0.0, 0.0, 10.0], [2.3, 0.0, 10.0]],
                               atol=1e-6)


@pytest.mark.parametrize('dtype, columns', [(np.float32, 4), (np.float64, 3)])
@pytest.mark.parametrize('margin_px, min_depth_m', [(0.0, 0.5), (7.3, 0.1)])
def test_add_stores_what_transform_rows_and_cull_to_frustum_give_bit_for_bit(
        dtype, columns, margin_px, min_depth_m):
    from sparse_enhance.core.projection import cull_to_frustum, transform_rows
    rng = np.random.default_rng(0)
    # Points around the frustum's edges and the near plane, a rotated and shifted mounting.
    points = np.c_[rng.uniform(-1.0, 12.0, 5000), rng.uniform(-3.0, 3.0, 5000),
                   rng.uniform(-1.5, 1.5, 5000), rng.random((5000, columns - 3))].astype(dtype)
    points[:4, :3] = [[np.nan, 0, 0], [10, np.nan, 0], [0.1, 0, 0], [min_depth_m, 0, 0]]
    T = T_CAM_LIDAR.copy()
    T[:3, :3] = T[:3, :3] @ np.array([[0.995, -0.0998, 0.0], [0.0998, 0.995, 0.0], [0, 0, 1]])
    T[:3, 3] = [0.05, -0.1, 0.27]
    buffer = SweepBuffer(1, K, SIZE, T, margin_px=margin_px, min_depth_m=min_depth_m)
    count = buffer.add(0, points)
    expected = transform_rows(T, points[:, :3].T.astype(np.float32))
    keep = np.flatnonzero(cull_to_frustum(expected.T, K, SIZE, margin_px=margin_px,
                                          min_depth_m=min_depth_m))
    assert 0 < count == len(keep) < len(points)
    np.testing.assert_array_equal(buffer.source_rows(0), keep)
    np.testing.assert_array_equal(buffer.merged(0, lambda a, b: np.eye(4)).points_cam,
                                  expected[:, keep])


def test_add_refuses_a_sweep_that_is_not_points():
    with pytest.raises(ValueError, match='N, 3'):
        _buffer().add(0, np.zeros((5, 2), np.float32))


def test_ring_buffer_keeps_the_newest_and_resizes():
    buffer = _buffer(3)
    for i in range(5):
        buffer.add(i, np.array([[10.0 + i, 0.0, 0.0]]))
    assert buffer.stamps_ns == (2, 3, 4) and len(buffer) == 3
    buffer.resize(2)
    assert buffer.stamps_ns == (3, 4) and buffer.capacity == 2
    buffer.resize(4)
    buffer.add(5, np.array([[10.0, 0.0, 0.0]]))
    assert buffer.stamps_ns == (3, 4, 5)
    with pytest.raises(ConfigError, match='capacity'):
        buffer.resize(0)


def test_merged_registers_with_the_pose_and_picks_nearest_sweeps():
    buffer = _buffer(4)
    for i in range(4):
        # A static point 1 m nearer in every sweep: the car drives 1 m per 100 ns.
        buffer.add(i * 100, np.array([[13.0 - i, 0.0, 0.0]]))

    def pose_fn(stamp_from, stamp_to):
        return _translation(-(stamp_to - stamp_from) / 100.0)

    merged = buffer.merged(200, pose_fn)
    np.testing.assert_allclose(merged.points_cam[2], [11.0, 11.0, 11.0, 11.0], atol=1e-6)
    assert merged.stamps_ns == (0, 100, 200, 300) and merged.reference == 2
    np.testing.assert_array_equal(merged.sweep_id, [0, 1, 2, 3])
    two = buffer.merged(200, pose_fn, count=2)
    assert two.stamps_ns == (200, 300)


def test_sweeps_without_egomotion_are_left_out():
    buffer = _buffer(3)
    for i in range(3):
        buffer.add(i, np.array([[10.0, 0.0, 0.0]]))

    def pose_fn(stamp_from, stamp_to):
        if stamp_from == 0:
            raise EgoMotionError('gap')
        return np.eye(4)

    merged = buffer.merged(2, pose_fn)
    assert merged.stamps_ns == (1, 2) and merged.points_cam.shape == (3, 2)
    empty = _buffer(2).merged(0, pose_fn)
    assert empty.points_cam.shape == (3, 0) and empty.reference == -1


def test_drop_points_leaves_points_out_after_the_fact_as_add_would():
    points_lidar = np.array([[10.0, 0.0, 0.0],      # kept
                             [-5.0, 0.0, 0.0],      # behind: culled on arrival
                             [10.0, 0.5, 0.0],      # kept, then found moving
                             [12.0, -0.5, 0.5],     # kept
                             [10.0, 50.0, 0.0]])    # far outside: culled
    moving = np.array([False, True, True, False, False])
    later, at_once = _buffer(), _buffer()
    assert later.add(7, points_lidar) == 3
    # The culled point 1 is among the moving ones: only point 2 goes.
    assert later.drop_points(7, moving) == 1
    assert later.drop_points(8, moving) == 0          # no sweep of that stamp
    assert at_once.add(7, points_lidar, moving=moving) == 2
    identity = lambda a, b: np.eye(4)  # noqa: E731
    np.testing.assert_array_equal(later.merged(7, identity).points_cam,
                                  at_once.merged(7, identity).points_cam)
    np.testing.assert_allclose(later.merged(7, identity).points_cam.T,
                               [[0.0, 0.0, 10.0], [0.5, -0.5, 12.0]], atol=1e-6)
    # A sweep added with its moving points already out maps the mask to its own rows.
    assert at_once.drop_points(7, np.array([False, False, False, True, False])) == 1
    with pytest.raises(ValueError, match='moving has 2 entries'):
        later.drop_points(7, np.zeros(2, bool))
