"""Tests of the Enhancer: scheduling by mode, fallback, live config, resets, net inputs."""

import dataclasses

import numpy as np
import pytest
from sparse_enhance.core.frontend import FlowResult, FrameFlows
from sparse_enhance.core.warp import backward_warp, flow_to_map
from sparse_enhance.errors import ConfigError, EgoMotionError
from sparse_enhance.pipeline.calibration import CameraModel, load_camera_model
from sparse_enhance.pipeline.enhancer import default_front_end, Enhancer, FrontEnd
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig
from sparse_enhance.pipeline.results import (FALLBACK_EGOMOTION, FALLBACK_NO_FRAMES,
                                             FALLBACK_NO_IMU, FALLBACK_NO_LIDAR)
import torch

MS = 1_000_000
PERIOD = 100 * MS
T0 = 1_000_000_000_000
W, H = 8, 6


class FakeFrontEnd:
    """A FrontEnd: constant flow (dx=1) but in columns 0, 1; records calls; can refuse ego-motion.

    The frames k are warped with core.warp.backward_warp (the last column's flow leaves them).
    """

    instances: list = []

    def __init__(self, config, camera, fail=False):
        self.config, self.camera, self.fail = config, camera, fail
        self.block_size, self.num_sweeps = config.block_size, config.num_sweeps
        self.velocity_in_use, self.last_timings_ms = 'topic', {}
        self.imu, self.vel, self.sweeps, self.calls = [], [], [], []
        self.sample_maps = []
        FakeFrontEnd.instances.append(self)

    def add_imu(self, stamp_ns, gyro, accel, orientation=None):
        self.imu.append(stamp_ns)

    def add_velocity(self, stamp_ns, linear):
        self.vel.append(stamp_ns)

    def add_sweep(self, stamp_ns, points, *, register=True):
        self.sweeps.append(stamp_ns)
        return len(points)

    def velocity_status(self):
        return {'velocity_source': self.velocity_in_use, 'odometry': ''}

    def process(self, stamp_t, image_t, neighbours, *, sample_maps=()):
        self.calls.append((stamp_t, tuple(stamp for stamp, _ in neighbours)))
        self.sample_maps.append(tuple(sample_maps))
        if self.fail:
            raise EgoMotionError('IMU gap')
        w, h = self.camera.size
        flow = np.zeros((h, w, 2), np.float32)
        flow[..., 0] = 1.0
        valid = np.ones((h, w), bool)
        valid[:, :2] = False
        depth = np.full((h, w), 8.0, np.float32)
        results = []
        for k, (stamp, image) in enumerate(neighbours):
            warped, mask = (None, valid) if image is None else backward_warp(image, flow, valid)
            results.append(FlowResult(stamp, flow, mask, np.where(mask, 0.5, 0.0).astype(
                np.float32), depth, np.eye(4), warped,
                flow_to_map(flow) if k in sample_maps else None))
        return FrameFlows(stamp_t, results, depth, 0, ())


def test_the_real_front_end_and_the_fake_are_front_ends():
    config = EnhancerConfig.for_task('deblur')
    assert isinstance(default_front_end(config, camera()), FrontEnd)
    assert isinstance(FakeFrontEnd(config, camera()), FrontEnd)


class RecordingNet(torch.nn.Module):
    """Returns the current frame; remembers the keyword inputs of the last call."""

    inputs = 'flow'
    num_temporal = 2

    def __init__(self, upscale=1):
        super().__init__()
        self.upscale = upscale
        self.last = None

    def forward(self, current, **kwargs):
        self.last = {'current': current, **kwargs}
        return torch.nn.functional.interpolate(current, scale_factor=self.upscale) \
            if self.upscale > 1 else current


def camera(size=(W, H)):
    K = np.array([[10.0, 0, size[0] / 2], [0, 10.0, size[1] / 2], [0, 0, 1]])
    return CameraModel(K=K, size=size, T_cam_lidar=np.eye(4), T_cam_imu=np.eye(4))


def image(i, size=(W, H)):
    return np.full((size[1], size[0], 3), 10 * i, np.uint8)


def make(mode='centered', fail=False, net=None, **kw):
    FakeFrontEnd.instances.clear()
    config = EnhancerConfig.for_task('deblur', mode=mode, **kw)
    warnings = []
    enh = Enhancer(config, camera(), net=net or RecordingNet(),
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam, fail),
                   warn=warnings.append)
    return enh, warnings


def feed(enh, i, *, imu=True, lidar=True, frame=True):
    stamp = T0 + i * PERIOD
    if imu:
        enh.add_imu(stamp, np.zeros(3), np.array([0, 0, 9.81]))
    if lidar:
        enh.add_sweep(stamp + 2 * MS, np.ones((4, 3)))
    if frame:
        enh.add_frame(stamp, image(i), meta=f'f{i}')
    return enh.poll()


def test_centered_has_one_frame_of_latency_and_uses_t_minus_and_plus_one():
    enh, _ = make('centered')
    outs = [feed(enh, i) for i in range(4)]
    assert [len(o) for o in outs] == [0, 1, 1, 1]
    first, second = outs[1][0], outs[2][0]
    assert first.stamp_ns == T0 and first.meta == 'f0'
    # Frame 0 has no t-1: that slot holds frame t with a zero mask.
    assert first.neighbour_stamps == (T0 + PERIOD,)
    assert second.neighbour_stamps == (T0, T0 + 2 * PERIOD)
    assert second.fallback == ''
    # Columns 0, 1 have no flow; the last column's flow (dx = 1) leaves frame k.
    np.testing.assert_allclose(second.flow_coverage, (W - 3) / W, atol=1e-6)
    last = enh.flush()
    assert [e.stamp_ns for e in last] == [T0 + 3 * PERIOD]
    assert enh.counters['frames_out'] == 4 and enh.counters['dropped'] == 0


def test_causal_is_immediate_and_uses_two_past_frames():
    enh, _ = make('causal')
    outs = [feed(enh, i) for i in range(4)]
    assert [len(o) for o in outs] == [1, 1, 1, 1]
    assert outs[0][0].fallback == FALLBACK_NO_FRAMES
    assert outs[1][0].neighbour_stamps == (T0,)
    # Slot order as in training (config.MODE_OFFSETS): t-1, then t-2.
    assert outs[3][0].neighbour_stamps == (T0 + 2 * PERIOD, T0 + PERIOD)
    front = FakeFrontEnd.instances[-1]
    assert front.calls[-1] == (T0 + 3 * PERIOD, (T0 + 2 * PERIOD, T0 + PERIOD))


def test_centered5_has_two_frames_of_latency_and_fills_four_slots_in_training_order():
    net = RecordingNet()
    net.num_temporal = 4
    enh, _ = make('centered5', net=net)
    outs = [feed(enh, i) for i in range(5)]
    assert [len(o) for o in outs] == [0, 0, 1, 1, 1]
    first, third = outs[2][0], outs[4][0]
    # Frame 0: no t-1, t-2; its slots t+1, t+2 are filled.
    assert first.stamp_ns == T0 and first.neighbour_stamps == (T0 + PERIOD, T0 + 2 * PERIOD)
    # Frame 2: t-1, t+1, t-2, t+2 (config.MODE_OFFSETS), as the training samples have them.
    assert third.neighbour_stamps == (T0 + PERIOD, T0 + 3 * PERIOD, T0, T0 + 4 * PERIOD)
    values = [float(net.last['unwarped'][0, k, 0, 0, 0]) * 255 for k in range(4)]
    np.testing.assert_allclose(values, [10, 30, 0, 40], atol=1e-3)
    assert net.last['mask'].shape == (1, 4, 1, H, W)
    assert enh.lookahead_frames == 2
    assert [e.stamp_ns for e in enh.flush()] == [T0 + 3 * PERIOD, T0 + 4 * PERIOD]
    assert enh.counters['frames_out'] == 5 and enh.counters['dropped'] == 0


