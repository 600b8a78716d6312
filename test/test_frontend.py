"""End-to-end known answers of the composed front-end (sparse_enhance.core.frontend)."""

import cv2
import numpy as np
import pytest

from sparse_enhance.core.flow import depth_flow
from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
from sparse_enhance.core.geometry import invert_transform
from sparse_enhance.core.projection import project_points
from sparse_enhance.core.warp import warp_blocks
from sparse_enhance.errors import ConfigError, EgoMotionError

W, H = 64, 48
K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
T_CAM_LIDAR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                        [0.0, 0.0, 0.0, 1.0]])
MS = 1_000_000
WALL_M = 10.0
STEP_M = 0.1   # the car drives 0.1 m to its left per frame: the wall shifts 1 px right


def _wall_lidar(rng: np.random.Generator) -> np.ndarray:
    """Points on an (endless) wall 10 m ahead, in the LiDAR frame (LiDAR = IMU frame)."""
    u = rng.uniform(-10.0, W + 10.0, 4000)
    v = rng.uniform(-0.5, H - 0.5, 4000)
    cam = np.stack([(u - K[0, 2]) * WALL_M / K[0, 0], (v - K[1, 2]) * WALL_M / K[1, 1],
                    np.full_like(u, WALL_M)], axis=1)
    return cam @ invert_transform(T_CAM_LIDAR)[:3, :3].T


def _pose(frame: int) -> np.ndarray:
    T = np.eye(4)
    T[1, 3] = STEP_M * frame          # IMU y is left
    return T


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    texture = rng.integers(0, 255, (H, W + 2 * n, 3), dtype=np.uint8)
    return [np.ascontiguousarray(texture[:, n - i:n - i + W]) for i in range(n)]


def _front_end(n: int = 5, **kwargs) -> FlowFrontEnd:
    rng = np.random.default_rng(0)
    fe = FlowFrontEnd(FrontEndConfig(egomotion='pose', **kwargs), K, (W, H), T_CAM_LIDAR,
                      T_CAM_LIDAR)
    for i in range(n):
        fe.add_pose(i * 100 * MS, _pose(i))
        # Every sweep sees the static wall from where the car is.
        fe.add_sweep(i * 100 * MS, _wall_lidar(rng))
    return fe


@pytest.mark.parametrize('block', [1, 3, 7])
def test_static_wall_gives_the_analytic_flow_and_an_exact_warp(block):
    frames = _frames(5)
    fe = _front_end(block_size=block, confidence='both')
    out = fe.process(200 * MS, frames[2], [(100 * MS, frames[1]), (300 * MS, frames[3])])
    assert out.sweeps_used == tuple(i * 100 * MS for i in range(5))
    for result, offset in zip(out.results, (-1, 1)):
        valid = result.valid
        assert valid.mean() > 0.9
        np.testing.assert_allclose(result.flow[valid], np.tile([offset, 0.0], (valid.sum(), 1)),
                                   atol=1e-3)
        np.testing.assert_allclose(result.depth[valid], WALL_M, atol=1e-3)
        inner = valid.copy()
        inner[:, :2] = inner[:, -2:] = False
        np.testing.assert_array_equal(result.warped[inner], frames[2][inner])
        # A static scene keeps full confidence from both cues.
        assert result.confidence[inner].min() > 0.9
        assert not result.confidence[~valid].any()
    assert out.sparse_depth[out.sparse_depth > 0].size > 0.3 * W * H


@pytest.mark.parametrize('spread', ['flow', 'depth'])
def test_front_end_matches_the_public_building_blocks(spread):
    # 'flow': each block copies its point's flow (the paper's blocked warping); 'depth': each
    # pixel of the block takes Eq. 1 at its own coordinates with the point's depth, as the
    # fill's inverse_depth_flow of the blocked depth gives it.
    from sparse_enhance.core.fill import inverse_depth_flow
    fe = _front_end(block_size=5, confidence='none', threads=2, block_spread=spread)
    out = fe.process(200 * MS, None, [(100 * MS, None), (400 * MS, None)])
    merged = fe.merged(200 * MS)
    uv, depth, index = project_points(merged.points_cam.T, K, (W, H), min_depth_m=0.5)
    for result in out.results:
        point_flow, point_valid = depth_flow(merged.points_cam.T[index], result.T_camk_camt, K,
                                             (W, H))
        flow, covered, block_depth = warp_blocks(uv, point_flow, depth, 5, (W, H))
        np.testing.assert_allclose(result.depth, block_depth, atol=1e-6)
        if spread == 'flow':
            np.testing.assert_allclose(result.flow, flow, atol=1e-5)
        else:
            rho = np.where(covered, 1 / np.where(covered, block_depth, 1), 0).astype(np.float32)
            expected = inverse_depth_flow(rho, result.T_camk_camt, K)
            valid = result.valid
            np.testing.assert_allclose(result.flow[valid], expected[valid], atol=1e-4)
            assert not result.flow[~valid].any()
        assert result.warped is None
        assert (result.valid <= covered).all() and result.valid.sum() > 0.9 * covered.sum()


