"""Tests of the network-input assembly (nets/inputs.py): quantisation, tensors, one path for all.

The Enhancer (node, ``process``), the training samples and the training / evaluation tensors
build the network inputs through the same two functions; the last tests check that the
Enhancer, run on a real synthetic drive with the real front-end, feeds its network exactly the
tensors training makes of the cached sample of the same frame.
"""

import cv2
import numpy as np
import pytest
from sparse_enhance.core.deconvolve import blind_deconvolve
from sparse_enhance.data import degrade as deg, synthetic
from sparse_enhance.data.kitti import feed_oxts, KittiDrive
from sparse_enhance.data.training import build_samples, load_sample, SampleSpec
from sparse_enhance.nets.inputs import (DEPTH_SCALE_M, frame_prior, input_tensors,
                                        NetworkInputs, quantize_confidence, quantize_depth,
                                        quantize_inputs)
from sparse_enhance.pipeline.calibration import CameraModel
from sparse_enhance.pipeline.enhancer import Enhancer
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig
from sparse_enhance.tools.train import _to_tensors
import torch

H, W, T = 4, 5, 2


@pytest.fixture(scope='module')
def drive(tmp_path_factory) -> KittiDrive:
    # Full height: the road and every LiDAR point lie in the lower part of the frame.
    out = tmp_path_factory.mktemp('drive') / 'syn'
    return KittiDrive(synthetic.generate_drive(
        out, frames=4, seed=7, progress=False, workers=1,
        config=synthetic.SynthConfig(width=256, height=375, lidar_columns=720)))


def _arrays(seed=0):
    rng = np.random.default_rng(seed)
    current = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    warped = rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8)
    unwarped = rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8)
    mask = rng.random((T, H, W)) > 0.3
    confidence = np.where(mask, rng.random((T, H, W)), 0.0).astype(np.float32)
    depth = np.where(rng.random((H, W)) > 0.5, rng.uniform(2.0, 79.0, (H, W)), 0.0)
    return current, warped, unwarped, mask, confidence, depth.astype(np.float32)


def test_quantisation_known_answers():
    conf = np.array([0.0, 0.5, 1.0, 0.998, 1.5, -0.2], np.float32)
    np.testing.assert_array_equal(quantize_confidence(conf), [0, 128, 255, 254, 255, 0])
    assert quantize_confidence(conf).dtype == np.uint8
    np.testing.assert_array_equal(quantize_confidence(np.array([True, False])), [255, 0])
    depth = quantize_depth(np.array([[8.0, 0.0, 80.0]], np.float32), (1, 3))
    assert depth.dtype == np.float16 and DEPTH_SCALE_M == 80.0
    np.testing.assert_array_equal(depth, np.array([[0.1, 0.0, 1.0]], np.float16))
    none = quantize_depth(None, (2, 3))
    assert none.dtype == np.float16 and none.shape == (2, 3) and not none.any()


def test_quantize_inputs_gives_the_sample_dtypes_and_keys():
    inputs = quantize_inputs(*_arrays())
    arrays = inputs.arrays()
    assert list(arrays) == ['current', 'unwarped', 'warped', 'mask', 'confidence', 'depth']
    dtypes = {k: v.dtype for k, v in arrays.items()}
    assert dtypes == {'current': np.uint8, 'unwarped': np.uint8, 'warped': np.uint8,
                      'mask': bool, 'confidence': np.uint8, 'depth': np.float16}
    assert inputs.confidence.shape == inputs.mask.shape == (T, H, W)
    assert inputs.depth.shape == (H, W)