def test_a_timed_out_centered5_frame_keeps_the_t_plus_1_it_has():
    net = RecordingNet()
    net.num_temporal = 4
    clock = [0.0]
    FakeFrontEnd.instances.clear()
    enh = Enhancer(EnhancerConfig.for_task('deblur', mode='centered5'), camera(), net=net,
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam), warn=lambda m: None,
                   clock=lambda: clock[0])
    for i in range(3):
        feed(enh, i)
    clock[0] = 10.0       # frame 1 waited long for t+2 (frame 3), which never comes
    done = enh.poll(timeout_s=1.0)
    assert done[0].stamp_ns == T0 + PERIOD
    assert done[0].neighbour_stamps == (T0, T0 + 2 * PERIOD)
    assert enh.counters['missing_neighbour_frames'] >= 1


def test_without_ego_motion_out_to_t_plus_2_a_frame_keeps_t_minus_1_and_t_plus_1():
    class NearOnly(FakeFrontEnd):     # no ego-motion beyond one frame from t (odometry behind)
        def process(self, stamp_t, image_t, neighbours, *, sample_maps=()):
            if any(abs(stamp - stamp_t) > 1.5 * PERIOD for stamp, _ in neighbours):
                self.calls.append((stamp_t, tuple(stamp for stamp, _ in neighbours)))
                raise EgoMotionError('no velocity at t+2 yet')
            return super().process(stamp_t, image_t, neighbours, sample_maps=sample_maps)

    net = RecordingNet()
    net.num_temporal = 4
    FakeFrontEnd.instances.clear()
    enh = Enhancer(EnhancerConfig.for_task('deblur', mode='centered5'), camera(), net=net,
                   front_end_factory=lambda c, cam: NearOnly(c, cam), warn=lambda m: None)
    outs = []
    for i in range(5):
        outs += feed(enh, i)
    frame2 = [o for o in outs if o.stamp_ns == T0 + 2 * PERIOD][0]
    assert frame2.fallback == '' and frame2.neighbour_stamps == (T0 + PERIOD, T0 + 3 * PERIOD)
    # The far slots (t-2, t+2) hold frame t with a zero mask, as for a frame that is missing.
    assert float(net.last['mask'][0, 2].sum()) == 0 and float(net.last['mask'][0, 3].sum()) == 0
    assert float(net.last['mask'][0, 0].sum()) > 0
    assert enh.counters['far_frames_dropped'] == len(outs) and enh.counters['fallback_frames'] == 0


def test_the_lookahead_wait_covers_every_future_frame_of_the_mode():
    for mode, slots, frames in (('centered', 2, 1), ('centered5', 4, 2), ('causal', 2, 0)):
        net = RecordingNet()
        net.num_temporal = slots
        enh, _ = make(mode, net=net)
        for i in range(6):
            feed(enh, i)
        # 0.1 s frames, factor 2: 0.2 s a future frame (the floor for causal's none).
        assert enh.lookahead_wait_s(0.05, 2.0, 5.0) == pytest.approx(0.2 * max(frames, 1))


@pytest.mark.parametrize('mode, slots', [('centered5', 2), ('centered', 4), ('causal', 4)])
def test_a_network_with_other_slots_than_the_mode_is_a_clear_error(mode, slots):
    net = RecordingNet()
    net.num_temporal = slots
    with pytest.raises(ConfigError, match=f'mode {mode} feeds'):
        make(mode, net=net)


def test_weights_trained_in_another_mode_are_named_in_a_warning():
    from sparse_enhance.pipeline.enhancer import mode_mismatch
    meta = {'variant': 'ours_m', 'mode': 'centered'}
    message = mode_mismatch(meta, 'causal', 'deblur_ours_m.pt')
    assert 'trained in mode centered' in message and '(-1, 1)' in message
    assert '(-1, -2)' in message
    assert mode_mismatch(meta, 'centered', 'x') == ''
    assert mode_mismatch({'variant': 'single', 'mode': 'centered'}, 'causal', 'x') == ''
    assert mode_mismatch({'variant': 'ours_m'}, 'causal', 'x') == ''   # older weights


def test_a_stale_lidar_velocity_is_warned_once_and_the_frame_still_enhanced():
    enh, warnings = make('causal')
    for i in range(3):
        feed(enh, i)
    assert not any('LiDAR velocity' in w for w in warnings)
    FakeFrontEnd.instances[-1].velocity_age_ms = 800.0     # older than stale_after (0.5 s)
    outs = []
    for i in range(3, 6):
        outs += feed(enh, i)
    stale = [w for w in warnings if 'LiDAR velocity is 0.80 s older' in w]
    assert len(stale) == 1 and 'lidar_velocity_age_ms' in stale[0]    # throttled
    assert outs and all(o.fallback == '' for o in outs)


def test_a_depth_network_gets_the_sparse_depth_quantised():
    net = RecordingNet()
    net.inputs = 'depth'    # VEFusion's mode: the sparse depth is an input
    enh, _ = make('causal', net=net)
    for i in range(3):
        feed(enh, i)
    # float16(8 m / 80), as the training samples store it (nets/inputs.py).
    np.testing.assert_array_equal(net.last['depth'].numpy(), np.float32(np.float16(8.0 / 80.0)))


def test_net_inputs_follow_the_contract():
    net = RecordingNet()
    enh, _ = make('causal', net=net)
    for i in range(3):
        feed(enh, i)
    x = net.last
    assert x['current'].shape == (1, 3, H, W)
    assert x['warped'].shape == (1, 2, 3, H, W) and x['unwarped'].shape == (1, 2, 3, H, W)
    assert x['mask'].shape == (1, 2, 1, H, W) and x['confidence'].shape == (1, 2, 1, H, W)
    assert x['depth'].shape == (1, 1, H, W)
    np.testing.assert_allclose(x['current'].numpy(), 20 / 255, atol=1e-6)
    # Slot 0 holds t-1 (frame 1), slot 1 t-2 (frame 0), the order of the training samples.
    np.testing.assert_allclose(x['unwarped'][0, 0].numpy(), 10 / 255, atol=1e-6)
    np.testing.assert_allclose(x['unwarped'][0, 1].numpy(), 0.0, atol=1e-6)
    # Constant images: the warp of a valid pixel reads the same value; invalid ones are 0.
    np.testing.assert_allclose(x['warped'][0, 0, :, :, 2:W - 1].numpy(), 10 / 255, atol=1e-6)
    assert x['mask'][0, :, 0, :, :2].sum() == 0
    # Quantised as the training samples are (nets/inputs.py): round(0.5 x 255) / 255, and
    # float16(8 m / 80).
    np.testing.assert_allclose(x['confidence'][0, 1, 0, :, 2:W - 1].numpy(), 128 / 255,
                               rtol=1e-6)
    # A depth-flow network does not read the sparse depth: it gets the zero image.
    np.testing.assert_array_equal(x['depth'].numpy(), 0.0)
    assert all(v.dtype == torch.float32 for v in x.values())


@pytest.mark.parametrize('drop, expected', [('imu', FALLBACK_NO_IMU),
                                            ('lidar', FALLBACK_NO_LIDAR)])
def test_missing_sensor_falls_back_single_frame_with_one_throttled_warning(drop, expected):
    net = RecordingNet()
    enh, warnings = make('causal', net=net)
    outs = []
    for i in range(5):
        outs += feed(enh, i, imu=drop != 'imu', lidar=drop != 'lidar')
    outs += enh.flush()
    assert len(outs) == 5
    assert all(o.fallback == expected for o in outs[1:])
    assert all(o.flow_coverage == 0.0 for o in outs)
    assert sum('single-frame' in w for w in warnings) == 1
    assert net.last['mask'].sum() == 0
    np.testing.assert_allclose(net.last['warped'][0, 0].numpy(), net.last['current'][0].numpy())


def test_missing_imu_waits_only_sensor_wait_past_the_frame():
    enh, _ = make('causal', sensor_wait=0.15)
    assert feed(enh, 0, imu=False) == []   # might still come
    assert feed(enh, 1, imu=False) == []   # 100 ms later: still within sensor_wait
    done = feed(enh, 2, imu=False)         # 200 ms > 150 ms: frame 0 goes
    assert [e.stamp_ns for e in done] == [T0]


