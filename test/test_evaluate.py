"""Tests of ``sparse-enhance eval`` (tools/evaluate.py) on a tiny synthetic drive."""

import json
import math
from pathlib import Path

import numpy as np
from PIL import Image
import pytest
from skimage.metrics import structural_similarity
from sparse_enhance.config import PRIOR_TASKS
from sparse_enhance.data import degrade as deg
from sparse_enhance.data import synthetic
from sparse_enhance.data.kitti import KittiDrive
from sparse_enhance.errors import ConfigError, DataError, WeightsError
from sparse_enhance.metrics import psnr
from sparse_enhance.nets import build_net, save_weights
from sparse_enhance.nets.inputs import frame_prior
from sparse_enhance.tools import cli
from sparse_enhance.tools.evaluate import evaluate, figure_grid, format_table, parse_frames
import torch
import torch.nn.functional as F

# Full height: the road and every LiDAR point lie in the lower part of the frame.
SMALL = synthetic.SynthConfig(width=256, height=375, lidar_columns=720)
MAIN = ['single', 'vefusion', 'dis', 'ours_s', 'ours_m', 'ours_m_alone']


@pytest.fixture(scope='module')
def small_drive(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('drive') / 'syn'
    return synthetic.generate_drive(out, frames=4, seed=1000, progress=False, config=SMALL)


@pytest.fixture(scope='module')
def no_weights(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp('no_weights')


@pytest.fixture(scope='module')
def results(small_drive, no_weights):
    cache = {}

    def get(task: str):
        if task not in cache:
            cache[task] = evaluate(small_drive, task, weights_dir=no_weights, figure=True,
                                   sensitivity=task == 'sr')
        return cache[task]
    return get


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
def test_untrained_rows_equal_the_degraded_input(results, task):
    result = results(task)
    methods = [r.method for r in result.rows if not r.sensitivity]
    assert methods == ['input'] + (['input_pil'] if task == 'sr' else []) + MAIN
    assert result.frames == [1, 2] and result.skipped == []
    base = result.row('input')
    assert np.all(np.isfinite(base.psnr)) and len(base.psnr) == 2
    # Known answer: a zero-initialised network returns its baseline, so every untrained row
    # equals the input row (SR: the bicubic the networks add their residual to; deblur: the
    # frame prior the networks read as frame t, the same in every row).
    if task in PRIOR_TASKS:
        base = result.row('single')
        assert not np.allclose(base.psnr, result.row('input').psnr)
    for r in result.rows:
        if r.method.startswith('input'):
            continue
        assert not r.trained and 'untrained (no weights)' in r.label
        np.testing.assert_allclose(r.psnr, base.psnr, rtol=0, atol=1e-6)
        np.testing.assert_allclose(r.ssim, base.ssim, rtol=0, atol=1e-9)
        assert all(t > 0 for t in r.time_s)
    assert sum('no weights file' in w for w in result.warnings) == 4
    assert any('no separate Ours-S weights' in w for w in result.warnings)


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
def test_input_row_is_a_direct_psnr_of_degrade(results, small_drive, task):
    result = results(task)
    drive = KittiDrive(small_drive)
    border = 8 if task == 'sr' else 0
    assert result.crop == border
    psnr, ssim, psnr_pil, psnr_prior = [], [], [], []
    for t in result.frames:
        clean = drive.image(t)
        # Frame t is the first frame degraded from the sample's stream (seed 0, frame t).
        degraded = deg.degrade(clean, task, rng=np.random.default_rng([0, t]), train=False)
        target = deg.target_for(clean, task)
        if task == 'sr':
            x = torch.from_numpy(degraded).permute(2, 0, 1)[None].float() / 255
            up = F.interpolate(x, scale_factor=4, mode='bicubic', align_corners=False)
            pil = deg.upscale_bicubic(degraded)[border:-border, border:-border]
            output = (up[0].clamp(0, 1) * 255).round().byte().permute(1, 2, 0).numpy()
            output, target = output[border:-border, border:-border], \
                target[border:-border, border:-border]
            psnr_pil.append(10 * math.log10(255 ** 2 / np.mean(
                (pil.astype(float) - target) ** 2)))
        else:
            output = degraded
        psnr.append(10 * math.log10(255 ** 2 / np.mean((output.astype(float) - target) ** 2)))
        if task in PRIOR_TASKS:
            # The untrained networks return the prior of the degraded frame t.
            prior = frame_prior(task, degraded)
            psnr_prior.append(10 * math.log10(255 ** 2 / np.mean(
                (prior.astype(float) - target) ** 2)))
        ssim.append(structural_similarity(target, output, channel_axis=2, data_range=255,
                                          gaussian_weights=True, sigma=1.5,
                                          use_sample_covariance=False))
    base = result.row('input')
    if task == 'sr':
        # The nets' phase-form bicubic equals F.interpolate up to float rounding.
        np.testing.assert_allclose(base.psnr, psnr, rtol=0, atol=1e-3)
        np.testing.assert_allclose(base.ssim, ssim, rtol=0, atol=1e-4)
        np.testing.assert_allclose(result.row('input_pil').psnr, psnr_pil, rtol=0, atol=1e-9)
    else:
        np.testing.assert_allclose(base.psnr, psnr, rtol=0, atol=1e-9)
        np.testing.assert_allclose(base.ssim, ssim, rtol=0, atol=1e-9)
    if task in PRIOR_TASKS:
        np.testing.assert_allclose(result.row('single').psnr, psnr_prior, rtol=0, atol=1e-4)


def test_sensitivity_rows_share_the_ours_m_weights(results):
    result = results('sr')
    rows = [r for r in result.rows if r.sensitivity]
    assert [(r.num_sweeps, r.block_size) for r in rows] == (
        [(5, b) for b in (1, 3, 5, 7)] + [(s, 3) for s in (1, 3, 5, 7)])
    ours_m = result.row('ours_m')
    assert (ours_m.num_sweeps, ours_m.block_size) == (5, 3)
    assert result.row('ours_m_b3').time_s == ours_m.time_s  # the same computation
    assert result.row('ours_s').time_s == result.row('ours_m_s1').time_s
    table = format_table(result)
    assert 'Table 5' in table and 'Ours-M b=7, 5 sweeps' in table


def test_figure_grid_has_every_method_and_ground_truth(results):
    result = results('deblur')
    assert result.figure_frame in result.frames
    labels = set(result.figure)
    assert labels == {'Ground truth'} | {r.label for r in result.rows}
    grid = figure_grid(result, columns=4)
    tile_h, tile_w = result.figure['Ground truth'].shape[:2]
    assert grid.shape == (2 * (tile_h + 22), 4 * tile_w, 3) and grid.dtype == np.uint8
    np.testing.assert_array_equal(grid[22:22 + tile_h, :tile_w], result.figure['Ground truth'])


def test_cli_prints_table_and_writes_json_and_png(small_drive, no_weights, tmp_path, capsys):
    out_json, out_png = tmp_path / 'e.json', tmp_path / 'f.png'
    rc = cli.main(['eval', str(small_drive), '--task', 'denoise', '--weights-dir',
                   str(no_weights), '--frames', '2:3', '--json', str(out_json), '--figure',
                   str(out_png), '--no-progress'])
    assert rc == 0
    text = capsys.readouterr().out
    assert text.count('warning: ') == 5 and 'Degraded input' in text and 'Ours-M' in text
    data = json.loads(out_json.read_text())
    assert data['task'] == 'denoise' and data['frames'] == [2] and data['crop_px'] == 0
    assert data['metrics']['ssim']['sigma'] == 1.5
    assert [r['method'] for r in data['rows']] == ['input'] + MAIN
    for row in data['rows']:
        assert set(row) == {'method', 'label', 'weights', 'trained', 'num_sweeps',
                            'block_size', 'sensitivity', 'psnr_db', 'ssim', 'time_ms',
                            'time_rel_ours_m', 'per_frame'}
        assert len(row['per_frame']) == 1 and row['per_frame'][0]['frame'] == 2
    assert next(r for r in data['rows'] if r['method'] == 'ours_m')['time_rel_ours_m'] == 1.0
    assert out_png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with Image.open(out_png) as image:
        assert image.mode == 'RGB' and image.size[0] > 0


def test_trained_weights_are_used_and_frames_default_after_training(small_drive, tmp_path):
    torch.manual_seed(0)
    net = build_net('deblur', 'ours_m')
    with torch.no_grad():
        net.tail.weight.normal_(0, 0.01)
    config = {'drives': [f'../elsewhere/{small_drive.name}'], 'drive_frames': [0, 2]}
    save_weights(tmp_path / 'deblur_ours_m.pt', net, task='deblur', variant='ours_m',
                 block_size=5, num_sweeps=3, training_data=['test'], val_psnr=None,
                 config=config)
    result = evaluate(small_drive, 'deblur', weights_dir=tmp_path)
    # Frames 0..1 trained (per the metadata), so only frame 2 is evaluated.
    assert result.frames == [2]
    ours_m = result.row('ours_m')
    assert ours_m.trained and 'untrained' not in ours_m.label
    assert (ours_m.num_sweeps, ours_m.block_size) == (3, 5)
    assert (result.row('ours_s').num_sweeps, result.row('ours_s').block_size) == (1, 5)
    assert abs(ours_m.psnr[0] - result.row('input').psnr[0]) > 1e-3
    assert sum('no weights file' in w for w in result.warnings) == 3


def test_bad_weights_raise(small_drive, tmp_path):
    (tmp_path / 'sr_dis.pt').write_bytes(b'not a torch file')
    with pytest.raises(WeightsError, match='cannot read weights'):
        evaluate(small_drive, 'sr', weights_dir=tmp_path)
    (tmp_path / 'sr_dis.pt').unlink()
    save_weights(tmp_path / 'sr_single.pt', build_net('deblur', 'single'), task='deblur',
                 variant='single', block_size=7, num_sweeps=0, training_data=[],
                 val_psnr=None)
    with pytest.raises(WeightsError, match="weights are for task 'deblur'"):
        evaluate(small_drive, 'sr', weights_dir=tmp_path)


@pytest.mark.parametrize('kwargs,error,match', [
    ({'task': 'inpaint'}, ConfigError, 'task must be one of'),
    ({'task': 'sr', 'crop': -1}, ConfigError, 'crop must be >= 0'),
    ({'task': 'sr', 'frames': (10, 20)}, ConfigError, 'leaves no frame'),
])
def test_bad_arguments(small_drive, no_weights, kwargs, error, match):
    with pytest.raises(error, match=match):
        evaluate(small_drive, weights_dir=no_weights, **kwargs)


def test_bad_drive_and_frames(tmp_path, capsys):
    with pytest.raises(DataError, match='no such drive folder'):
        evaluate(tmp_path / 'absent', 'sr')
    for text in ('5:2', 'a:b', '3', '-1:4'):
        with pytest.raises(ConfigError, match='--frames'):
            parse_frames(text)
    assert parse_frames('10:20') == (10, 20)
    assert cli.main(['eval', str(tmp_path), '--task', 'sr', '--no-progress']) == 1
    assert 'sparse-enhance eval: error:' in capsys.readouterr().err


def test_degradation_grid_rows_kernels_and_cli(small_drive, no_weights, tmp_path, capsys):
    from sparse_enhance.tools.evaluate import evaluate_grid, format_grid
    grid = evaluate_grid([small_drive], 'sr', weights_dir=no_weights)
    assert grid.degradations == [d.name for d in deg.degradation_grid('sr')]
    drive = KittiDrive(small_drive)
    for entry in deg.degradation_grid('sr'):
        (result,) = grid.results[entry.name]
        assert [r.method for r in result.rows] == ['input', 'input_pil', 'single', 'ours_m',
                                                   'ours_m_alone']
        # Known answer: the PIL bicubic row is a direct PSNR of that kernel's LR input.
        expected = []
        for t in result.frames:
            low = deg.apply_degradation(drive.image(t), entry)
            target = deg.target_for(drive.image(t), 'sr')
            expected.append(psnr(deg.upscale_bicubic(low)[8:-8, 8:-8], target[8:-8, 8:-8]))
        np.testing.assert_allclose(result.row('input_pil').psnr, expected, atol=1e-9)
        # Untrained nets return the bicubic they add to.
        np.testing.assert_allclose(result.row('ours_m').psnr, result.row('input').psnr,
                                   atol=1e-6)
    # Antialiasing changes the input: the kernels give different inputs.
    means = {n: grid.mean_psnr(n, 'input') for n in grid.degradations}
    assert len({round(v, 6) for v in means.values()}) == len(means)
    table = format_grid(grid)
    assert all(n in table for n in grid.degradations) and 'M-single' in table
    assert 'M-alone' in table
    out_json = tmp_path / 'grid.json'
    assert cli.main(['eval', str(small_drive), '--task', 'sr', '--degradation-grid',
                     '--weights-dir', str(no_weights), '--json', str(out_json),
                     '--no-progress']) == 0
    assert 'degradation grid' in capsys.readouterr().out
    data = json.loads(out_json.read_text())
    assert [d['name'] for d in data['degradations']] == grid.degradations
    assert data['degradations'][2]['psnr_db']['input'] == pytest.approx(means['area'])
    assert cli.main(['eval', str(small_drive), str(small_drive), '--task', 'sr',
                     '--weights-dir', str(no_weights)]) == 1
    assert 'only with --degradation-grid' in capsys.readouterr().err
    assert cli.main(['eval', str(small_drive), '--task', 'sr', '--degradation-grid',
                     '--frames', '1:3', '--frames', '1:2', '--weights-dir',
                     str(no_weights)]) == 1
    assert 'once per DATA drive' in capsys.readouterr().err


def test_trained_frames_tells_same_named_drives_apart(tmp_path):
    from sparse_enhance.tools.evaluate import trained_frames
    a, b = tmp_path / 'a' / 'drive_0052_sync', tmp_path / 'b' / 'drive_0052_sync'
    config = {'drives': [str(a), str(b)], 'drive_frame_ranges': [[0, 10], [0, 28]]}
    assert trained_frames(config, a) == [0, 10]
    assert trained_frames(config, b) == [0, 28]
    # Elsewhere: matched by name, the union of the ranges.
    assert trained_frames(config, tmp_path / 'c' / 'drive_0052_sync') == [0, 28]
    assert trained_frames(config, tmp_path / 'drive_0001_sync') is None
    assert trained_frames({'drives': [str(a)]}, a) == []
    assert trained_frames({'drives': [str(a)], 'drive_frames': [0, 4]}, a) == [0, 4]


def test_weights_of_the_centered5_mode_are_scored_on_their_own_samples(tmp_path):
    drive = synthetic.generate_drive(tmp_path / 'syn6', frames=6, seed=1001, progress=False,
                                     config=SMALL)
    weights = tmp_path / 'weights'
    weights.mkdir()
    net = build_net('denoise', 'ours_m', num_temporal=4)
    save_weights(weights / 'denoise_ours_m.pt', net, task='denoise', variant='ours_m',
                 block_size=7, num_sweeps=5, training_data=[], val_psnr=None,
                 config={'mode': 'centered5'},
                 extra={'mode': 'centered5'})
    result = evaluate(drive, 'denoise', weights_dir=weights, methods=['single', 'dis', 'ours_m'])
    # Every row on the frames with t-2 .. t+2: the widest mode of the loaded weights.
    assert result.frames == [2, 3]
    base = result.row('input')
    for method in ('single', 'dis', 'ours_m'):   # zero-initialised: the input
        np.testing.assert_allclose(result.row(method).psnr, base.psnr, rtol=0, atol=1e-6)


def _blend_only_denoise_weights(folder: Path, config: 'dict | None' = None) -> Path:
    # A denoise Ours-M net that only blends its warped frames in (blend weight 0.5 per frame,
    # nothing else), saved as the folder's denoise_ours_m.pt.
    folder.mkdir()
    net = build_net('denoise', 'ours_m')
    with torch.no_grad():
        net.tail.bias[3 * net.scale ** 2:] = 0.5
    save_weights(folder / 'denoise_ours_m.pt', net, task='denoise', variant='ours_m',
                 block_size=7, num_sweeps=5, training_data=[], val_psnr=None, config=config)
    return folder


def test_ours_m_alone_runs_the_network_without_its_temporal_frames(small_drive, tmp_path):
    # Known answer: the blend-only net returns frame t itself when every slot is empty (mask
    # 0), and something else with the real temporal frames.
    weights = _blend_only_denoise_weights(tmp_path / 'weights')
    result = evaluate(small_drive, 'denoise', weights_dir=weights, methods=['ours_m',
                                                                            'ours_m_alone'])
    base = result.row('input')
    np.testing.assert_allclose(result.row('ours_m_alone').psnr, base.psnr, rtol=0, atol=1e-9)
    assert np.all(np.abs(np.array(result.row('ours_m').psnr) - base.psnr) > 0.01)


def test_fill_search_scores_ours_m_the_nodes_way_or_as_trained(small_drive, tmp_path):
    # A blend-only denoise net trained (per its metadata) with the rotation fill and no
    # search: by default eval scores it so; --fill-search on feeds it the node's searched
    # fill, which moves its output; off is the default here.
    weights = _blend_only_denoise_weights(tmp_path / 'weights',
                                          {'fill': 'rotation', 'fill_confidence': 0.5})
    scores = {search: evaluate(small_drive, 'denoise', weights_dir=weights, methods=['ours_m'],
                               fill_search=search).row('ours_m').psnr
              for search in (None, False, True)}
    assert scores[None] == scores[False]
    assert np.abs(np.array(scores[True]) - scores[False]).max() > 1e-3