def test_tensors_follow_the_contract_and_round_trip_within_half_a_step(tmp_path):
    current, warped, unwarped, mask, confidence, depth = _arrays()
    inputs = quantize_inputs(current, warped, unwarped, mask, confidence, depth)
    x = input_tensors(inputs)
    assert x['current'].shape == (1, 3, H, W)
    assert x['warped'].shape == x['unwarped'].shape == (1, T, 3, H, W)
    assert x['mask'].shape == x['confidence'].shape == (1, T, 1, H, W)
    assert x['depth'].shape == (1, 1, H, W)
    assert all(v.dtype == torch.float32 for v in x.values())
    np.testing.assert_array_equal(x['current'][0].permute(1, 2, 0).numpy() * 255, current)
    np.testing.assert_array_equal(x['warped'][0, 1].permute(1, 2, 0).numpy() * 255, warped[1])
    np.testing.assert_array_equal(x['mask'][0, :, 0].numpy(), mask)
    np.testing.assert_allclose(x['confidence'][0, :, 0].numpy(), confidence,
                               atol=0.5 / 255 + 1e-7, rtol=0)
    np.testing.assert_allclose(x['depth'][0, 0].numpy() * DEPTH_SCALE_M, depth,
                               rtol=2.0 ** -11, atol=0)
    # Through an .npz as the sample cache stores it: the same tensors, bit for bit.
    np.savez(tmp_path / 's.npz', **inputs.arrays(), target=current)
    loaded = load_sample(tmp_path / 's.npz')
    again = input_tensors(loaded)
    assert all(torch.equal(again[k], x[k]) for k in x)
    tensors, target = _to_tensors([loaded], 'cpu')
    assert all(torch.equal(tensors[k], x[k]) for k in x)
    assert torch.equal(target, x['current'])


def test_a_batch_is_the_singles_stacked_and_takes_read_only_and_flipped_arrays():
    a, b = quantize_inputs(*_arrays(1)), quantize_inputs(*_arrays(2))
    frozen = {k: v.copy() for k, v in b.arrays().items()}
    for v in frozen.values():
        v.flags.writeable = False
    flipped = {k: np.flip(v, axis=-2 if v.ndim >= 3 and v.shape[-1] == 3 else -1)
               for k, v in a.arrays().items()}
    batch = input_tensors([a, frozen, flipped])
    for key, value in batch.items():
        assert value.shape[0] == 3
        assert torch.equal(value[0], input_tensors(a)[key][0])
        assert torch.equal(value[1], input_tensors(b)[key][0])
        assert torch.equal(value[2], input_tensors(flipped)[key][0])
    assert torch.equal(batch['current'][2], batch['current'][0].flip(-1))


def test_mismatched_shapes_raise():
    current, warped, unwarped, mask, confidence, depth = _arrays()
    with pytest.raises(ValueError, match='shapes disagree'):
        quantize_inputs(current, warped, unwarped[:1], mask, confidence, depth)
    with pytest.raises(ValueError, match='shapes disagree'):
        quantize_inputs(current, warped, unwarped, mask, confidence, depth[:2])


class RecordingNet(torch.nn.Module):
    """Returns the current frame; remembers the keyword inputs of every call."""

    inputs = 'flow'
    num_temporal = 2

    def __init__(self):
        super().__init__()
        self.calls = []

    def forward(self, current, **kwargs):
        self.calls.append({'current': current, **kwargs})
        return current


def _enhancer(drive, net, spec, size):
    K = deg.degraded_intrinsics(drive.calib.K, spec.task)
    camera = CameraModel(K=K, size=size, T_cam_lidar=drive.calib.T_cam2_velo,
                         T_cam_imu=drive.calib.T_cam2_imu)
    config = EnhancerConfig.for_task(spec.task, mode=spec.mode, num_sweeps=spec.num_sweeps,
                                     block_size=spec.block_size, egomotion=spec.egomotion,
                                     velocity_model=drive.velocity_model,
                                     velocity_source='topic')
    return Enhancer(config, camera, net=net, warn=lambda m: None)


@pytest.mark.parametrize('task, fill', [('deblur', 'none'), ('sr', 'none'),
                                        ('denoise', 'search'), ('denoise', 'standstill')])
