"""Tests of the player helpers: CDR header stamps, remaps, recorder bags, the report."""

import numpy as np
import pytest
from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.ros import msgconv
from sparse_enhance.ros.baginfo import bag_topics, header_stamp_ns, rclpy_message_class, restamp
from sparse_enhance.ros.player import parse_remaps, Played, Player
from sparse_enhance.ros.recorder import Recorder
from sparse_enhance.ros.replay_report import build_report, report_lines


def _image_raw(stamp_ns, value=0, size=(4, 3)):
    from rclpy.serialization import serialize_message
    msg = msgconv.numpy_to_image(np.full((size[1], size[0], 3), value, np.uint8), 'rgb8',
                                 stamp_ns=stamp_ns, frame_id='cam',
                                 factory=msgconv.RclpyFactory())
    return serialize_message(msg)


@pytest.mark.parametrize('stamp', [0, 1, 1_317_046_775_668_269_525])
def test_header_stamp_from_cdr(stamp):
    assert header_stamp_ns(_image_raw(stamp)) == stamp


def test_header_stamp_rejects_garbage():
    with pytest.raises(DataError, match='CDR'):
        header_stamp_ns(b'\x07\x07')


def test_restamp_changes_only_the_stamp():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    raw = _image_raw(1_317_046_775_668_269_525, value=7)
    moved = restamp(raw, 1_317_046_777_000_000_001)
    assert header_stamp_ns(moved) == 1_317_046_777_000_000_001
    assert len(moved) == len(raw) and moved[12:] == raw[12:] and moved[:4] == raw[:4]
    msg = deserialize_message(moved, Image)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_317_046_777, 1)
    assert msg.header.frame_id == 'cam' and set(msg.data) == {7}
    with pytest.raises(DataError, match='CDR'):
        restamp(b'\x07\x07', 0)


def test_parse_remaps():
    assert parse_remaps(['/a:=/b', 'c:=/d/e']) == {'/a': '/b', 'c': '/d/e'}
    with pytest.raises(ConfigError, match='FROM:=TO'):
        parse_remaps(['/a=/b'])


def test_rclpy_message_class():
    from sensor_msgs.msg import Image
    assert rclpy_message_class('sensor_msgs/msg/Image') is Image
    assert rclpy_message_class('no_such_msgs/msg/Thing') is None


def test_recorder_bag_roundtrip_and_report(tmp_path):
    from sparse_enhance.ros.bagio import iter_bag_messages

    class FakeNode:
        def create_subscription(self, *args, **kwargs):
            self.callback = args[2]

    node = FakeNode()
    rec = Recorder(node, {'/out': 'sensor_msgs/msg/Image'})
    for stamp in (10, 20, 30):
        node.callback(_image_raw(stamp, value=stamp))
    assert rec.count('/out') == 3
    assert rec.wait_for(lambda: rec.count('/out') == 3, 0.1)
    assert not rec.wait_for(lambda: rec.count('/out') == 4, 0.05)
    bag = rec.write_bag(tmp_path / 'rec')
    # The data file is named after the bag (as convert names it), no hidden staging is left.
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'rec.mcap']
    assert [p.name for p in tmp_path.iterdir()] == ['rec']
    got = [(t, msgconv.stamp_to_ns(m.header.stamp)) for t, _, _, m in iter_bag_messages(bag)]
    assert got == [('/out', 10), ('/out', 20), ('/out', 30)]
    with pytest.raises(DataError, match='already exists'):
        rec.write_bag(tmp_path / 'rec')
    sent = {10: [rec.messages['/out'][0][1] - 5_000_000], 20: [rec.messages['/out'][1][1]],
            30: [0], 40: [0]}
    played = Played(counts={'/in': 4}, sent_ns={'/in': sent},
                    types={'/in': 'sensor_msgs/msg/Image'})
    report = build_report(tmp_path / 'none', played, rec, rate=1.0, quality=False)
    entry = report['outputs']['/out']
    assert entry['input_topic'] == '/in' and entry['matched'] == 3
    np.testing.assert_allclose(entry['ratio'], 3 / 4)
    np.testing.assert_allclose(entry['frames'][0]['latency_ms'], 5.0, atol=1e-6)
    assert any('ratio 0.75' in line for line in report_lines(report))


class _FakePublisher:
    def __init__(self, log, topic):
        self.log, self.topic = log, topic

    def publish(self, msg):
        self.log.append((self.topic, msg))

    def get_subscription_count(self):
        return 1


class _FakeNode:
    def __init__(self):
        self.log = []
        self.qos = {}

    def create_publisher(self, cls, topic, qos):
        self.qos[topic] = qos
        return _FakePublisher(self.log, topic)

    def create_subscription(self, *args, **kwargs):
        self.callback = args[2]


def _small_bag(tmp_path, topics_stamps):
    rec = Recorder(_FakeNode(), {t: 'sensor_msgs/msg/Image' for t, _ in topics_stamps})
    for topic, stamp in topics_stamps:
        rec.messages[topic].append((stamp, stamp, _image_raw(stamp)))
    return rec.write_bag(tmp_path / 'small')


