"""Fuzz cases of malformed input, at the level where each one is handled (no DDS here).

A valid 10 Hz stream (frames, a LiDAR sweep per frame, 100 Hz IMU, 10 Hz velocity) runs
through the real Enhancer and flow front-end on a small camera; one bad message is mixed in
per case. Every case must leave every valid frame enhanced, raise nothing and warn through the
throttled warning callback. The node over DDS: test_fuzz_e2e.py.
"""

import array

from geometry_msgs.msg import TwistStamped
import numpy as np
import pytest
from sensor_msgs.msg import Image, Imu
from sparse_enhance.core.flow import sweep_confidence
from sparse_enhance.errors import ConfigError, MessageError
from sparse_enhance.pipeline.calibration import CameraModel
from sparse_enhance.pipeline.enhancer import Enhancer, MAX_SWEEP_POINTS
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig
from sparse_enhance.ros import msgconv
import torch

MS = 1_000_000
PERIOD = 100 * MS
T0 = 1_317_000_000 * 1_000_000_000
SIZE = (124, 38)


class IdentityNet(torch.nn.Module):
    """Returns frame t (the bugs here live before the network)."""

    inputs = 'flow'
    num_temporal = 2

    def forward(self, current, **kwargs):
        return current


def small_camera(size=SIZE):
    """Return a camera looking along +z; LiDAR and IMU frames are the camera frame."""
    K = np.array([[60.0, 0, size[0] / 2], [0, 60.0, size[1] / 2], [0, 0, 1]])
    return CameraModel(K=K, size=size, T_cam_lidar=np.eye(4), T_cam_imu=np.eye(4))


def sweep(rng, n=3000):
    return rng.uniform([-8, -2, 4], [8, 2, 30], (n, 3)).astype(np.float32)


def valid_stream(n, rng, size=SIZE, t0=T0):
    """(kind, stamp_ns, payload) of n frames in arrival order; payload of a frame: its image."""
    events = []
    for i in range(n):
        stamp = t0 + i * PERIOD
        for j in range(10):
            events.append(('imu', stamp + j * 10 * MS, None))
        events.append(('velocity', stamp, None))
        events.append(('points', stamp + 2 * MS, sweep(rng)))
        events.append(('frame', stamp, rng.integers(0, 255, (size[1], size[0], 3), np.uint8)))
    return events


def run(events, mode='centered', **config):
    """Feed events into a real Enhancer; return (output stamps, warnings, enhancer)."""
    warnings = []
    enh = Enhancer(EnhancerConfig.for_task('denoise', mode=mode, **config), small_camera(),
                   net=IdentityNet(), warn=warnings.append)
    outs = []
    for kind, stamp, payload in events:
        if kind == 'imu':
            gyro = np.zeros(3) if payload is None else payload
            enh.add_imu(stamp, gyro, np.array([0.0, -9.81, 0.0]))
        elif kind == 'velocity':
            enh.add_velocity(stamp, np.zeros(3) if payload is None else payload)
        elif kind == 'points':
            enh.add_sweep(stamp, payload)
        else:
            enh.add_frame(stamp, payload)
        outs += enh.poll()
    outs += enh.flush()
    return [o.stamp_ns for o in outs], warnings, enh, outs


def frame_stamps(events):
    return [s for k, s, _ in events if k == 'frame']


def insert_after(events, kind, index, event):
    """Insert event after the index-th event of a kind."""
    at = [i for i, e in enumerate(events) if e[0] == kind][index]
    return events[:at + 1] + [event] + events[at + 1:]


# --------------------------------------------------------------------------- stamps

@pytest.mark.parametrize('stray_ns', [0, T0 + 3 * PERIOD - 20 * MS, T0 + 2 * PERIOD])
def test_one_imu_sample_stamped_back_costs_only_that_sample(stray_ns):
    rng = np.random.default_rng(0)
    events = valid_stream(10, rng)
    events = insert_after(events, 'imu', 35, ('imu', stray_ns, None))
    stamps, warnings, enh, outs = run(events)
    assert stamps == frame_stamps(events)
    assert enh.counters['resets'] == 0 and enh.counters['dropped'] == 0
    if stray_ns == 0:
        assert enh.sync.strays == 1 and any('stray' in w for w in warnings)
    # Every frame with both temporal frames is on the full multi-frame path.
    assert all(o.fallback == '' for o in outs[1:-1])