def test_the_enhancer_feeds_what_training_stores(drive, monkeypatch, task, fill):
    # The Enhancer, fed the degraded frames of one cached sample with the drive's IMU and
    # sweeps, gives its network the very tensors training makes of that sample (denoise: with
    # the fill and its epipolar search, as the node runs it; and as at a standstill, where the
    # search runs along a virtual translation: every frame counts as one here).
    if fill == 'standstill':
        from sparse_enhance.core import epipolar
        monkeypatch.setattr(epipolar, 'SEARCH_MIN_PARALLAX', 1e9)
    searching = fill in ('search', 'standstill')
    spec = SampleSpec(task, flow='depth', num_sweeps=2, block_size=3 if task == 'sr' else 7,
                      fill='rotation' if searching else 'none', fill_search=searching)
    t = 2
    (sample,) = build_samples(drive, spec, [t])
    h, w = sample['current'].shape[:2]
    net = RecordingNet()
    enh = _enhancer(drive, net, spec, (w, h))
    enh.fill = {'fill': spec.fill, 'fill_confidence': spec.fill_confidence}
    feed_oxts(enh, *drive.imu_stream())
    for i in range(t + 2):
        enh.add_sweep(int(drive.velodyne_stamps_ns[i]), drive.scan(i)[:, :3])
    frames = {t - 1: sample['unwarped'][0], t: sample['current'], t + 1: sample['unwarped'][1]}
    outs = []
    for i, image in frames.items():
        enh.add_frame(int(drive.camera_stamps_ns[i]), image)
        outs += enh.poll()
    outs += enh.flush()
    stamps = [o.stamp_ns for o in outs]
    index = stamps.index(int(drive.camera_stamps_ns[t]))
    assert outs[index].fallback == '' and outs[index].flow_coverage > 0.1
    fed, stored = net.calls[index], input_tensors(sample)
    assert set(fed) == set(stored)
    assert ('prior' in sample) == (task == 'deblur')    # deblur: frame t deconvolved
    for key in set(stored) - {'depth'}:
        assert torch.equal(fed[key], stored[key]), key
    assert (fed['confidence'] > 0).any() and (stored['depth'] > 0).any()
    if fill == 'search':
        assert enh.fill_state['refilled'] > 0 and enh.fill_state['standstill'] == 0.0
    if fill == 'standstill':
        assert enh.fill_state['standstill'] == 1.0 and enh.fill_state['searched'] > 0
    # The sparse depth only reaches networks that read it (VEFusion's 'depth' mode); this
    # depth-flow network ignores its depth input and gets the zero image.
    assert not fed['depth'].any()


def test_a_fallback_frame_feeds_frame_t_everywhere_and_no_depth(drive):
    spec = SampleSpec('deblur', flow='depth', num_sweeps=2, block_size=7)
    images = [cv2.GaussianBlur(drive.image(i), (0, 0), 2.0) for i in range(3)]
    h, w = images[0].shape[:2]
    net = RecordingNet()
    enh = _enhancer(drive, net, spec, (w, h))   # no IMU: the frames fall back
    outs = []
    for i, image in enumerate(images):
        enh.add_sweep(int(drive.velodyne_stamps_ns[i]), drive.scan(i)[:, :3])
        enh.add_frame(int(drive.camera_stamps_ns[i]), image)
        outs += enh.poll()
    outs += enh.flush()
    assert [o.fallback for o in outs][1] == 'no_imu'
    frames = np.repeat(images[1][None], 2, axis=0)
    zeros = np.zeros((2, h, w), np.float32)
    # Frame t in every slot as it came; the network's frame t is its prior (deblur).
    expected = input_tensors(NetworkInputs(**quantize_inputs(
        images[1], frames, frames, zeros, zeros, None,
        prior=frame_prior('deblur', images[1])).arrays()))
    assert all(torch.equal(net.calls[1][k], expected[k]) for k in expected)
    assert not torch.equal(expected['current'], input_tensors(NetworkInputs(**quantize_inputs(
        images[1], frames, frames, zeros, zeros, None).arrays()))['current'])


def test_the_prior_is_what_the_network_reads_as_frame_t():
    current, warped, unwarped, mask, confidence, depth = _arrays()
    prior = (255 - current).astype(np.uint8)
    inputs = quantize_inputs(current, warped, unwarped, mask, confidence, depth, prior=prior)
    assert list(inputs.arrays())[-1] == 'prior' and inputs.network_current is inputs.prior
    tensors = input_tensors(inputs)
    np.testing.assert_allclose(tensors['current'][0].permute(1, 2, 0).numpy() * 255, prior,
                               atol=1e-4)
    # Mappings (a loaded sample, a crop) the same; a batch may not mix.
    assert torch.equal(input_tensors(inputs.arrays())['current'], tensors['current'])
    plain = quantize_inputs(current, warped, unwarped, mask, confidence, depth)
    with pytest.raises(ValueError, match='prior'):
        input_tensors([inputs, plain])
    with pytest.raises(ValueError, match='shapes disagree'):
        quantize_inputs(current, warped, unwarped, mask, confidence, depth, prior=prior[:2])
    assert frame_prior('sr', current) is None and frame_prior('denoise', current) is None
    np.testing.assert_array_equal(frame_prior('deblur', current), blind_deconvolve(current))
