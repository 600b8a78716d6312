"""Tests of the training data (data/training.py) and ``sparse-enhance train`` (tools/train.py)."""

from pathlib import Path

import numpy as np
import pytest
from sparse_enhance.data import synthetic
from sparse_enhance.data.training import (cache_samples, dis_flow, load_sample, random_crop,
                                          SampleSpec)
from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.nets import build_net, load_weights
from sparse_enhance.tools import cli
from sparse_enhance.tools.train import load_config, train
import torch

# Full height: the road and every LiDAR point lie in the lower part of the frame.
SMALL = synthetic.SynthConfig(width=256, height=375, lidar_columns=720)


@pytest.fixture(scope='module')
def small_drive(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('drive') / 'syn'
    return synthetic.generate_drive(out, frames=5, seed=7, progress=False, config=SMALL)


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding='utf-8')
    return path


@pytest.mark.parametrize('text,match', [
    ('task: sr\nvariant: ours_m\ndrives: [a]\nlearning_rate: 1\n',
     "unknown keys \\['learning_rate'\\]"),
    ('task: sr\nvariant: ours_m\ndrives: [a]\nsteps: many\n', 'steps must be of type int'),
    ('task: sr\nvariant: ours_m\ndrives: a\n', 'drives must be of type list'),
    ('task: inpaint\nvariant: ours_m\ndrives: [a]\n', 'task must be one of'),
    ('task: sr\nvariant: rbpn\ndrives: [a]\n', 'variant must be one of'),
    ('task: sr\nvariant: ours_m\n', 'give drives and/or synth_seeds'),
    ('task: sr\nvariant: ours_m\ndrives: [a]\nblock_size: 4\n', 'block_size must be odd'),
    ('task: sr\nvariant: ours_m\ndrives: [a]\ncrop: [4, 64]\n', 'crop must be'),
    ('- just\n- a list\n', 'YAML mapping'),
    ('task: [unclosed\n', 'cannot read config'),
    ('task: denoise\nvariant: ours_m\ndrives: [a]\nmode: centered5\n',
     'mode centered5 has 4 temporal frames: set arch_kwargs num_temporal: 4'),
])
def test_bad_configs_raise(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_config(_write(tmp_path / 'c.yaml', text))


def test_config_defaults_and_relative_drives(tmp_path):
    config = load_config(_write(tmp_path / 'c.yaml',
                                'task: deblur\nvariant: ours_s\ndrives: [d/x]\n'))
    assert config.num_sweeps == 1 and config.block_size == 7
    assert config.drives == [str(tmp_path / 'd' / 'x')]
    assert config.weights_out.endswith('deblur_ours_s.pt')
    sr = load_config(_write(tmp_path / 's.yaml', 'task: sr\nvariant: dis\nsynth_seeds: [3]\n'))
    assert sr.num_sweeps == 5 and sr.block_size == 3


@pytest.mark.parametrize('task,flow', [('sr', 'depth'), ('denoise', 'dis'), ('deblur', 'none')])
def test_cached_samples_shapes_and_determinism(small_drive, tmp_path, task, flow):
    spec = SampleSpec(task, flow=flow, num_sweeps=2, block_size=3, seed=5)
    files = cache_samples(small_drive, spec, tmp_path / 'a')
    assert [load_sample(f)['frame'] for f in files] == [1, 2, 3]
    sample = load_sample(files[0])
    h, w = (93, 64) if task == 'sr' else (375, 256)
    up = 4 if task == 'sr' else 1
    assert sample['current'].shape == (h, w, 3) and sample['current'].dtype == np.uint8
    assert sample['warped'].shape == sample['unwarped'].shape == (2, h, w, 3)
    assert sample['mask'].shape == sample['confidence'].shape == (2, h, w)
    assert sample['depth'].shape == (h, w) and sample['target'].shape == (h * up, w * up, 3)
    assert (sample['depth'] > 0).any()
    if flow == 'none':
        assert not sample['mask'].any()
    else:
        assert sample['mask'].mean() > 0.2
    again = load_sample(cache_samples(small_drive, spec, tmp_path / 'b')[0])
    for key in sample:
        np.testing.assert_array_equal(sample[key], again[key])


def test_depth_warp_aligns_temporal_frames(small_drive, tmp_path):
    # On a static synthetic street the depth flow must align frame k with frame t.
    spec = SampleSpec('denoise', flow='depth', num_sweeps=3, block_size=3, egomotion='pose')
    _assert_warps_align(load_sample(cache_samples(small_drive, spec, tmp_path)[1]), 2)


def _assert_warps_align(sample, slots):
    """Each slot's warp is nearer frame t than its unwarped frame, where its mask holds."""
    current = sample['current'].astype(np.float64)
    for k in range(slots):
        mask = sample['mask'][k]
        err_warp = np.abs(sample['warped'][k][mask] - current[mask]).mean()
        err_none = np.abs(sample['unwarped'][k][mask] - current[mask]).mean()
        assert err_warp < 0.8 * err_none, (k, err_warp, err_none)


def test_centered5_samples_warp_four_temporal_frames_in_slot_order(small_drive, tmp_path):
    spec = SampleSpec('denoise', flow='depth', num_sweeps=3, block_size=3, egomotion='pose',
                      mode='centered5')
    assert spec.offsets == (-1, 1, -2, 2)
    assert spec.key(small_drive) != SampleSpec('denoise', flow='depth', num_sweeps=3,
                                               block_size=3, egomotion='pose').key(small_drive)
    files = cache_samples(small_drive, spec, tmp_path)
    # 5 frames: only t = 2 has t-2 .. t+2.
    assert [f.name for f in files] == ['frame_000002.npz']
    sample = load_sample(files[0])
    assert sample['warped'].shape[0] == 4 and sample['unwarped'].shape[0] == 4
    _assert_warps_align(sample, 4)
    current = sample['current'].astype(np.float64)
    # The farther frames (t-2, t+2) move more than the nearer ones (t-1, t+1).
    moved = [np.abs(sample['unwarped'][k].astype(np.float64) - current).mean()
             for k in range(4)]
    assert moved[2] > moved[0] and moved[3] > moved[1]


def test_missing_slots_are_one_side_from_a_depth_on():
    from sparse_enhance.data.training import missing_slots
    drawn = {tuple(missing_slots((-1, 1, -2, 2), np.random.default_rng(i))) for i in range(200)}
    # The past (t-1 and t-2, or t-2), or the future (t+1 and t+2, or t+2).
    assert drawn == {(0, 2), (2,), (1, 3), (3,)}
    assert {tuple(missing_slots((-1, 1), np.random.default_rng(i)))
            for i in range(100)} == {(0,), (1,)}
    # Causal has no future: half of the draws lack nothing.
    assert {tuple(missing_slots((-1, -2), np.random.default_rng(i)))
            for i in range(100)} == {(), (0, 1), (1,)}


def test_empty_slots_hold_what_the_node_feeds_for_a_missing_frame():
    from sparse_enhance.data.training import empty_slots
    from sparse_enhance.nets.inputs import quantize_inputs
    rng = np.random.default_rng(0)
    current = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    warped = rng.integers(0, 256, (4, 6, 8, 3), dtype=np.uint8)
    unwarped = rng.integers(0, 256, (4, 6, 8, 3), dtype=np.uint8)
    mask, confidence = rng.random((4, 6, 8)) > 0.3, rng.random((4, 6, 8))
    depth = rng.random((6, 8)).astype(np.float32) * 40
    sample = {k: np.copy(v) for k, v in
              quantize_inputs(current, warped, unwarped, mask, confidence, depth).arrays().items()}
    out = empty_slots(sample, [1, 3])
    # The node's slots of a frame it lacks (pipeline/enhancer.py _Slots.of_frame).
    warped[[1, 3]] = current
    unwarped[[1, 3]] = current
    mask[[1, 3]] = False
    confidence[[1, 3]] = 0.0
    node = quantize_inputs(current, warped, unwarped, mask, confidence, depth).arrays()
    for key in node:
        np.testing.assert_array_equal(out[key], node[key], err_msg=key)
    assert sample['warped'][1].tobytes() != out['warped'][1].tobytes()   # not in place
    assert empty_slots(sample, []) is sample


def test_dis_flow_recovers_a_shift():
    rng = np.random.default_rng(0)
    base = (rng.random((60, 80, 3)) * 255).astype(np.uint8)
    import cv2
    base = cv2.GaussianBlur(base, (0, 0), 2.0)
    shifted = np.roll(base, 3, axis=1)  # content moves 3 px right in frame k
    flow, valid = dis_flow(base, shifted)
    np.testing.assert_allclose(np.median(flow[10:-10, 10:-10, 0]), 3.0, atol=0.3)
    np.testing.assert_allclose(np.median(flow[10:-10, 10:-10, 1]), 0.0, atol=0.3)
    assert valid[10:-10, 10:-14].all() and not valid[:, -1].any()


def test_random_crop_keeps_target_aligned():
    rng = np.random.default_rng(0)
    sample = {'current': rng.integers(0, 255, (20, 30, 3), dtype=np.uint8),
              'depth': np.zeros((20, 30), np.float16),
              'warped': np.zeros((2, 20, 30, 3), np.uint8),
              'unwarped': np.zeros((2, 20, 30, 3), np.uint8),
              'mask': np.zeros((2, 20, 30), bool), 'confidence': np.zeros((2, 20, 30), np.uint8)}
    sample['target'] = np.repeat(np.repeat(sample['current'], 4, 0), 4, 1)
    crop = random_crop(sample, (8, 12), 4, rng)
    assert crop['current'].shape == (8, 12, 3) and crop['target'].shape == (32, 48, 3)
    np.testing.assert_array_equal(crop['target'][::4, ::4], crop['current'])


def test_corrupt_sample_raises(tmp_path):
    bad = tmp_path / 'frame_000001.npz'
    bad.write_bytes(b'garbage')
    with pytest.raises(DataError, match='cannot read sample'):
        load_sample(bad)


def test_few_steps_on_a_tiny_batch_lower_the_loss():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    pool = torch.nn.functional.avg_pool2d
    clean = torch.rand(4, 3, 32, 32, generator=gen)
    for _ in range(2):  # smooth, so that denoising is learnable in a few steps
        clean = pool(clean, 7, 1, 3, count_include_pad=False)
    clean = (clean - clean.mean()) * 4 + 0.5
    noisy = (clean + 0.1 * torch.randn(clean.shape, generator=gen)).clamp(0, 1)
    net = build_net('denoise', 'single', features=8).train()
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = (net(noisy) - clean).abs().mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.9 * losses[0], losses[::10]


def test_train_writes_weights_and_resumes(small_drive, tmp_path):
    config_path = _write(tmp_path / 'c.yaml', f"""
task: deblur
variant: ours_m
drives: [{small_drive}]
num_sweeps: 2
arch_kwargs: {{features: 8}}
steps: 4
batch_size: 2
crop: [32, 32]
val_every: 2
checkpoint_every: 2
cache_dir: {tmp_path / 'cache'}
out_dir: {tmp_path / 'out'}
""")
    lines = []
    summary = train(load_config(config_path), progress=False, log=lines.append)
    assert summary['steps'] == 4 and Path(summary['weights']).is_file()
    assert any('validation PSNR' in line for line in lines)
    net, meta = load_weights(summary['weights'], expected_task='deblur')
    assert meta['variant'] == 'ours_m' and meta['num_sweeps'] == 2 and meta['steps'] == 4
    assert meta['val_psnr'] == pytest.approx(summary['val_psnr'])
    assert net.features == 8
    assert cli.main(['train', '--config', str(config_path), '--resume', '--steps', '6']) == 0
    _, meta = load_weights(summary['weights'])
    assert meta['steps'] == 6


def test_resume_without_checkpoint_fails(small_drive, tmp_path, capsys):
    config_path = _write(tmp_path / 'c.yaml', f"""
task: denoise
variant: single
drives: [{small_drive}]
steps: 1
cache_dir: {tmp_path / 'cache'}
out_dir: {tmp_path / 'out'}
""")
    assert cli.main(['train', '--config', str(config_path), '--resume']) == 1
    assert 'no checkpoint' in capsys.readouterr().err


def test_evaluation_samples_use_the_fixed_degradation(small_drive, tmp_path):
    from sparse_enhance.data import degrade
    spec = SampleSpec('deblur', flow='none', num_sweeps=1, evaluation=True, blur='fixed')
    sample = load_sample(cache_samples(small_drive, spec, tmp_path, frames=[2])[0])
    fixed = degrade.DegradeConfig(blur_per_frame=False)
    expected = degrade.degrade(sample['target'], 'deblur', config=fixed)  # sigma 2.0
    np.testing.assert_array_equal(sample['current'], expected)
    train_spec = SampleSpec('deblur', flow='none', num_sweeps=1)
    assert train_spec.key(small_drive) != spec.key(small_drive)
    per_frame = SampleSpec('deblur', flow='none', num_sweeps=1, evaluation=True)
    assert per_frame.key(small_drive) != spec.key(small_drive)
    # The protocol is no part of the other tasks' keys.
    assert SampleSpec('sr', blur='fixed').key(small_drive) == SampleSpec('sr').key(small_drive)


def test_family_samples_copies_keys_and_intrinsics(small_drive, tmp_path):
    from sparse_enhance.data import degrade
    from sparse_enhance.data.kitti import KittiDrive
    spec = SampleSpec('sr', flow='depth', num_sweeps=2, seed=3, degradation='family', copies=2)
    files = cache_samples(small_drive, spec, tmp_path, frames=[1, 2])
    assert [f.name for f in files] == ['frame_000001.npz', 'frame_000001_c1.npz',
                                       'frame_000002.npz', 'frame_000002_c1.npz']
    samples = [load_sample(f) for f in files]
    assert [int(s['copy']) for s in samples] == [0, 1, 0, 1]
    drive = KittiDrive(small_drive)
    for sample in samples:
        t, copy = int(sample['frame']), int(sample['copy'])
        # The stored input is the drawn degradation of the clean frame (one draw per sample).
        rng = np.random.default_rng([3, t] + ([copy] if copy else []))
        chosen = degrade.sample_degradations('sr', rng, 3)[0]
        assert str(sample['degradation']) == chosen.name
        np.testing.assert_array_equal(sample['current'],
                                      degrade.apply_degradation(drive.image(t), chosen))
    assert len({str(s['degradation']) for s in samples}) > 1
    # Keys: the family and its copies are part of the key; the fixed protocol's is unchanged.
    fixed = SampleSpec('sr', flow='depth', num_sweeps=2, seed=3)
    assert spec.key(small_drive) != fixed.key(small_drive)
    assert spec.key(small_drive) != SampleSpec('sr', flow='depth', num_sweeps=2, seed=3,
                                               degradation='family').key(small_drive)
    assert fixed.key(small_drive) == SampleSpec('sr', flow='depth', num_sweeps=2, seed=3,
                                                degradation='fixed').key(small_drive)
    with pytest.raises(ConfigError, match='copies'):
        SampleSpec('sr', copies=2)
    with pytest.raises(ConfigError, match='no sr grid degradation'):
        SampleSpec('sr', degradation='lanczos')


def test_grid_samples_and_shifted_intrinsics_reach_the_front_end(small_drive, tmp_path,
                                                                 monkeypatch):
    from sparse_enhance.data import degrade, training
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(small_drive)
    spec = SampleSpec('sr', flow='depth', num_sweeps=2, degradation='area')
    sample = load_sample(cache_samples(small_drive, spec, tmp_path, frames=[2])[0])
    np.testing.assert_array_equal(sample['current'],
                                  degrade.downscale(degrade.crop_to_multiple(drive.image(2)),
                                                    'area'))
    # Every family sample projects with its own K (the shift moves the principal point).
    seen = []
    original = training._set_intrinsics
    monkeypatch.setattr(training, '_set_intrinsics',
                        lambda front, K: (seen.append(K.copy()), original(front, K)))
    family = SampleSpec('sr', flow='depth', num_sweeps=2, degradation='family', seed=1)
    samples = list(training.build_samples(drive, family, [1, 2]))
    assert len(seen) == 2
    for K, t in zip(seen, [1, 2]):
        chosen = degrade.sample_degradations('sr', np.random.default_rng([1, t]), 3)[0]
        np.testing.assert_allclose(K, degrade.degradation_intrinsics(drive.calib.K, chosen))
        assert any(chosen.shift)
    assert all(s['mask'].mean() > 0.2 for s in samples)


def test_config_family_frame_ranges_and_validation_drives(small_drive, tmp_path):
    from sparse_enhance.data import degrade
    from sparse_enhance.tools.train import prepare_samples
    config = load_config(_write(tmp_path / 'c.yaml', f"""
task: sr
variant: single
drives: [{small_drive}, {small_drive}]
drive_frame_ranges: [[0, 3], [0, 2]]
val_drives: [{small_drive}]
val_drive_frames: [[3, 4]]
degradation: family
degradations_per_frame: 2
cache_dir: {tmp_path / 'cache'}
"""))
    train_files, val_files = prepare_samples(config, progress=False)
    # Frames t 1..2 and t 1 (the same drive twice: the same cached files), 2 draws each.
    assert [f.name for f in train_files] == ['frame_000001.npz', 'frame_000001_c1.npz',
                                             'frame_000002.npz', 'frame_000002_c1.npz',
                                             'frame_000001.npz', 'frame_000001_c1.npz']
    # Validation: frame 3 under every grid degradation.
    names = [str(load_sample(f)['degradation']) for f in val_files]
    assert names == [d.name for d in degrade.degradation_grid('sr')]
    assert all(int(load_sample(f)['frame']) == 3 for f in val_files)


@pytest.mark.parametrize('text,match', [
    ('degradation: mixed\n', "degradation must be 'fixed' or 'family'"),
    ('degradations_per_frame: 3\n', 'degradations_per_frame must be'),
    ('drive_frame_ranges: [[0, 3], [0, 2]]\n', 'one \\[start, stop\\] per drive'),
    ('drive_frame_ranges: [[3, 1]]\n', 'frame range must be'),
    ('val_drives: [a]\nval_drive_frames: [[0, 1], [1, 2]]\n', 'per val_drives entry'),
])
def test_bad_family_configs_raise(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_config(_write(tmp_path / 'c.yaml', 'task: sr\nvariant: single\ndrives: [a]\n'
                           + text))


def test_init_weights_makes_ours_m_start_as_the_single_frame_net(tmp_path):
    from sparse_enhance.errors import WeightsError
    from sparse_enhance.nets import save_weights
    from sparse_enhance.tools.train import init_from_weights
    torch.manual_seed(0)
    single = build_net('sr', 'single', features=8, num_blocks=2)
    with torch.no_grad():
        single.tail.weight.normal_(0.0, 0.1)
    path = save_weights(tmp_path / 'sr_single.pt', single, task='sr', variant='single',
                        block_size=3, num_sweeps=0, training_data=[], val_psnr=None)
    ours = build_net('sr', 'ours_m', features=8, num_blocks=2)
    assert init_from_weights(ours, path, 'sr') == ['front.frame.weight', 'front.frame.bias']
    gen = torch.Generator().manual_seed(1)
    inputs = {'current': torch.rand(1, 3, 12, 16, generator=gen),
              'warped': torch.rand(1, 2, 3, 12, 16, generator=gen),
              'unwarped': torch.rand(1, 2, 3, 12, 16, generator=gen),
              'mask': torch.ones(1, 2, 1, 12, 16), 'confidence': torch.ones(1, 2, 1, 12, 16),
              'depth': torch.rand(1, 1, 12, 16, generator=gen)}
    with torch.no_grad():
        np.testing.assert_array_equal(ours.eval()(**inputs).numpy(),
                                      single.eval()(inputs['current']).numpy())
    with pytest.raises(WeightsError, match="for task 'sr', not 'deblur'"):
        init_from_weights(build_net('deblur', 'ours_m'), path, 'deblur')