def test_returns_to_full_path_when_imu_comes_back():
    enh, _ = make('causal')
    outs = []
    for i in range(3):
        outs += feed(enh, i, imu=False)
    for i in range(3, 7):
        outs += feed(enh, i)
    outs += enh.flush()
    assert [o.stamp_ns for o in outs] == [T0 + i * PERIOD for i in range(7)]
    assert outs[-1].fallback == '' and enh.fallback_state == ''


def test_egomotion_error_falls_back():
    enh, warnings = make('causal', fail=True)
    outs = [o for i in range(3) for o in feed(enh, i)]
    assert outs[-1].fallback == FALLBACK_EGOMOTION and 'IMU gap' in outs[-1].reason


def test_live_block_size_applies_next_frame_without_dropping():
    enh, _ = make('causal')
    outs = [o for i in range(3) for o in feed(enh, i)]
    front = FakeFrontEnd.instances[-1]
    assert front.config.block_size == 7
    enh.update(block_size=3, num_sweeps=2)
    assert enh.config.block_size == 7  # not before the next frame
    outs += feed(enh, 3)
    assert FakeFrontEnd.instances[-1] is front
    assert front.block_size == 3 and front.num_sweeps == 2
    assert enh.config.block_size == 3
    assert len(outs) == 4 and outs[-1].fallback == ''
    assert enh.counters['dropped'] == 0


def test_front_end_gets_the_buffered_history_then_live_data():
    enh, _ = make('causal')
    for i in range(3):
        feed(enh, i, frame=False)
    assert FakeFrontEnd.instances == []
    for i in (3, 4, 5):  # built at frame 4 (the first with a temporal frame), then fed live
        feed(enh, i)
    front = FakeFrontEnd.instances[-1]
    assert len(FakeFrontEnd.instances) == 1
    assert front.imu == [T0 + i * PERIOD for i in range(6)]
    assert front.sweeps == [T0 + i * PERIOD + 2 * MS for i in range(6)]
    assert front.camera.size == (W, H)


def test_a_rebuilt_front_end_gets_the_most_sweeps_a_centered_frame_merges():
    from sparse_enhance.config import MAX_SWEEPS
    enh, _ = make('centered', num_sweeps=MAX_SWEEPS)
    n = MAX_SWEEPS + 6
    for i in range(n):
        feed(enh, i, frame=False)
    for i in (n, n + 1):  # built at frame n, once its t+1 is there
        feed(enh, i)
    front = FakeFrontEnd.instances[-1]
    # Frame n merges MAX_SWEEPS sweeps and needs frame n+1's: all replayed (and one more).
    assert front.sweeps == [T0 + i * PERIOD + 2 * MS for i in range(n - MAX_SWEEPS, n + 2)]


@pytest.mark.parametrize('change, match', [({'block_size': 4}, 'odd integer in 1..15'),
                                           ({'block_size': 17}, 'odd'),
                                           ({'num_sweeps': 0}, '1..10'),
                                           ({'task': 'sr'}, 'while running')])
def test_invalid_live_change_is_rejected_without_effect(change, match):
    enh, _ = make('causal')
    with pytest.raises(ConfigError, match=match):
        enh.update(**change)
    assert enh.config.block_size == 7 and enh._pending_config is None


@pytest.mark.parametrize('mode', ['causal', 'centered'])
def test_backward_jump_resets_and_keeps_working(mode):
    enh, warnings = make(mode)
    outs = [o for i in range(4) for o in feed(enh, i)]
    # A looping bag starts over; the frame still waiting for its t+1 (centered) is enhanced
    # before the buffers are cleared, not lost.
    outs += [o for i in range(4) for o in feed(enh, i)]
    outs += enh.flush()
    assert enh.counters['resets'] >= 1
    assert sum('time sync reset' in w for w in warnings) == 1
    assert [o.stamp_ns for o in outs] == [T0 + i * PERIOD for i in range(4)] * 2
    full = [o for o in outs[4:] if o.neighbour_stamps and len(o.neighbour_stamps) == 2]
    assert full and all(o.fallback == '' for o in full)
    assert all(T0 <= s <= T0 + 3 * PERIOD for o in outs[4:] for s in o.neighbour_stamps)


def test_frames_waiting_beyond_max_pending_go_without_the_data():
    enh, _ = make('causal', sensor_wait=5.0)
    enh.max_pending = 2
    outs = []
    for i in range(5):
        outs += feed(enh, i, imu=False)  # IMU never comes and sensor_wait is long
    assert [o.stamp_ns for o in outs] == [T0 + i * PERIOD for i in range(3)]
    assert all(o.fallback in (FALLBACK_NO_IMU, FALLBACK_NO_FRAMES) for o in outs)
    assert enh.counters['dropped'] == 0
    assert [o.stamp_ns for o in enh.flush()] == [T0 + 3 * PERIOD, T0 + 4 * PERIOD]


def test_wall_clock_timeout_releases_a_stalled_centered_frame():
    clock = [0.0]
    config = EnhancerConfig.for_task('deblur', mode='centered')
    enh = Enhancer(config, camera(), net=RecordingNet(),
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam), clock=lambda: clock[0])
    feed(enh, 0)
    assert enh.poll(timeout_s=0.5) == []
    clock[0] = 0.6
    assert [o.stamp_ns for o in enh.poll(timeout_s=0.5)] == [T0]


def test_sr_input_size_scales_camera_and_output_k():
    cal = CameraModel(K=np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]]),
                      size=(1242, 375), T_cam_lidar=np.eye(4), T_cam_imu=np.eye(4))
    lr = cal.for_image_size((310, 93))
    np.testing.assert_allclose(lr.K[0, 0], 721.5 / 4)
    np.testing.assert_allclose(lr.K[0, 2], (609.6 + 0.5) / 4 - 0.5)
    with pytest.raises(ConfigError, match='integer downscale'):
        cal.for_image_size((300, 93))
    config = EnhancerConfig.for_task('sr', mode='causal')
    enh = Enhancer(config, cal, net=RecordingNet(upscale=4),
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam))
    enh.add_frame(T0, np.zeros((93, 310, 3), np.uint8))
    (out,) = enh.flush()
    assert out.image.shape == (372, 1240, 3)
    np.testing.assert_allclose(out.K, cal.K, atol=1e-9)


def test_untrained_real_net_returns_its_baseline():
    # feedback 0: the network's own output (the feedback would blend earlier frames in).
    config = EnhancerConfig.for_task('denoise', mode='causal', weights='', feedback=0.0)
    from sparse_enhance.nets import build_net
    # Built here, not loaded: the shipped weights are trained, the zero-init net is the baseline.
    enh = Enhancer(config, camera(), net=build_net('denoise').eval(),
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam))
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(3)]
    outs = []
    for i, f in enumerate(frames):
        enh.add_imu(T0 + i * PERIOD, np.zeros(3), np.zeros(3))
        enh.add_sweep(T0 + i * PERIOD, np.ones((3, 3)))
        enh.add_frame(T0 + i * PERIOD, f)
        outs += enh.poll()
    np.testing.assert_array_equal(outs[-1].image, frames[-1])


def test_config_for_task_defaults_and_validation():
    assert EnhancerConfig.for_task('sr').block_size == 3
    assert EnhancerConfig.for_task('denoise').block_size == 7
    assert EnhancerConfig.for_task('sr', block_size=5).block_size == 5
    with pytest.raises(ConfigError, match='task must be one of'):
        EnhancerConfig.for_task('inpaint')
    with pytest.raises(ConfigError, match='unknown enhancer option'):
        EnhancerConfig.for_task('sr', blocksize=3)
    with pytest.raises(ConfigError, match='integer'):
        dataclasses.replace(EnhancerConfig(), block_size=3.0).validate()