def test_player_remaps_orders_and_publishes_clock(tmp_path):
    ms = 1_000_000
    bag = _small_bag(tmp_path, [('/a', 1000 * ms), ('/b', 1010 * ms), ('/a', 1020 * ms)])
    node = _FakeNode()
    player = Player(node, bag, remap={'/a': '/x'}, rate=4.0, clock=True)
    played = player.play()
    topics = [t for t, _ in node.log]
    assert topics == ['/clock', '/x', '/clock', '/b', '/clock', '/x']
    assert [m.clock.nanosec for t, m in node.log if t == '/clock'] == [0, 10 * ms, 20 * ms]
    assert isinstance(node.log[1][1], bytes)  # raw CDR, no conversion
    assert played.counts == {'/a': 2, '/b': 1} and played.loops == 1
    assert sorted(played.sent_ns['/a']) == [1000 * ms, 1020 * ms]
    assert all(len(times) == 1 for times in played.sent_ns['/a'].values())
    node2 = _FakeNode()
    played2 = Player(node2, bag, start_offset=0.015).play(loops=2)
    assert [t for t, _ in node2.log] == ['/a', '/a'] and played2.loops == 2


def test_player_rejects_bad_options(tmp_path):
    bag = _small_bag(tmp_path, [('/a', 1)])
    with pytest.raises(ConfigError, match='rate'):
        Player(_FakeNode(), bag, rate=0)
    with pytest.raises(ConfigError, match='not in'):
        Player(_FakeNode(), bag, topics=['/nope'])


def test_report_pairs_each_loop_with_its_own_send(tmp_path):
    class FakeNode:
        callbacks = {}

        def create_subscription(self, cls, topic, callback, qos, raw=False):
            self.callbacks[topic] = callback

    node = FakeNode()
    rec = Recorder(node, {'/out': 'sensor_msgs/msg/Image', '/clock':
                          'rosgraph_msgs/msg/Clock'})
    for stamp in (10, 20, 10, 20):  # two passes of a looping bag
        node.callbacks['/out'](_image_raw(stamp))
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    node.callbacks['/clock'](serialize_message(Clock()))
    assert rec.messages['/clock'][0][0] == -1  # no header: never paired
    first, last = rec.messages['/out'][0][1], rec.messages['/out'][-1][1]
    played = Played(counts={'/in': 4}, types={'/in': 'sensor_msgs/msg/Image'},
                    sent_ns={'/in': {10: [first - 2_000_000, rec.messages['/out'][2][1]
                                          - 3_000_000],
                                     20: [first, last - 1_000_000]}})
    entry = build_report(tmp_path, played, rec, rate=1.0, quality=False)['outputs']['/out']
    assert entry['matched'] == 4 and entry['ratio'] == 1.0
    assert entry['latency_ms']['max'] < 1e3 and min(
        f['latency_ms'] for f in entry['frames']) >= 0.0


def test_wait_idle_is_not_held_up_by_a_periodic_topic():
    import threading
    import time

    node = _FakeNode()
    rec = Recorder(node, {'/diagnostics': 'sensor_msgs/msg/Image'})
    stop = threading.Event()

    def periodic():  # stamped with the time it is sent, like /diagnostics
        while not stop.wait(0.01):
            node.callback(_image_raw(time.time_ns()))

    thread = threading.Thread(target=periodic, daemon=True)
    thread.start()
    try:
        assert rec.wait_for(lambda: rec.count('/diagnostics') >= 3, 10.0)
        assert rec.wait_idle(0.5, 30.0, stamps={10, 20})  # no output of a played stamp
        assert not rec.wait_idle(0.5, 1.5)  # every message counts: it never idles
    finally:
        stop.set()
        thread.join()


def test_a_stopped_recorder_keeps_no_further_message():
    node = _FakeNode()
    rec = Recorder(node, {'/diagnostics': 'sensor_msgs/msg/Image'})
    node.callback(_image_raw(10))
    rec.stop()
    node.callback(_image_raw(20))
    assert [m[0] for m in rec.messages['/diagnostics']] == [10]


def test_kitti2mcap_bag_latches_tf_static_without_stored_qos(kitti2mcap_bag, monkeypatch):
    from rclpy.qos import DurabilityPolicy
    info = bag_topics(kitti2mcap_bag)
    assert kitti2mcap_bag.is_file() and not (kitti2mcap_bag.parent / 'metadata.yaml').exists()
    assert {t: i.count for t, i in info.items()} == {
        '/kitti/camera_color_left/image_raw': 4, '/kitti/camera_color_left/camera_info': 4,
        '/kitti/velodyne_points': 4, '/kitti/imu': 4, '/tf_static': 4}
    assert [t for t, i in info.items() if i.latched] == ['/tf_static']
    # Played transient-local even where tf2_msgs cannot be imported here (the PyPI wheels).
    monkeypatch.setattr('sparse_enhance.ros.player.rclpy_message_class', lambda msgtype: object)
    node = _FakeNode()
    Player(node, kitti2mcap_bag)
    assert node.qos['/tf_static'].durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert node.qos['/tf_static'].depth == 1
    assert node.qos['/kitti/imu'].durability == DurabilityPolicy.VOLATILE


def test_replay_drain_knows_when_every_played_frame_is_back():
    from sparse_enhance.tools.replay import _all_back, _quiet_for
    sent = {'/cam/image_input': [10, 20, 30], '/imu': [1, 2, 3, 4, 5], '/cam/info': [10, 20, 30]}
    assert not _all_back([], sent)
    assert not _all_back([(10, 0), (20, 0)], sent)       # the last frame is still due
    assert _all_back([(10, 0), (20, 0), (30, 0)], sent)
    import time
    now = time.time_ns()
    assert _quiet_for([(10, now - 11 * 10**9)], 10.0, now - 20 * 10**9)
    assert not _quiet_for([(10, now - 1 * 10**9)], 10.0, now - 20 * 10**9)
    assert not _quiet_for([], 10.0, now)                 # nothing yet, but just started