def test_imu_samples_out_of_order_within_the_window_are_reordered():
    rng = np.random.default_rng(1)
    events = valid_stream(8, rng)
    i = [n for n, e in enumerate(events) if e[0] == 'imu'][33]
    events[i], events[i + 2] = events[i + 2], events[i]  # two samples 10 and 20 ms late
    stamps, warnings, enh, _ = run(events)
    assert stamps == frame_stamps(events)
    assert enh.counters['resets'] == 0 and enh.sync.reordered == 2 and enh.sync.strays == 0
    assert not warnings


@pytest.mark.parametrize('back_ns', [PERIOD * 10, T0])
def test_one_frame_stamped_back_costs_only_that_frame(back_ns):
    rng = np.random.default_rng(2)
    events = valid_stream(10, rng)
    bad = ('frame', T0 + 4 * PERIOD - back_ns, events[-1][2])
    events = insert_after(events, 'frame', 4, bad)
    stamps, warnings, enh, _ = run(events)
    assert stamps == [s for s in frame_stamps(events) if s != bad[1]]
    assert enh.counters['resets'] == 0 and enh.counters['dropped'] == 1
    assert sum('stray' in w for w in warnings) == 1


@pytest.mark.parametrize('mode', ['centered', 'causal'])
def test_a_whole_stream_loop_resets_once_and_loses_nothing(mode):
    rng = np.random.default_rng(3)
    events = valid_stream(6, rng)
    events = events + events
    stamps, warnings, enh, outs = run(events, mode=mode)
    assert sorted(stamps) == sorted(frame_stamps(events))
    assert enh.counters['resets'] == 1 and enh.counters['dropped'] == 0
    assert sum('time sync reset' in w for w in warnings) == 1
    assert outs[-2].fallback == ''


def test_a_forward_jump_of_every_stream_is_a_gap_not_a_loss():
    rng = np.random.default_rng(4)
    events = valid_stream(5, rng) + valid_stream(5, rng, t0=T0 + 3600 * 1_000_000_000)
    stamps, _, enh, _ = run(events)
    assert stamps == frame_stamps(events) and enh.counters['dropped'] == 0


# --------------------------------------------------------------------------- frames

@pytest.mark.parametrize('stray_size', [(62, 19), (124, 38)])
def test_a_frame_of_another_size_mid_stream_costs_only_that_frame(stray_size):
    rng = np.random.default_rng(5)
    size = (62, 19) if stray_size == SIZE else SIZE  # a calibrated-size frame into SR input
    events = valid_stream(8, rng, size=size)
    bad = ('frame', T0 + 3 * PERIOD + 50 * MS,
           rng.integers(0, 255, (stray_size[1], stray_size[0], 3), np.uint8))
    events = insert_after(events, 'frame', 3, bad)
    stamps, warnings, enh, outs = run(events)
    assert stamps == [s for s in frame_stamps(events) if s != bad[1]]
    assert all(o.image.shape[:2] == (size[1], size[0]) for o in outs)
    assert enh.counters['dropped'] == 1 and any('62x19' in w or '124x38' in w for w in warnings)


def test_a_lasting_size_change_switches_the_stream():
    rng = np.random.default_rng(6)
    events = valid_stream(4, rng) + valid_stream(4, rng, size=(62, 19), t0=T0 + 4 * PERIOD)
    stamps, _, enh, outs = run(events)
    assert stamps == [s for s in frame_stamps(events) if s != T0 + 4 * PERIOD]
    assert outs[-1].image.shape[:2] == (19, 62) and enh.counters['dropped'] == 1


@pytest.mark.parametrize('size', [(0, 38), (124, 0), (0, 0)])
def test_camera_refuses_an_image_without_pixels(size):
    with pytest.raises(ConfigError, match='no pixels'):
        small_camera().for_image_size(size)


# --------------------------------------------------------------------------- LiDAR

def test_the_reference_sweep_without_points_sees_no_cell():
    uv = np.array([[3.0, 3.0], [20.0, 5.0]])
    conf = sweep_confidence(uv, np.array([5.0, 9.0]), np.array([0, 3]), 4, (32, 16))
    np.testing.assert_array_equal(conf, np.ones((16, 32), np.float32))


@pytest.mark.parametrize('mode', ['causal', 'centered'])
def test_an_all_nan_cloud_costs_nothing(mode):
    rng = np.random.default_rng(7)
    events = valid_stream(8, rng)
    i = [n for n, e in enumerate(events) if e[0] == 'points'][5]
    nan = np.full((1000, 3), np.nan, np.float32)
    cloud = msgconv.pointcloud2_to_numpy(msgconv.numpy_to_pointcloud2(
        nan, ('x', 'y', 'z'), stamp_ns=events[i][1], frame_id='velo',
        factory=msgconv.RclpyFactory()))
    events[i] = ('points', events[i][1], cloud)
    stamps, _, _, outs = run(events, mode=mode)
    assert cloud.shape == (0, 3) and stamps == frame_stamps(events)