def test_cuda_request_falls_back_to_cpu(caplog):
    from sparse_enhance.pipeline.networks import select_device
    if torch.cuda.is_available():
        pytest.skip('CUDA is available here')
    assert select_device('cuda') == 'cpu'
    assert 'CUDA is not available' in caplog.text


def test_real_front_end_and_net_on_the_kitti_drive(kitti_drive_dir):
    from sparse_enhance.data import degrade
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(kitti_drive_dir)
    cal = drive.calib
    cam = CameraModel(K=cal.K, size=cal.image_size, T_cam_lidar=cal.T_cam2_velo,
                      T_cam_imu=cal.T_cam2_imu)
    enh = Enhancer(EnhancerConfig.for_task('sr', mode='centered'), cam)
    inputs, outs = {}, []
    for i in range(4):
        stamp = int(drive.camera_stamps_ns[i])
        inputs[stamp] = degrade.degrade(drive.image(i), 'sr')
        _feed_real_frame(enh, drive, i, inputs[stamp])
        outs += enh.poll()
    assert len(outs) == 3  # centered: the last frame waits for its t+1
    outs += enh.flush()
    assert [o.stamp_ns for o in outs] == sorted(inputs)
    middle = outs[1]
    assert middle.fallback == '' and len(middle.neighbour_stamps) == 2
    # The LiDAR covers roughly the lower two thirds of the image; b = 3 fills blocks.
    assert 0.3 < middle.flow_coverage < 0.9
    assert middle.image.shape == (372, 1240, 3)
    np.testing.assert_allclose(middle.K[0, 0], cal.K[0, 0], rtol=1e-12)
    if enh.weights_metadata.get('untrained'):
        # Zero-initialised residual: the output is the network's bicubic baseline.
        base = enh.net.baseline(torch.from_numpy(inputs[middle.stamp_ns]).permute(2, 0, 1)[None]
                                .float() / 255).clamp(0, 1)[0].permute(1, 2, 0).numpy() * 255
        np.testing.assert_allclose(middle.image, base, atol=1.0)


def test_load_camera_model_from_yaml_and_kitti(tmp_path, kitti_drive_dir):
    import yaml

    from sparse_enhance.data.kitti import load_calibration
    cal = load_calibration(kitti_drive_dir.parent)
    from_dir = load_camera_model(kitti_drive_dir.parent)
    np.testing.assert_array_equal(from_dir.T_cam_lidar, cal.T_cam2_velo)
    builtin = load_camera_model('kitti:2011_09_26')
    np.testing.assert_array_equal(builtin.K, from_dir.K)
    np.testing.assert_array_equal(builtin.T_cam_imu, from_dir.T_cam_imu)
    path = tmp_path / 'calib.yaml'
    path.write_text(yaml.safe_dump({'K': cal.K.tolist(), 'size': list(cal.image_size),
                                    'T_cam_lidar': cal.T_cam2_velo.tolist(),
                                    'T_cam_imu': cal.T_cam2_imu.tolist()}))
    from_yaml = load_camera_model(path)
    assert from_yaml.size == (1242, 375)
    np.testing.assert_allclose(from_yaml.K, cal.K, rtol=0, atol=0)
    np.testing.assert_allclose(from_yaml.T_cam_imu, cal.T_cam2_imu, rtol=0, atol=0)
    path.write_text(yaml.safe_dump({'K': [[1, 0], [0, 1]], 'size': [4, 3],
                                    'T_cam_lidar': np.eye(4).tolist(),
                                    'T_cam_imu': np.eye(4).tolist()}))
    with pytest.raises(ConfigError, match='K must be 3x3'):
        load_camera_model(path)
    path.write_text('size: [1, 2]\n')
    with pytest.raises(ConfigError, match='missing'):
        load_camera_model(path)
    with pytest.raises(ConfigError, match='not found'):
        load_camera_model(tmp_path / 'nope.yaml')


def test_flow_to_rgb_codes_direction_and_magnitude():
    from sparse_enhance.pipeline.visualize import flow_to_rgb
    flow = np.zeros((2, 3, 2), np.float32)
    flow[0, 1] = (2.0, 0.0)   # right: hue 0 (red)
    flow[1, 2] = (0.0, -1.0)  # up: hue 270 degrees
    rgb = flow_to_rgb(flow, max_px=2.0)
    assert rgb.dtype == np.uint8 and rgb.shape == (2, 3, 3)
    np.testing.assert_array_equal(rgb[0, 0], [0, 0, 0])
    np.testing.assert_array_equal(rgb[0, 1], [255, 0, 0])
    assert rgb[1, 2].max() < 255 and rgb[1, 2][2] > rgb[1, 2][1]


def test_warm_up_runs_the_net_at_the_expected_input_size():
    net = RecordingNet(upscale=4)
    cal = CameraModel(K=np.eye(3), size=(1242, 375), T_cam_lidar=np.eye(4),
                      T_cam_imu=np.eye(4))
    enh = Enhancer(EnhancerConfig.for_task('sr'), cal, net=net,
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam))
    assert enh.warm_up() >= 0.0
    assert net.last['current'].shape == (1, 3, 93, 310)
    assert net.last['warped'].shape == (1, 2, 3, 93, 310)


@pytest.mark.parametrize('fill, search', [('none', False), ('rotation', False),
                                          ('rotation', True)])
def test_depth_flow_fill_covers_the_image_above_the_lidar(kitti_drive_dir, fill, search):
    from sparse_enhance.data import degrade
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(kitti_drive_dir)
    cal = drive.calib
    cam = CameraModel(K=cal.K, size=cal.image_size, T_cam_lidar=cal.T_cam2_velo,
                      T_cam_imu=cal.T_cam2_imu)
    net = RecordingNet()
    enh = Enhancer(EnhancerConfig.for_task('denoise', mode='centered', fill_search=search),
                   cam, net=net)
    enh.fill = {'fill': fill, 'fill_confidence': 0.5}
    outs = []
    for i in range(3):
        _feed_real_frame(enh, drive, i, degrade.degrade(drive.image(i), 'denoise'))
        outs += enh.poll()
    middle = outs[1]
    assert middle.fallback == ''
    # The front-end's stages and the fill are timed (their sum within the whole frame).
    stages = ('egomotion', 'sweeps', 'projection_flow', 'remap', 'confidence')
    assert all(middle.timings_ms[k] > 0 for k in stages)
    assert sum(middle.timings_ms[k] for k in stages) <= middle.timings_ms['flow']
    assert (middle.timings_ms['fill'] > 0) == (fill != 'none')
    assert middle.timings_ms['fill'] <= middle.timings_ms['warp'] <= middle.timings_ms['total']
    mask = net.last['mask'][0, :, 0].numpy()
    confidence = net.last['confidence'][0, :, 0].numpy()
    top = mask[:, :60]   # rows above the LiDAR's field of view
    if fill == 'none':
        assert middle.flow_coverage < 0.8 and top.max() == 0
    else:
        # Filled pixels: a flow and a confidence of at most fill_confidence.
        assert middle.flow_coverage > 0.9 and top.mean() > 0.9
        assert confidence[:, :60][top > 0].max() <= 0.5 + 1e-6
    # The epipolar search (fill_search) took cells and refilled LiDAR pixels, on the real
    # drive's traffic; without it (or without a fill) it did not run.
    if search:
        assert 0.05 < enh.fill_state['searched'] < 1.0
        assert 0.0 < enh.fill_state['refilled'] < 1.0
    else:
        assert enh.fill_state == {}


def test_velocity_model_reaches_the_ego_motion():
    camera = load_camera_model('kitti:2011_09_26')
    assert default_front_end(EnhancerConfig.for_task('sr'), camera).integrator.velocity_model \
        == 'measured'
    kitti = EnhancerConfig.for_task('denoise', velocity_model='nonholonomic')
    assert default_front_end(kitti, camera).integrator.velocity_model == 'nonholonomic'
    with pytest.raises(ConfigError, match='velocity_model'):
        EnhancerConfig.for_task('sr', velocity_model='sideways')


