"""Tests of ``sparse-enhance flow-eval`` and ``sparse-enhance bench flow``."""

import json

import numpy as np
import pytest

from sparse_enhance.tools import cli
from sparse_enhance.tools.flow_eval import ground_mask, gt_flow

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


@pytest.mark.shared
def test_flow_eval_on_the_real_drive_writes_every_row(kitti_drive_dir, tmp_path, capsys):
    out = tmp_path / 'flow.json'
    figure = tmp_path / 'fig3.png'
    rc = cli.main(['flow-eval', str(kitti_drive_dir), '--quick', '--frames', '1', '--json',
                   str(out), '--figure', str(figure)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result['pairs'] == 2 and result['frames_t'] == [5]
    assert set(result['rows']) == {'ours', 'ours +conf=sweeps', 'ours +conf=photometric',
                                   'ours +conf=both', 'dis_ultrafast', 'no warp'}
    for row in result['rows'].values():
        assert 5.0 < row['psnr_valid'] < 60.0 and 0.0 < row['coverage'] <= 1.0
    assert 0.2 < result['mask_fraction_of_image']['valid'] < 0.8
    assert result['rows']['ours']['time_ms_median'] > 0.0
    errors = result['egomotion_errors']
    assert set(errors) == {'paper', 'paper_zero_v0', 'velocity'}
    # OXTS velocities make the velocity mode good to a few centimetres per frame.
    assert errors['velocity']['1']['trans_m_median'] < 0.05
    assert figure.stat().st_size > 10000
    assert 'ego-motion error' in capsys.readouterr().out


@pytest.mark.shared
def test_bench_flow_runs_and_reports_the_ratio(kitti_drive_dir, tmp_path):
    out = tmp_path / 'bench.json'
    rc = cli.main(['bench', 'flow', '--data', str(kitti_drive_dir), '--repeat', '1',
                   '--frames', '2', '--json', str(out)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result['frontend']['frames'] == 2 and result['size'] == [1242, 375]
    assert result['ratio_dis_medium_over_frontend'] > 0.0