def test_causal_mode_and_run_time_settings():
    config = FrontEndConfig(mode='causal')
    assert config.neighbour_offsets == (-1, -2)
    assert FrontEndConfig().neighbour_offsets == (-1, 1)
    assert FrontEndConfig(mode='centered5').neighbour_offsets == (-1, 1, -2, 2)
    fe = _front_end(num_sweeps=2)
    assert len(fe.merged(200 * MS).stamps_ns) == 2
    fe.num_sweeps = 4
    assert fe.sweeps.capacity == 5
    fe.block_size = 7
    assert fe.block_size == 7
    with pytest.raises(ConfigError, match='block_size'):
        fe.block_size = 4


@pytest.mark.parametrize('kwargs,match', [({'block_size': 4}, 'odd'),
                                          ({'block_size': 17}, 'block_size'),
                                          ({'egomotion': 'gps'}, 'egomotion'),
                                          ({'num_sweeps': 0}, 'num_sweeps'),
                                          ({'confidence': 'maybe'}, 'confidence')])
def test_bad_config_raises(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        FrontEndConfig(**kwargs)


def test_missing_egomotion_raises():
    fe = _front_end(3)
    with pytest.raises(EgoMotionError):
        fe.process(100 * MS, None, [(900 * MS, None)])


def test_causal_mode_warps_the_two_past_frames():
    frames = _frames(5)
    fe = _front_end(mode='causal', block_size=3)
    assert fe.sweeps.capacity == 5
    out = fe.process(400 * MS, frames[4], [(300 * MS, frames[3]), (200 * MS, frames[2])])
    for result, offset in zip(out.results, (-1, -2)):
        valid = result.valid
        np.testing.assert_allclose(result.flow[valid], np.tile([offset, 0.0], (valid.sum(), 1)),
                                   atol=1e-3)


def _scene_lidar(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Points at random depths (many overlapping blocks) across the view, LiDAR frame."""
    depth = rng.uniform(2.0, 30.0, n)
    u = rng.uniform(-15.0, W + 15.0, n)
    v = rng.uniform(-0.5, H - 0.5, n)
    cam = np.stack([(u - K[0, 2]) * depth / K[0, 0], (v - K[1, 2]) * depth / K[1, 1], depth],
                   axis=1)
    return cam @ invert_transform(T_CAM_LIDAR)[:3, :3].T


def _turning_pose(frame: int) -> np.ndarray:
    T = np.eye(4)
    yaw = 0.01 * frame
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:3, 3] = [0.3 * frame, 0.05 * frame, 0.01 * frame]   # IMU x forward, y left, z up
    return T


def _reference(merged_points: np.ndarray, poses: list, frames: list, block: int,
               spread: str = 'flow') -> tuple:
    """Straightforward blocked warping: every point's b x b block, the nearest per pixel.

    ``spread`` 'flow': the pixel takes its point's flow; 'depth': Eq. 1 at the pixel itself
    with its point's depth (valid where that lands in front of camera k, inside frame k).
    """
    z = merged_points[2]
    P = merged_points.T.astype(np.float64)
    with np.errstate(divide='ignore', invalid='ignore'):
        u = K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]
        v = K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]
    keep = (z > 0.5) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
    col = np.floor(u[keep] + 0.5).astype(np.int64)
    row = np.floor(v[keep] + 0.5).astype(np.int64)
    depth_mm = np.rint(z[keep].astype(np.float64) * 1000.0)
    count = len(col)

    def winners(b: int) -> np.ndarray:
        r = b // 2
        dr, dc = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing='ij')
        point = np.repeat(np.arange(count), b * b)
        rows = (row[:, None] + dr.ravel()).ravel()
        cols = (col[:, None] + dc.ravel()).ravel()
        inside = (rows >= 0) & (rows < H) & (cols >= 0) & (cols < W)
        point, pixel = point[inside], (rows * W + cols)[inside]
        # Sort by pixel, then depth, then point index: the first of each pixel wins.
        order = np.lexsort((point, depth_mm[point], pixel))
        first = np.ones(len(order), bool)
        first[1:] = pixel[order][1:] != pixel[order][:-1]
        winner = np.full(H * W, -1)
        winner[pixel[order][first]] = point[order][first]
        return winner.reshape(H, W)

    winner = winners(block)
    covered = winner >= 0
    depth = np.where(covered, z[keep][winner], 0.0)
    sparse = np.where(winners(1) >= 0, z[keep][winners(1)], 0.0)
    grid = np.stack(np.meshgrid(np.arange(W), np.arange(H)), axis=-1).astype(np.float32)
    expected = []
    for T, frame in zip(poses, frames):
        point_flow, point_valid = depth_flow(merged_points.T[keep], T, K, (W, H),
                                             min_depth_m=0.5)
        flow = np.where(covered[..., None], point_flow[winner], 0.0).astype(np.float32)
        valid = covered & point_valid[winner]
        if spread == 'depth':
            rays = np.linalg.inv(K) @ np.stack([grid[..., 0].ravel(), grid[..., 1].ravel(),
                                                np.ones(H * W)]).astype(np.float64)
            Q = T[:3, :3] @ (rays * depth.ravel()) + T[:3, 3:]
            with np.errstate(divide='ignore', invalid='ignore'):
                uk = (K[0, 0] * Q[0] / Q[2] + K[0, 2]).reshape(H, W)
                vk = (K[1, 1] * Q[1] / Q[2] + K[1, 2]).reshape(H, W)
            valid &= ((Q[2] > 0.5).reshape(H, W) & (uk >= -0.5) & (uk < W - 0.5)
                      & (vk >= -0.5) & (vk < H - 0.5))
            flow = np.stack([uk - grid[..., 0], vk - grid[..., 1]], -1).astype(np.float32)
        flow[~valid] = 0.0
        warped = cv2.remap(frame, grid + flow, None, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        expected.append((flow, valid, depth, warped))
    return expected, sparse


@pytest.mark.parametrize('spread', ['flow', 'depth'])
@pytest.mark.parametrize('block,threads,mode', [(1, 1, 'centered'), (3, 2, 'centered'),
                                                (5, 1, 'causal'), (7, 1, 'centered')])
def test_process_matches_a_brute_force_reference(block, threads, mode, spread):
    rng = np.random.default_rng(0)
    fe = FlowFrontEnd(FrontEndConfig(egomotion='pose', block_size=block, threads=threads,
                                     mode=mode, confidence='none', block_spread=spread),
                      K, (W, H), T_CAM_LIDAR, T_CAM_LIDAR)
    for i in range(6):
        fe.add_pose(i * 100 * MS, _turning_pose(i))
        fe.add_sweep(i * 100 * MS, _scene_lidar(rng))
    frames = [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(6)]
    t = 3
    ks = [t + offset for offset in fe.config.neighbour_offsets]
    out = fe.process(t * 100 * MS, frames[t], [(k * 100 * MS, frames[k]) for k in ks])
    expected, sparse = _reference(fe.merged(t * 100 * MS).points_cam,
                                  [r.T_camk_camt for r in out.results], [frames[k] for k in ks],
                                  block, spread)
    np.testing.assert_array_equal(out.sparse_depth, sparse)
    for result, (flow, valid, depth, warped) in zip(out.results, expected):
        assert valid.mean() > 0.3
        np.testing.assert_array_equal(result.valid, valid)
        np.testing.assert_allclose(result.flow, flow, atol=2e-4)
        np.testing.assert_array_equal(result.depth, depth)
        np.testing.assert_array_equal(result.confidence, valid.astype(np.float32))
        # Bilinear weights are quantised to 1/32 px: a flow 2e-4 px off may round apart.
        assert np.abs(result.warped.astype(int) - warped).max() <= 1
        assert (result.warped != warped).mean() < 0.01


@pytest.mark.parametrize('confidence', ['none', 'both'])
def test_without_the_dense_flow_the_warps_and_confidences_are_the_same(confidence):
    rng = np.random.default_rng(1)
    fronts = [FlowFrontEnd(FrontEndConfig(egomotion='pose', block_size=5, confidence=confidence,
                                          dense_flow=dense), K, (W, H), T_CAM_LIDAR, T_CAM_LIDAR)
              for dense in (True, False)]
    sweeps = [_scene_lidar(rng) for _ in range(6)]
    for fe in fronts:
        for i in range(6):
            fe.add_pose(i * 100 * MS, _turning_pose(i))
            fe.add_sweep(i * 100 * MS, sweeps[i])
    frames = [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(6)]
    with_flow, without = (fe.process(300 * MS, frames[3], [(200 * MS, frames[2]),
                                                           (400 * MS, frames[4])])
                          for fe in fronts)
    for a, b in zip(with_flow.results, without.results):
        assert a.flow.shape == (H, W, 2) and np.abs(a.flow).max() > 0.5 and b.flow is None
        for name in ('valid', 'confidence', 'depth', 'warped', 'T_camk_camt'):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    np.testing.assert_array_equal(without.sparse_depth, with_flow.sparse_depth)
    assert all(r.sample_map is None for r in with_flow.results + without.results)
    # The sampling map of one frame k asked for: flow_to_map of its flow, bit for bit, and
    # nothing else changes.
    from sparse_enhance.core.warp import flow_to_map
    mapped = fronts[1].process(300 * MS, frames[3], [(200 * MS, frames[2]),
                                                     (400 * MS, frames[4])], sample_maps=[1])
    assert mapped.results[0].sample_map is None
    np.testing.assert_array_equal(mapped.results[1].sample_map,
                                  flow_to_map(with_flow.results[1].flow))
    for a, b in zip(with_flow.results, mapped.results):
        for name in ('valid', 'confidence', 'warped'):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    with pytest.raises(ValueError, match='sample_maps'):
        fronts[1].process(300 * MS, frames[3], [(200 * MS, frames[2])], sample_maps=[1])


@pytest.mark.parametrize('threads', [1, 2])
def test_process_reports_the_time_of_each_stage(threads):
    import time
    frames = _frames(5)
    fe = _front_end(confidence='both', threads=threads)
    assert fe.last_timings_ms == {}
    start = time.perf_counter()
    fe.process(200 * MS, frames[2], [(100 * MS, frames[1]), (300 * MS, frames[3])])
    wall_ms = (time.perf_counter() - start) * 1e3
    stages = fe.last_timings_ms
    assert set(stages) == {'egomotion', 'sweeps', 'projection_flow', 'remap', 'confidence'}
    assert all(v > 0 for v in stages.values()), stages
    # The stages partition the call (up to the clock reads around it).
    assert sum(stages.values()) <= wall_ms


@pytest.mark.parametrize('refine', ['none', 'rotation'])
def test_refine_takes_a_rotation_error_of_the_egomotion_out_of_the_flow(refine):
    from sparse_enhance.core.geometry import rotation_exp
    frames = _frames(5)
    rng = np.random.default_rng(0)
    fe = FlowFrontEnd(FrontEndConfig(egomotion='pose', num_sweeps=1, block_size=3,
                                     refine=refine), K, (W, H), T_CAM_LIDAR, T_CAM_LIDAR)
    for i in range(5):
        pose = _pose(i)
        if i == 3:
            # The pose of frame 3 is 0.3 deg off in yaw: about 0.5 px at f = 100 px.
            pose[:3, :3] = rotation_exp(np.array([0.0, 0.0, 0.005]))
        fe.add_pose(i * 100 * MS, pose)
        fe.add_sweep(i * 100 * MS, _wall_lidar(rng))
    out = fe.process(200 * MS, frames[2], [(100 * MS, frames[1]), (300 * MS, frames[3])])
    assert len(fe.last_refinements) == (2 if refine != 'none' else 0)
    status = fe.velocity_status()
    assert status['refine_fits'] == len(fe.last_refinements)
    assert status['refine_accepted'] == sum(f.accepted for f in fe.last_refinements)
    assert ('refine' in fe.last_timings_ms) == (refine != 'none')
    result = out.results[1]
    error = np.abs(result.flow[result.valid] - [1.0, 0.0]).max()
    if refine == 'none':
        assert error > 0.4
    else:
        assert fe.last_refinements[1].accepted
        assert error < 0.05
        assert np.degrees(np.linalg.norm(fe.last_refinements[1].omega_rad)) == \
            pytest.approx(np.degrees(0.005), abs=0.03)
        assert status['refine_deg'] > 0.1     # the median of the two corrections
        # The right ego-motion of frame 1 stays right.
        np.testing.assert_allclose(out.results[0].flow[out.results[0].valid], -1.0 * np.tile(
            [1.0, 0.0], (out.results[0].valid.sum(), 1)), atol=0.05)