def _feed_real_frame(enh, drive, i, image, *, velocity=True, orientation=True):
    """Feed frame i of a KITTI drive: its OXTS record as Imu + velocity, its sweep, the image."""
    from sparse_enhance.ros.bagio import oxts_body_velocity, oxts_to_imu_sample
    sample = oxts_to_imu_sample(drive.oxts(i), int(drive.oxts_stamps_ns[i]))
    enh.add_imu(sample.stamp_ns, sample.angular_velocity, sample.linear_acceleration,
                sample.orientation_xyzw if orientation else None)
    if velocity:
        enh.add_velocity(sample.stamp_ns, oxts_body_velocity(drive.oxts(i))[0])
    enh.add_sweep(int(drive.velodyne_stamps_ns[i]), drive.scan(i)[:, :3])
    enh.add_frame(int(drive.camera_stamps_ns[i]), image)


@pytest.mark.parametrize('egomotion', ['paper', 'velocity'])
def test_without_a_velocity_topic_lidar_odometry_gives_the_temporal_path(
        kitti_drive_dir, egomotion):
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(kitti_drive_dir)
    config = EnhancerConfig.for_task('denoise', mode='centered', egomotion=egomotion,
                                     velocity_model='nonholonomic')
    enh = Enhancer(config, load_camera_model('kitti:2011_09_26'), net=RecordingNet())
    outs = []
    for i in range(6):
        _feed_real_frame(enh, drive, i, drive.image(i), velocity=False, orientation=False)
        outs += enh.poll()
    outs += enh.flush()
    assert len(outs) == 6
    # Frame 0 has no t-1; from the third frame on the sweeps give the velocity.
    assert all(o.fallback == '' for o in outs[2:5]), [o.reason for o in outs]
    status = enh.egomotion_status()
    assert status['velocity_source'] == 'lidar' and status['odometry'] == 'ok'
    assert status['velocities'] >= 4


def test_with_lidar_velocity_a_frame_waits_for_the_sweep_of_its_t_plus_1(kitti_drive_dir):
    from sparse_enhance.ros.bagio import oxts_to_imu_sample
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(kitti_drive_dir)
    enh = Enhancer(EnhancerConfig.for_task('denoise', mode='centered'),
                   load_camera_model('kitti:2011_09_26'), net=RecordingNet())
    outs = []
    for i in range(5):
        # Each image comes before its own sweep (a camera faster on the wire than the LiDAR).
        sample = oxts_to_imu_sample(drive.oxts(i), int(drive.oxts_stamps_ns[i]))
        enh.add_imu(sample.stamp_ns, sample.angular_velocity, sample.linear_acceleration)
        enh.add_frame(int(drive.camera_stamps_ns[i]), drive.image(i))
        outs += enh.poll()
        enh.add_sweep(int(drive.velodyne_stamps_ns[i]), drive.scan(i)[:, :3])
        outs += enh.poll()
    # Frame 0 (no t-1) too: its ego-motion to t+1 needs the velocity of sweeps 0 and 1.
    assert [o.fallback for o in outs[:4]] == ['', '', '', ''], [o.reason for o in outs]


def test_a_velocity_topic_takes_over_from_lidar_odometry(kitti_drive_dir):
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(kitti_drive_dir)
    camera = load_camera_model('kitti:2011_09_26')
    auto = Enhancer(EnhancerConfig.for_task('denoise', mode='centered'), camera,
                    net=RecordingNet())
    lidar_only = Enhancer(EnhancerConfig.for_task('denoise', mode='centered',
                                                  velocity_source='lidar'), camera,
                          net=RecordingNet())
    for enh in (auto, lidar_only):
        for i in range(3):
            _feed_real_frame(enh, drive, i, drive.image(i), velocity=i >= 2)
            enh.poll()
    assert auto.egomotion_status()['velocity_source'] == 'topic'
    assert auto.egomotion_status()['velocities'] == 1         # LiDAR's were dropped
    assert lidar_only.egomotion_status()['velocity_source'] == 'lidar'
    assert lidar_only.egomotion_status()['ignored_velocities'] == 1


@pytest.mark.parametrize('task', ['sr', 'denoise'])
def test_jit_runtime_gives_the_eager_output(task):
    from sparse_enhance.nets import build_net
    from sparse_enhance.nets.runtime import TracedNet
    torch.manual_seed(0)
    slots = 4 if task == 'denoise' else 2     # centered5 for denoise: the 4-slot graph too
    net = build_net(task, 'ours_m', features=8, num_temporal=slots)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))      # not the identity of a fresh net
    camera = load_camera_model('kitti:2011_09_26')
    mode = 'centered5' if slots == 4 else 'centered'
    eager = Enhancer(EnhancerConfig.for_task(task, mode=mode), camera, net=net)
    jit = Enhancer(EnhancerConfig.for_task(task, mode=mode, runtime='jit'), camera, net=net)
    assert isinstance(jit._run_net, TracedNet) and jit._run_net.inputs == net.inputs
    size = (64, 24)
    assert jit.warm_up(size) > 0.0 and eager.warm_up(size) > 0.0
    h, w = size[1], size[0]
    inputs = {'warped': torch.rand(1, slots, 3, h, w), 'unwarped': torch.rand(1, slots, 3, h, w),
              'mask': torch.ones(1, slots, 1, h, w),
              'confidence': torch.rand(1, slots, 1, h, w), 'depth': torch.rand(1, 1, h, w)}
    current = torch.rand(1, 3, h, w)
    with torch.inference_mode():
        expected = eager._run_net(current, **inputs)
        traced = jit._run_net(current, **inputs)
    np.testing.assert_allclose(traced.numpy(), expected.numpy(), atol=1e-5, rtol=0)
    assert len(jit._run_net._traces) == 1        # traced once, at warm-up


def test_openvino_runtime_gives_the_eager_output_of_both_networks():
    from sparse_enhance.nets.inputs import quantize_inputs
    from sparse_enhance.nets.runtime import OpenVINONet, run_image
    enh = Enhancer(EnhancerConfig.for_task('deblur', runtime='openvino'), camera((32, 24)))
    assert isinstance(enh._run_net, OpenVINONet) and isinstance(enh._run_fallback, OpenVINONet)
    enh.warm_up((32, 24))
    rng = np.random.default_rng(0)
    for run, net in [(enh._run_net, enh.net), (enh._run_fallback, enh.fallback_net)]:
        assert len(run._quantized) == 1               # compiled at warm-up, the node's path
        t = net.num_temporal
        mask = rng.random((t, 24, 32)) > 0.2
        inputs = quantize_inputs(rng.integers(0, 256, (24, 32, 3), np.uint8),
                                 rng.integers(0, 256, (t, 24, 32, 3), np.uint8),
                                 rng.integers(0, 256, (t, 24, 32, 3), np.uint8), mask,
                                 rng.random((t, 24, 32)) * mask, None)
        diff = np.abs(run_image(run, inputs).astype(int) - run_image(net, inputs))
        assert diff.max() <= 1 and diff.mean() < 0.01
        assert len(run._quantized) == 1


class ConstantNet(RecordingNet):
    """A single-frame stand-in that returns a constant image (tells which network ran)."""

    inputs = 'none'

    def forward(self, current, **kwargs):
        self.last = {'current': current, **kwargs}
        return torch.full_like(current, 0.5)