def test_a_huge_cloud_is_thinned_and_costs_no_frame():
    rng = np.random.default_rng(8)
    events = valid_stream(6, rng)
    i = [n for n, e in enumerate(events) if e[0] == 'points'][2]
    events[i] = ('points', events[i][1], sweep(rng, 2_000_000))
    stamps, warnings, enh, _ = run(events)
    assert stamps == frame_stamps(events)
    assert max(len(p) for _, p in enh.sync['points']) <= MAX_SWEEP_POINTS
    assert sum('2000000 points' in w for w in warnings) == 1


def test_a_flood_of_stray_stamps_warns_once_per_window():
    rng = np.random.default_rng(9)
    events = valid_stream(6, rng)
    for k in range(20):
        events = insert_after(events, 'imu', 10 + 2 * k, ('imu', 0, None))
    stamps, warnings, enh, _ = run(events)
    assert stamps == frame_stamps(events) and enh.counters['resets'] == 0
    assert sum('stray' in w for w in warnings) == 1


# --------------------------------------------------------------------------- messages

def _image(encoding='rgb8', width=4, height=3, step=None, data=None, channels=3):
    msg = Image(width=width, height=height, encoding=encoding)
    msg.step = width * channels if step is None else step
    msg.data = array.array('B', bytes(msg.step * height) if data is None else data)
    return msg


@pytest.mark.parametrize('encoding, channels', [('rgb8', 3), ('bgr8', 3), ('rgba8', 4),
                                                ('bgra8', 4), ('mono8', 1)])
def test_every_listed_rgb_encoding_converts(encoding, channels):
    assert msgconv.image_to_rgb(_image(encoding, channels=channels)).shape == (3, 4, 3)


@pytest.mark.parametrize('encoding', ['mono16', '32FC1', 'yuv422', 'bayer_rggb8', ''])
def test_refused_encodings_are_not_listed_as_supported(encoding):
    with pytest.raises(MessageError) as info:
        msgconv.image_to_rgb(_image(encoding, channels=2))
    supported = str(info.value).split('supported: ')[1]
    assert 'mono16' not in supported and '32FC1' not in supported


@pytest.mark.parametrize('kw, match', [
    ({'width': 0}, 'no pixels'), ({'height': 0}, 'no pixels'),
    ({'step': 5}, 'step'), ({'data': bytes(7)}, 'bytes'),
    ({'width': 1 << 20, 'height': 1 << 20, 'data': bytes(12)}, 'bytes')])
def test_malformed_images_raise_message_error(kw, match):
    with pytest.raises(MessageError, match=match):
        msgconv.image_to_rgb(_image(**kw))


def _imu(gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 9.81)):
    msg = Imu()
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = gyro
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = accel
    return msg


@pytest.mark.parametrize('gyro, accel, match', [
    ((np.nan, 0, 0), (0, 0, 9.81), 'non-finite'), ((0, 0, 0), (np.inf, 0, 0), 'non-finite'),
    ((1e3, 0, 0), (0, 0, 9.81), 'implausible'), ((0, 0, 0), (0, 0, 1e6), 'implausible')])
def test_bad_imu_values_raise_message_error(gyro, accel, match):
    with pytest.raises(MessageError, match=match):
        msgconv.imu_to_sample(_imu(gyro, accel))


def test_a_fast_real_imu_is_accepted():
    sample = msgconv.imu_to_sample(_imu((30.0, 0, 0), (0, 0, 16 * 9.81)))
    assert sample.angular_velocity[0] == 30.0


def _twist(linear, angular=(0.0, 0.0, 0.0)):
    msg = TwistStamped()
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = linear
    msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = angular
    return msg


@pytest.mark.parametrize('linear, angular, match', [
    ((np.nan, 0, 0), (0, 0, 0), 'non-finite'), ((0, 0, 0), (0, 0, np.inf), 'non-finite'),
    ((1e9, 0, 0), (0, 0, 0), 'implausible'), ((0, 0, 0), (500.0, 0, 0), 'implausible')])
def test_bad_velocities_raise_message_error(linear, angular, match):
    with pytest.raises(MessageError, match=match):
        msgconv.twist_to_velocity(_twist(linear, angular))


def test_a_highway_velocity_is_accepted():
    _, linear, _ = msgconv.twist_to_velocity(_twist((40.0, 0.5, 0.0)))
    np.testing.assert_allclose(linear, [40.0, 0.5, 0.0])
