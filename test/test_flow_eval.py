"""Tests of ``sparse-enhance flow-eval`` and ``sparse-enhance bench flow``."""

import json

import cv2
import numpy as np
import pytest

from sparse_enhance.tools import cli
from sparse_enhance.tools.flow_eval.masks import ground_mask, sunlit_mask
from sparse_enhance.tools.flow_eval.reference import gt_flow, reference_flow
from sparse_enhance.tools.flow_eval.scoring import flow_difference

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
# Velodyne x forward, y left, z up -> camera x right, y down, z forward.
T_CAM_VELO = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                       [0.0, 0.0, 0.0, 1.0]])


def test_ground_mask_marks_the_road_not_the_box():
    rng = np.random.default_rng(0)
    road = np.stack([rng.uniform(3.0, 30.0, 20000), rng.uniform(-10.0, 10.0, 20000),
                     np.full(20000, -1.73)], axis=1)
    box = np.stack([np.full(3000, 6.0), rng.uniform(-1.0, 1.0, 3000),
                    rng.uniform(-1.7, 0.0, 3000)], axis=1)
    mask = ground_mask(np.concatenate([road, box]), T_CAM_VELO, K, (64, 48), 3)
    # The box covers columns 31.5 -+ 100/6 around the centre, rows 23.5 .. 23.5 + 28.
    assert not mask[30:45, 20:43].any()
    assert mask[40:, :10].mean() > 0.9 and not mask[:20].any()


def test_gt_flow_of_identity_is_zero_and_sky_has_none():
    depth = np.full((48, 64), 10.0, np.float32)
    depth[:10] = 0.0
    flow, has = gt_flow(depth, np.eye(4), K, 1.0)
    assert not has[:10].any() and has[10:].all()
    np.testing.assert_allclose(flow[has], 0.0, atol=1e-5)
    small, has_small = gt_flow(depth, np.eye(4), K / 4, 0.25)
    assert small.shape == (12, 16, 2) and has_small[3:].all()


def _road_pair(shadow_t: slice, shadow_k: slice) -> tuple[np.ndarray, np.ndarray]:
    """Return frames t, k of a lit road (grey ~150) shadowed (grey 60) on the given columns."""
    rng = np.random.default_rng(0)
    frames = []
    for columns in (shadow_t, shadow_k):
        image = rng.integers(145, 156, (40, 80, 3)).astype(np.uint8)
        image[10:, columns] = 60
        frames.append(image)
    return frames[0], frames[1]


@pytest.mark.parametrize('scale, radius', [(1.0, 12), (0.25, 3)])
def test_sunlit_mask_drops_the_moving_shadow_in_both_frames(scale, radius):
    # The shadow moves from columns 20..24 (frame t) to columns 50..54 (frame k).
    clean_t, clean_k = _road_pair(slice(20, 25), slice(50, 55))
    region = np.zeros((40, 80), bool)
    region[5:] = True
    mask = sunlit_mask(clean_t, clean_k, region, scale)
    expected = region.copy()
    # The dilation is a square: rows 10 - radius and below, columns within radius.
    top = max(10 - radius, 0)
    expected[top:, 20 - radius:25 + radius] = False
    expected[top:, 50 - radius:55 + radius] = False
    np.testing.assert_array_equal(mask, expected)


def test_sunlit_mask_threshold_is_three_quarters_of_the_median():
    clean_t, clean_k = _road_pair(slice(0, 0), slice(0, 0))
    # 0.8 x 150 is lit, 0.7 x 150 is a shadow; frame k alone darkens the second patch.
    clean_t[20:22, 10:12] = 120
    clean_k[20:22, 60:62] = 105
    region = np.ones((40, 80), bool)
    mask = sunlit_mask(clean_t, clean_k, region, 0.25)
    expected = region.copy()
    expected[17:25, 57:65] = False
    np.testing.assert_array_equal(mask, expected)
    assert not sunlit_mask(clean_t, clean_k, np.zeros_like(region), 1.0).any()
    with pytest.raises(ValueError, match='shapes differ'):
        sunlit_mask(clean_t, clean_k[:, :40], region, 1.0)


@pytest.mark.shared
def test_reference_flow_recovers_a_shift_and_flags_the_disoccluded_border():
    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (120, 200)).astype(np.uint8), (0, 0), 1.5)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    # Frame k sees the scene moved 3 px right and 1 px down: p in t is at p + (3, 1) in k.
    M = np.float32([[1, 0, 3], [0, 1, 1]])
    frame_k = cv2.warpAffine(texture, M, (200, 120), borderMode=cv2.BORDER_REFLECT)
    flow, reliable = reference_flow(texture, frame_k)
    inner = np.zeros_like(reliable)
    inner[10:-10, 10:-10] = True
    assert reliable[inner].mean() > 0.9
    np.testing.assert_allclose(np.median(flow[inner & reliable], axis=0), [3.0, 1.0], atol=0.05)
    # Matches beyond the right border of frame k are never reliable.
    assert not reliable[:, -2:].any()


def test_flow_difference_is_the_end_point_distance_on_the_masked_valid_pixels():
    flow = np.zeros((4, 5, 2), np.float32)
    flow[..., 0] = 3.0
    reference = np.zeros_like(flow)
    reference[..., 1] = 4.0
    valid = np.ones((4, 5), bool)
    valid[0] = False
    mask = np.zeros((4, 5), bool)
    mask[:2] = True
    diff = flow_difference(flow, valid, reference, mask)
    assert diff.shape == (5,)       # row 0 is masked in but invalid
    np.testing.assert_allclose(diff, 5.0)
    assert flow_difference(flow, valid, reference, np.zeros_like(mask)).size == 0