def test_fallback_frames_run_the_single_frame_network():
    task, single = RecordingNet(), ConstantNet()
    FakeFrontEnd.instances.clear()
    enh = Enhancer(EnhancerConfig.for_task('deblur'), camera(), net=task, fallback_net=single,
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam), warn=lambda m: None)
    assert (enh.network_name, enh.fallback_network_name) == ('RecordingNet', 'ConstantNet')
    outs = feed(enh, 0) + feed(enh, 1) + feed(enh, 2) + feed(enh, 3, lidar=False)
    outs += feed(enh, 4, lidar=False) + enh.flush()
    by_stamp = {(o.stamp_ns - T0) // PERIOD: o for o in outs}
    # Frame 0 has t+1 and the data: the task network, which returns frame t itself.
    assert by_stamp[1].fallback == '' and by_stamp[1].network == 'RecordingNet'
    np.testing.assert_array_equal(by_stamp[1].image, image(1))
    # Frames 3 and 4 lack LiDAR: the single-frame network ran (constant 0.5 -> 128).
    for i in (3, 4):
        assert by_stamp[i].fallback == 'no_lidar' and by_stamp[i].network == 'ConstantNet'
        assert (by_stamp[i].image == 128).all()
    assert enh.counters['fallback_frames'] == 2


def test_without_a_fallback_network_the_task_network_runs_frame_t_everywhere():
    enh, _ = make()
    assert enh.fallback_net is None and enh.fallback_network_name == 'RecordingNet'
    (out,) = feed(enh, 0, imu=False) + enh.flush()
    assert out.fallback == 'no_temporal_frames' and out.network == 'RecordingNet'
    np.testing.assert_array_equal(enh.net.last['warped'][0, 0].numpy(),
                                  enh.net.last['current'][0].numpy())


def test_shipped_weights_bring_the_shipped_single_frame_network():
    from sparse_enhance.nets.weights import load_weights, weights_path
    enh = Enhancer(EnhancerConfig.for_task('denoise', mode='causal'), camera((32, 24)),
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam), warn=lambda m: None)
    assert enh.network_name == 'denoise_ours_m.pt'
    assert enh.fallback_network_name == 'denoise_single.pt'
    assert enh.fallback_net.inputs == 'none'
    frame = np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    enh.add_frame(T0, frame)
    (out,) = enh.flush()
    assert out.fallback == 'no_temporal_frames' and out.network == 'denoise_single.pt'
    # The known answer: the single-frame weights run directly on frame t.
    single, _ = load_weights(weights_path('denoise', 'single'), 'denoise', 'single')
    with torch.inference_mode():
        cur = torch.from_numpy(frame).permute(2, 0, 1)[None].float() / 255.0
        ref = single(cur, warped=cur[:, None].repeat(1, 2, 1, 1, 1),
                     unwarped=cur[:, None].repeat(1, 2, 1, 1, 1),
                     mask=torch.zeros(1, 2, 1, 24, 32), confidence=torch.zeros(1, 2, 1, 24, 32),
                     depth=torch.zeros(1, 1, 24, 32))
    expected = (ref[0].clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).permute(1, 2, 0).numpy()
    np.testing.assert_array_equal(out.image, expected)


def test_the_shipped_weights_follow_the_mode():
    from sparse_enhance.pipeline.networks import shipped_weights
    assert shipped_weights('denoise').name == 'denoise_ours_m.pt'
    assert shipped_weights('denoise', 'centered').name == 'denoise_ours_m.pt'
    assert shipped_weights('denoise', 'causal').name == 'denoise_ours_m.pt'
    assert shipped_weights('denoise', 'centered5').name == 'denoise_ours_m_t4.pt'
    assert shipped_weights('sr', 'centered5').name == 'sr_ours_m.pt'   # none with 4 slots
    for task in ('sr', 'deblur', 'denoise'):
        enh = Enhancer(EnhancerConfig.for_task(task), camera((32, 24)),
                       front_end_factory=lambda c, cam: FakeFrontEnd(c, cam), warn=lambda m: None)
        assert enh.network_name == f'{task}_ours_m.pt' and enh.num_temporal == 2
        assert enh.weights_metadata['mode'] == enh.config.mode == 'centered'
    five = Enhancer(EnhancerConfig.for_task('denoise', mode='centered5'), camera((32, 24)),
                    front_end_factory=lambda c, cam: FakeFrontEnd(c, cam), warn=lambda m: None)
    assert five.network_name == 'denoise_ours_m_t4.pt' and five.num_temporal == 4
    assert five.weights_metadata['mode'] == 'centered5'
    assert five.fallback_network_name == 'denoise_single.pt'
    # No 4-frame SR weights ship: a clear error, not a silent mismatch.
    with pytest.raises(ConfigError, match='mode centered5 feeds 4 temporal frames but '
                                          'sr_ours_m.pt takes 2'):
        Enhancer(EnhancerConfig.for_task('sr', mode='centered5'), camera((32, 24)))


def test_user_weights_keep_their_own_fallback_unless_fallback_weights_is_set(tmp_path):
    from sparse_enhance.errors import WeightsError
    from sparse_enhance.nets.weights import weights_path
    user = str(weights_path('deblur', 'ours_m'))
    own = Enhancer(EnhancerConfig.for_task('deblur', weights=user), camera())
    assert own.fallback_net is None and own.fallback_network_name == 'deblur_ours_m.pt'
    single = str(weights_path('deblur', 'single'))
    both = Enhancer(EnhancerConfig.for_task('deblur', weights=user, fallback_weights=single),
                    camera())
    assert both.fallback_network_name == 'deblur_single.pt'
    with pytest.raises(WeightsError, match='fallback weights file .* not found'):
        Enhancer(EnhancerConfig.for_task('deblur', fallback_weights=str(tmp_path / 'x.pt')),
                 camera())
    with pytest.raises(WeightsError, match='task'):
        Enhancer(EnhancerConfig.for_task('deblur', fallback_weights=str(
            weights_path('denoise', 'single'))), camera())


def test_jit_runtime_traces_the_fallback_network_at_warm_up():
    from sparse_enhance.nets.runtime import TracedNet
    enh = Enhancer(EnhancerConfig.for_task('denoise', runtime='jit'), camera((32, 24)))
    assert isinstance(enh._run_fallback, TracedNet)
    enh.warm_up((32, 24))
    assert len(enh._run_net._traces) == 1 and len(enh._run_fallback._traces) == 1


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _live_stream(enh, clock, interval_s, n, wait, poll_step_s=0.05):
    """Feed frames (with IMU and LiDAR) stamped and arriving every interval_s.

    The enhancer is polled every poll_step_s, as the node's worker does, with the wait
    ``wait()``.
    """
    outs, start = [], clock.t
    for i in range(n):
        stamp = T0 + round(i * interval_s * 1e9)
        clock.t = start + i * interval_s
        enh.add_imu(stamp, np.zeros(3), np.array([0, 0, 9.81]))
        enh.add_sweep(stamp, np.ones((4, 3)))
        enh.add_frame(stamp, image(i), meta=i)
        end = clock.t + interval_s if i + 1 < n else clock.t + 10.0
        while clock.t < end - 1e-9:
            outs += [(o, clock.t) for o in enh.poll(timeout_s=wait())]
            clock.t = round(clock.t + poll_step_s, 6)
    return outs


def _streaming_enhancer(clock, warnings):
    return Enhancer(EnhancerConfig.for_task('deblur', sensor_wait=5.0), camera(),
                    net=RecordingNet(), front_end_factory=lambda c, cam: FakeFrontEnd(c, cam),
                    warn=warnings.append, clock=clock)


def test_a_slow_camera_keeps_its_t_plus_one_with_the_derived_wait():
    clock, warnings = Clock(), []
    enh = _streaming_enhancer(clock, warnings)
    outs = _live_stream(enh, clock, 0.6, 5, lambda: enh.lookahead_wait_s(0.5, 2.0, 5.0))
    assert [o.meta for o, _ in outs] == [0, 1, 2, 3, 4]
    assert enh.frame_interval_s == pytest.approx(0.6)
    # Every frame but the last has its t+1 (frame 0 has no t-1 but has frame 1).
    for o, _ in outs[:-1]:
        assert T0 + round((o.meta + 1) * 0.6e9) in o.neighbour_stamps
    # The stream then stalls: the last frame goes after 2 x 0.6 s, without its t+1.
    last, released = outs[-1]
    assert last.neighbour_stamps == (T0 + round(3 * 0.6e9),)
    # Released at the first poll (every 0.05 s) once 1.2 s have passed.
    assert 1.2 - 1e-6 <= released - (100.0 + 4 * 0.6) <= 1.25 + 1e-6
    assert enh.counters['missing_neighbour_frames'] == 2   # frame 0 (no t-1) and the last
    assert sum('without its t+1' in w for w in warnings) == 1
    assert 'missing_neighbour_frames' in next(w for w in warnings if 't+1' in w)


