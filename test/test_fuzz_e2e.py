"""End-to-end fuzz: a mixed malformed stream over DDS through the real enhance_node.

A peer in its own rclpy Context publishes a valid 10 Hz stream on a small camera (frames, a
LiDAR sweep per frame, 100 Hz IMU, velocity, camera_info) with one bad message of each kind
mixed in; the node (real Enhancer, front-end and shipped denoise weights) must enhance every
valid frame, log no ERROR and send every warning through the (throttled) ROS logger.
"""

import array
import os
import re
import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

MS = 1_000_000
T0 = 1_317_000_000 * 1_000_000_000
W, H = 124, 38
DOMAIN_ID = 1 + (os.getpid() + 50) % 100
DEADLINE_S = 60.0
TOPICS = ('image', 'points', 'imu', 'velocity', 'camera_info')


def _calibration(tmp_path):
    import yaml
    path = tmp_path / 'calib.yaml'
    eye = np.eye(4).tolist()
    path.write_text(yaml.safe_dump({'K': [[60.0, 0, W / 2], [0, 60.0, H / 2], [0, 0, 1]],
                                    'size': [W, H], 'T_cam_lidar': eye, 'T_cam_imu': eye}))
    return path


def _spin(node):
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    return executor, thread


def _wait_until(predicate, timeout_s):
    """Poll predicate (graph state: nothing notifies) until it holds or the deadline passes."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _stream(rng, factory):
    """(topic, msg) in publishing order, the stamps of the valid frames, and the bad kinds."""
    from sparse_enhance.ros import msgconv
    from sensor_msgs.msg import Image

    def image(stamp, w=W, h=H, encoding='rgb8', channels=3):
        msg = Image(width=w, height=h, encoding=encoding, step=w * channels)
        msg.header = msgconv.make_header(stamp, 'cam', factory)
        msg.data = array.array('B', rng.integers(0, 255, w * h * channels, np.uint8).tobytes())
        return msg

    def imu(stamp):
        sample = msgconv.ImuSample(stamp, np.zeros(3), np.array([0.0, -9.81, 0.0]))
        return msgconv.sample_to_imu(sample, frame_id='imu', factory=factory)

    def twist(stamp, v):
        return msgconv.make_twist_stamped(np.array([v, 0.0, 0.0]), np.zeros(3), stamp_ns=stamp,
                                          frame_id='imu', factory=factory)

    def cloud(stamp, points):
        return msgconv.numpy_to_pointcloud2(points, ('x', 'y', 'z'), stamp_ns=stamp,
                                            frame_id='velo', factory=factory)

    K = np.array([[60.0, 0, W / 2], [0, 60.0, H / 2], [0, 0, 1]])
    bad = {  # frame index -> the bad messages sent right before that frame
        1: [('image', image(T0 + 50 * MS, w=0)), ('velocity', twist(T0 + 60 * MS, np.nan))],
        2: [('image', image(T0 + 150 * MS, encoding='mono16', channels=2)),
            ('velocity', twist(T0 + 160 * MS, 1e9)), ('imu', imu(0))],
        3: [('points', cloud(T0 + 3 * 100 * MS + 5 * MS, np.full((500, 3), np.nan))),
            ('camera_info', msgconv.make_camera_info(np.zeros((3, 3)), (W, H), stamp_ns=T0,
                                                     frame_id='cam', factory=factory))],
        4: [('image', image(T0 + 350 * MS, w=W // 2, h=H // 2))],
        5: [('image', image(0))],
        6: [('image', Image(width=W, height=H, encoding='rgb8', step=3 * W,
                            data=array.array('B', bytes(10))))],
    }
    bad[2] += [('velocity', twist(T0 + 170 * MS + k * MS, np.nan)) for k in range(10)]
    out, frames = [], []
    for i in range(9):
        stamp = T0 + i * 100 * MS
        for j in range(10):
            out.append(('imu', imu(stamp + j * 10 * MS)))
        out.append(('velocity', twist(stamp, 2.0)))
        points = rng.uniform([-8, -2, 4], [8, 2, 30], (3000, 3)).astype(np.float32)
        out.append(('points', cloud(stamp + 2 * MS, points)))
        out += bad.get(i, [])
        if i not in bad or i in (1, 2, 4, 5, 6):
            out.append(('camera_info', msgconv.make_camera_info(K, (W, H), stamp_ns=stamp,
                                                                frame_id='cam',
                                                                factory=factory)))
        out.append(('image', image(stamp)))
        frames.append(stamp)
    return out, frames


def test_a_mixed_malformed_stream_costs_no_valid_frame_and_logs_no_error(tmp_path, capfd):
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2
    from sparse_enhance.ros import msgconv
    from sparse_enhance.ros.node import EnhanceNode
    from sparse_enhance.ros.transport import apply_transport_profile
    apply_transport_profile()
    contexts = []
    for _ in range(2):
        contexts.append(rclpy.Context())
        rclpy.init(context=contexts[-1], domain_id=DOMAIN_ID)
    params = [Parameter('task', value='denoise'),
              Parameter('calibration', value=str(_calibration(tmp_path))),
              Parameter('queue_size', value=50), Parameter('runtime', value='eager')]
    params += [Parameter(f'qos_overrides./{t}.subscription.reliability', value='reliable')
               for t in TOPICS]
    node = EnhanceNode(context=contexts[0], parameter_overrides=params)
    peer = rclpy.create_node('fuzz_peer', context=contexts[1])
    spinners = [_spin(node), _spin(peer)]
    received, cond = [], threading.Condition()

    def on_output(msg):
        with cond:
            received.append(msgconv.stamp_to_ns(msg.header.stamp))
            cond.notify_all()

    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    peer.create_subscription(Image, 'image_enhanced', on_output, qos)
    types = {'image': Image, 'points': PointCloud2, 'imu': Imu, 'velocity': TwistStamped,
             'camera_info': CameraInfo}
    pubs = {t: peer.create_publisher(types[t], t, qos) for t in TOPICS}
    try:
        assert _wait_until(lambda: all(p.get_subscription_count() for p in pubs.values())
                           and peer.count_publishers('image_enhanced'), DEADLINE_S)
        messages, frames = _stream(np.random.default_rng(0), msgconv.RclpyFactory())
        for topic, msg in messages:
            pubs[topic].publish(msg)
            if topic == 'image':
                time.sleep(0.1)  # the stream's pace (10 Hz), not a synchronisation
        with cond:
            assert cond.wait_for(lambda: len(received) >= len(frames), DEADLINE_S), received
        assert sorted(received) == frames
        assert node.enhancer.counters['resets'] == 0
    finally:
        for executor, thread in spinners:
            executor.shutdown(timeout_sec=5.0)
            thread.join(timeout=5.0)
        node.destroy_node()
        peer.destroy_node()
        for context in contexts:
            rclpy.try_shutdown(context=context)
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert not [ln for ln in lines if '[ERROR]' in ln or 'Traceback' in ln], err
    # Everything the node said went through the ROS logger (no bare print / logging line).
    assert all(re.match(r'\[(DEBUG|INFO|WARN)\] \[', ln) for ln in lines), err
    for what in ('image ignored', 'velocity message ignored', 'camera_info ignored',
                 'stray', 'dropped (two in a row'):
        assert any(what in ln for ln in lines), (what, err)
    # Throttled: eleven NaN / implausible velocities in 0.2 s give one warning.
    assert sum('velocity message ignored' in ln for ln in lines) == 1, err
    assert not any('frame skipped' in ln for ln in lines), err