def test_flow_eval_on_the_real_drive_writes_every_row(kitti_drive_dir, tmp_path, capsys):
    out = tmp_path / 'flow.json'
    figure = tmp_path / 'fig3.png'
    rc = cli.main(['flow-eval', str(kitti_drive_dir), '--quick', '--frames', '1', '--json',
                   str(out), '--figure', str(figure)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result['pairs'] == 2 and result['frames_t'] == [5]
    assert result['velocity_model'] == 'nonholonomic'
    assert set(result['rows']) == {'ours', 'ours +conf=sweeps', 'ours +conf=photometric',
                                   'ours +conf=both', 'dis_ultrafast', 'no warp'}
    for row in result['rows'].values():
        assert 5.0 < row['psnr_valid'] < 60.0 and 0.0 < row['coverage'] <= 1.0
    fractions = result['mask_fraction_of_image']
    assert 0.2 < fractions['valid'] < 0.8
    # The low sun's moving shadows cover a good part of the static road of drive 0052.
    assert 0.0 < fractions['static_sunlit'] < fractions['static']
    assert all('psnr_static_sunlit' in row for row in result['rows'].values())
    assert result['rows']['ours']['time_ms_median'] > 0.0
    errors = result['egomotion_errors']
    # Real KITTI: the nonholonomic velocity model by default, the measured one for comparison.
    assert set(errors) == {'paper', 'paper_first_v0', 'paper_zero_v0', 'velocity',
                           'velocity_measured', 'velocity_lidar', 'paper_lidar',
                           'velocity_lidar_carry', 'paper_lidar_carry', 'paper_lidar_proc',
                           'paper_lidar_proc_carry'}
    # The photometric reference: every row is compared with it on the sunlit static road.
    assert 0.0 < fractions['sunlit_ref'] <= fractions['static_sunlit']
    assert 0.0 < result['rows']['ours']['epe_refdiff_sunlit_median'] < 2.0
    assert result['rows']['no warp']['epe_refdiff_sunlit_median'] > 2.0
    # OXTS velocities make the velocity mode good to a few centimetres per frame, and so does
    # LiDAR odometry without any velocity topic (0.23 m a frame here).
    assert errors['velocity']['1']['trans_m_median'] < 0.05
    assert errors['velocity_lidar']['1']['trans_m_median'] < 0.05
    assert errors['paper_lidar']['1']['trans_m_median'] < 0.05
    assert errors['paper_lidar_proc_carry']['1']['trans_m_median'] < 0.05
    assert figure.stat().st_size > 10000
    assert 'ego-motion error' in capsys.readouterr().out


@pytest.mark.shared
def test_bench_flow_runs_and_reports_the_ratio(kitti_drive_dir, tmp_path):
    out = tmp_path / 'bench.json'
    rc = cli.main(['bench', 'flow', '--data', str(kitti_drive_dir), '--repeat', '1',
                   '--frames', '2', '--json', str(out), '--profile'])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result['frontend']['frames'] == 2 and result['size'] == [1242, 375]
    assert result['ratio_dis_medium_over_frontend'] > 0.0
    assert result['cpu_ratio_dis_medium_over_frontend'] > 0.0
    assert result['frontend']['cpu_median_ms'] > 0.0
    assert result['fill (denoise)']['frames'] == 2 and result['fill (denoise)']['median_ms'] > 0
    searched = result['fill + epipolar search']
    assert searched['frames'] == 2 and searched['median_ms'] > 0
    full, node = result['full (node + fill)'], result['frontend as in the node']
    assert full['frames'] == 2 and full['cpu_median_ms'] > node['cpu_median_ms'] > 0
    assert result['cpu_ratio_dis_ultrafast_over_full'] > 0.0
    for name in ('lidar odometry (a sweep)', 'lidar odometry (frustum flags)'):
        odometry = result[name]
        assert odometry['frames'] == 3 and odometry['median_ms'] > 0  # sweeps 1-3 of 0-3
    prior = result['deblur prior (deconvolution)']
    assert prior['frames'] == 2 and prior['median_ms'] > 0
    # The profile names where the time goes: OpenCV's remap is among the costliest calls.
    names = [name for name, ms in result['profile']]
    assert len(names) == 12 and all(ms >= 0.0 for _, ms in result['profile'])
    assert any('remap' in name for name in names)


def test_flow_eval_on_a_synthetic_drive_has_the_ground_truth_ceiling(tmp_path):
    drive = tmp_path / 'drive'
    assert cli.main(['synth', str(drive), '--frames', '7', '--seed', '5', '--no-progress']) == 0
    out = tmp_path / 'flow.json'
    assert cli.main(['flow-eval', str(drive), '--quick', '--frames', '1', '--json',
                     str(out)]) == 0
    result = json.loads(out.read_text())
    rows = result['rows']
    # Synthetic velocities are exact: used as measured.
    assert result['velocity_model'] == 'measured'
    truth, ours, none = rows['ground-truth flow'], rows['ours'], rows['no warp']
    # The true flow has no end-point error and bounds every flow's warp PSNR from above
    # (up to interpolation); no warp is far below both.
    assert truth['epe_static_median'] == pytest.approx(0.0, abs=1e-4)
    assert ours['epe_static_median'] < 0.5
    assert truth['psnr_static'] > none['psnr_static'] + 5.0
    assert ours['psnr_static'] > none['psnr_static'] + 5.0
    assert truth['psnr_static'] > ours['psnr_static'] - 0.5