def test_a_fixed_half_second_wait_loses_t_plus_one_on_every_frame_of_a_slow_camera():
    clock, warnings = Clock(), []
    enh = _streaming_enhancer(clock, warnings)
    outs = _live_stream(enh, clock, 0.6, 5, lambda: enh.lookahead_wait_s(0.5, 0.0, 5.0))
    assert [o.meta for o, _ in outs] == [0, 1, 2, 3, 4]
    assert all(all(s < o.stamp_ns for s in o.neighbour_stamps) for o, _ in outs)
    assert enh.counters['missing_neighbour_frames'] == 5


def test_a_stalled_fast_stream_falls_through_after_the_floor():
    clock, warnings = Clock(), []
    enh = _streaming_enhancer(clock, warnings)
    outs = _live_stream(enh, clock, 0.1, 6, lambda: enh.lookahead_wait_s(0.5, 2.0, 5.0),
                        poll_step_s=0.01)
    assert [o.meta for o, _ in outs] == list(range(6))
    last, released = outs[-1]
    # 2 x 0.1 s is below the 0.5 s floor: the last frame waits exactly the floor.
    assert 0.5 - 1e-6 <= released - (100.0 + 5 * 0.1) <= 0.51 + 1e-6
    assert enh.counters['missing_neighbour_frames'] == 2


class SlowNet(RecordingNet):
    """Advances the fake clock by ``seconds`` per frame: an enhancer slower than the camera."""

    def __init__(self, clock, seconds):
        super().__init__()
        self.clock, self.seconds = clock, seconds

    def forward(self, current, **kwargs):
        self.clock.t += self.seconds
        return super().forward(current, **kwargs)


def test_a_backlogged_enhancer_keeps_t_plus_one():
    # 10 Hz frames queue up behind a 0.35 s enhancement (the node's inbox); each is fed when
    # the worker gets to it, so t+1 comes 0.35 s after t: past the 0.3 s wait (the floor; the
    # stamps give 2 x 0.1 s) of the first frames. The time spent enhancing frame t-1 is no
    # waiting for t+1; later the wait follows the arrival interval (0.35 s) too.
    clock, warnings = Clock(), []
    enh = Enhancer(EnhancerConfig.for_task('deblur', sensor_wait=5.0), camera(),
                   net=SlowNet(clock, 0.35), warn=warnings.append, clock=clock,
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam))
    start, n, outs = clock.t, 8, []
    for i in range(n):
        stamp = T0 + i * PERIOD
        clock.t = max(clock.t, start + i * 0.1)   # fed once the worker is free
        enh.add_imu(stamp, np.zeros(3), np.array([0, 0, 9.81]))
        enh.add_sweep(stamp, np.ones((4, 3)))
        enh.add_frame(stamp, image(i), meta=i)
        outs += enh.poll(timeout_s=enh.lookahead_wait_s(0.3, 2.0, 5.0))
    assert enh.frame_interval_s == pytest.approx(0.35)
    assert [o.meta for o in outs] == list(range(n - 1))
    assert all(T0 + (o.meta + 1) * PERIOD in o.neighbour_stamps for o in outs)
    assert enh.counters['missing_neighbour_frames'] == 1   # frame 0: no t-1


@pytest.mark.parametrize('task', ['sr', 'denoise'])
def test_warm_up_runs_a_throwaway_front_end_on_a_scene_it_sees(task):
    # The front-end's kernels load on first use: warm_up pays that on a synthetic scene, with
    # a front-end of its own, so the stream's front-end starts empty.
    built, flows = [], []

    def factory(config, cam):
        front = default_front_end(config, cam)
        process = front.process

        def spy(*args, **kwargs):
            out = process(*args, **kwargs)
            flows.append(out)
            return out
        front.process = spy
        built.append(front)
        return front

    cam = load_camera_model('kitti:2011_09_26')
    enh = Enhancer(EnhancerConfig.for_task(task), cam, front_end_factory=factory)
    assert enh.warm_up() > 0
    assert len(built) == 1 and len(flows) == 1 and enh._front is None
    results = flows[0].results
    assert len(results) == 2 and all(0.05 < r.valid.mean() < 0.95 for r in results)


def test_warm_up_runs_the_fill_its_search_and_the_feedback_once(monkeypatch):
    # Their kernels load on first use too: a denoise warm-up runs each once.
    import sparse_enhance.core.epipolar as epipolar
    import sparse_enhance.core.feedback as feedback
    import sparse_enhance.core.fill as fill
    calls = []
    for module, name in ((epipolar, 'search_fill'), (fill, 'densify'),
                         (feedback, 'temporal_feedback')):
        original = getattr(module, name)
        monkeypatch.setattr(module, name, lambda *a, _f=original, _n=name, **k:
                            calls.append(_n) or _f(*a, **k))
    cam = load_camera_model('kitti:2011_09_26')
    enh = Enhancer(EnhancerConfig.for_task('denoise'), cam, net=RecordingNet())
    enh.fill = {'fill': 'rotation', 'fill_confidence': 0.5}
    enh.warm_up()
    assert calls == ['search_fill', 'densify', 'temporal_feedback']
    calls.clear()
    off = Enhancer(EnhancerConfig.for_task('deblur'), cam, net=RecordingNet())
    off.warm_up()      # no fill, no feedback
    assert calls == []


def test_the_network_thread_gives_the_frames_of_the_callers_thread(kitti_drive_dir):
    # network_thread=True: poll() prepares a due frame and hands its network over, returning
    # it from a later poll (or flush); the same frames, in the same order.
    import threading
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(kitti_drive_dir)
    config = EnhancerConfig.for_task('denoise', mode='centered', velocity_model='nonholonomic')

    class WarpedMean(RecordingNet):
        def forward(self, current, **kwargs):     # the output shows the flows and the mask
            return (kwargs['warped'].mean(dim=1) + kwargs['mask'].mean(dim=1)) / 2

    def run(network_thread):
        done = threading.Event()
        enh = Enhancer(config, load_camera_model('kitti:2011_09_26'), net=WarpedMean(),
                       network_thread=network_thread, on_network_done=done.set)
        outs, late = [], 0
        for i in range(6):
            _feed_real_frame(enh, drive, i, drive.image(i))
            got = enh.poll()
            late += enh.frames_in_network
            outs += got
        outs += enh.flush()
        assert enh.frames_in_network == 0
        enh.close()
        return outs, late, done.is_set(), enh.counters['frames_out']

    (direct, late_direct, _, count), (threaded, late, called, count_threaded) = \
        run(False), run(True)
    assert late_direct == 0 and late > 0 and called      # frames were in the network thread
    assert [o.stamp_ns for o in threaded] == [o.stamp_ns for o in direct]
    assert len(direct) == 6 and count == count_threaded == 6
    for a, b in zip(threaded, direct):
        assert a.fallback == b.fallback
        np.testing.assert_array_equal(a.image, b.image)
        assert {'net', 'total', 'quantize', 'flow'} <= set(a.timings_ms)


def test_weights_trained_with_another_refinement_are_warned_about():
    from sparse_enhance.pipeline.enhancer import refine_mismatch
    assert refine_mismatch({'variant': 'ours_m'}, 'none', 'x.pt') == ''
    assert refine_mismatch({'variant': 'ours_m', 'refine': 'rotation'}, 'rotation', 'x.pt') == ''
    message = refine_mismatch({'variant': 'ours_m', 'refine': 'rotation'}, 'none', 'x.pt')
    assert 'x.pt' in message and 'refine:=rotation' in message
    assert 'refine:=none' in refine_mismatch({'variant': 'ours_s'}, 'rotation', 'y.pt')
    # Single-frame and image-flow weights read no depth flow.
    assert refine_mismatch({'variant': 'single'}, 'rotation', 'z.pt') == ''
    assert refine_mismatch({}, 'rotation', 'z.pt') == ''


_PATTERN = np.clip(np.random.default_rng(7).normal(100, 25, (H, W + 8, 3)), 0, 255)


def _noisy(i):
    # A noise-like texture (the feedback's noise estimate reads it as strong noise: the whole
    # gain) moving 1 px left a frame, as the fake's flow (dx = 1) says, and a few levels
    # brighter or darker each frame, so that the warped previous output agrees with frame t.
    return np.clip(_PATTERN[:, i:i + W] + 3 * (i % 3), 0, 255).astype(np.uint8)


@pytest.mark.parametrize('network_thread', [False, True])
def test_feedback_blends_the_previous_output_warped_with_the_t_minus_1_flow(network_thread):
    # The identity net returns frame t; each output is then frame t with the previous
    # *output* (recursion) warped by the t-1 slot's map (the fake's dx = 1) blended in where
    # that slot has a flow: exactly core.feedback on the slot's map and mask.
    from sparse_enhance.core.feedback import temporal_feedback
    FakeFrontEnd.instances.clear()
    config = EnhancerConfig.for_task('deblur', feedback=0.6, feedback_clamp=4)
    enh = Enhancer(config, camera(), net=RecordingNet(),
                   front_end_factory=lambda c, cam: FakeFrontEnd(c, cam),
                   network_thread=network_thread)
    outs = []
    for i in range(6):
        stamp = T0 + i * PERIOD
        enh.add_imu(stamp, np.zeros(3), np.array([0, 0, 9.81]))
        enh.add_sweep(stamp + 2 * MS, np.ones((4, 3)))
        enh.add_frame(stamp, _noisy(i))
        outs += enh.poll()
    outs += enh.flush()
    assert [o.stamp_ns for o in outs] == [T0 + i * PERIOD for i in range(6)]
    x, y = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    sample = np.dstack([x + 1.0, y]).astype(np.float32)
    valid = np.ones((H, W), bool)
    valid[:, :2] = False
    valid[:, -1] = False        # dx = 1 leaves frame k there
    expected = _noisy(0)
    np.testing.assert_array_equal(outs[0].image, expected)   # no t-1: no feedback
    for i in range(1, 6):
        expected = temporal_feedback(_noisy(i), expected, sample, valid, 0.6, 4)
        np.testing.assert_array_equal(outs[i].image, expected)
        assert 'feedback' in outs[i].timings_ms
    assert (outs[3].image != _noisy(3)).any()
    assert enh.counters['feedback_frames'] == 5
    # Only the t-1 frame's sampling map was asked for: none for frame 0 (its one temporal
    # frame is t+1), the first of (t-1, t+1) after it.
    assert FakeFrontEnd.instances[-1].sample_maps == [()] + [(0,)] * 5
    enh.close()


def test_feedback_needs_the_output_of_the_frame_just_before():
    # A frame after a single-frame fallback gets the fallback's output; after a reset (the
    # bag starts over) the first frame has no previous output of its t-1, so none.
    enh, _ = make('causal', feedback=0.6)

    def feed_noisy(i):
        stamp = T0 + i * PERIOD
        enh.add_imu(stamp, np.zeros(3), np.array([0, 0, 9.81]))
        enh.add_sweep(stamp + 2 * MS, np.ones((4, 3)))
        enh.add_frame(stamp, _noisy(i))
        return enh.poll()

    outs = [o for i in range(3) for o in feed_noisy(i)]
    FakeFrontEnd.instances[-1].fail = True          # no ego-motion: frame 3 falls back
    outs += feed_noisy(3)
    FakeFrontEnd.instances[-1].fail = False
    outs += [o for i in range(4, 6) for o in feed_noisy(i)]
    outs += enh.flush()
    by_stamp = {o.stamp_ns: o for o in outs}
    assert by_stamp[T0 + 3 * PERIOD].fallback == FALLBACK_EGOMOTION
    assert 'feedback' not in by_stamp[T0].timings_ms
    assert 'feedback' in by_stamp[T0 + 2 * PERIOD].timings_ms
    assert 'feedback' not in by_stamp[T0 + 3 * PERIOD].timings_ms
    assert 'feedback' in by_stamp[T0 + 4 * PERIOD].timings_ms
    count = enh.counters['feedback_frames']
    assert enh.feedback_state['gain'] == 0.6    # a noisy input: the whole gain
    outs = [o for i in range(2) for o in feed_noisy(i)] + enh.flush()
    assert enh.counters['resets'] >= 1
    assert 'feedback' not in outs[0].timings_ms
    assert enh.counters['feedback_frames'] == count + sum('feedback' in o.timings_ms
                                                          for o in outs)


def test_feedback_is_off_on_a_clean_input():
    # Flat frames read as no noise: the gain ramps to 0 and the outputs are the net's own.
    enh, _ = make('causal', feedback=0.6)
    outs = [o for i in range(4) for o in feed(enh, i)] + enh.flush()
    assert [np.array_equal(o.image, image(i)) for i, o in enumerate(outs)] == [True] * 4
    assert enh.counters['feedback_frames'] == 0 and enh.feedback_state['gain'] == 0.0
    assert 'feedback' in outs[2].timings_ms      # estimated, not blended


def test_feedback_is_on_for_denoising_only_and_not_for_sr():
    assert EnhancerConfig.for_task('denoise').feedback == 0.75
    assert EnhancerConfig.for_task('deblur').feedback == 0.0
    assert EnhancerConfig.for_task('sr').feedback == 0.0
    with pytest.raises(ConfigError, match='feedback'):
        EnhancerConfig.for_task('sr', feedback=0.5)
    with pytest.raises(ConfigError, match='feedback'):
        EnhancerConfig.for_task('denoise', feedback=0.99)


def test_dis_flow_weights_run_on_the_dis_front_end_as_they_were_trained():
    # The shipped DIS-flow weights: the Enhancer's flows are DIS between the images (the
    # variant's training samples: backward warps, 0 where the flow leaves frame k, confidence
    # = mask), not depth warps.
    import cv2
    from sparse_enhance.data.training import dis_flow
    from sparse_enhance.pipeline.dis_front_end import DisFrontEnd
    from sparse_enhance.nets.weights import weights_path
    config = EnhancerConfig.for_task('denoise', weights=str(weights_path('denoise', 'dis')),
                                     feedback=0.0)
    enh = Enhancer(config, camera((64, 48)))
    assert enh.weights_metadata['variant'] == 'dis'
    assert isinstance(enh._front_end(), DisFrontEnd)
    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.integers(0, 256, (48, 80, 3), dtype=np.uint8), (0, 0), 2.0)
    frames = [np.ascontiguousarray(base[:, 8 - i:72 - i]) for i in range(3)]  # 1 px a frame
    flows = DisFrontEnd(config, None).process(T0 + PERIOD, frames[1],
                                              [(T0, frames[0]), (T0 + 2 * PERIOD, frames[2])])
    for result, image_k in zip(flows.results, (frames[0], frames[2])):
        flow, valid = dis_flow(frames[1], image_k)
        np.testing.assert_array_equal(result.flow, flow)
        warped, mask = backward_warp(image_k, flow, valid)
        np.testing.assert_array_equal(result.warped, warped)
        np.testing.assert_array_equal(result.confidence, mask.astype(np.float32))
    # The shift is found: frame t-1 is frame t moved 1 px right, so p is seen at p - 1 there.
    assert abs(np.median(flows.results[0].flow[8:-8, 8:-8, 0]) + 1.0) < 0.2
    outs = []
    for i, image in enumerate(frames):
        feed_stamp = T0 + i * PERIOD
        enh.add_imu(feed_stamp, np.zeros(3), np.array([0, 0, 9.81]))
        enh.add_sweep(feed_stamp + 2 * MS, np.ones((4, 3)))
        enh.add_frame(feed_stamp, image)
        outs += enh.poll()
    outs += enh.flush()
    assert [o.fallback for o in outs] == ['', '', '']
