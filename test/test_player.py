"""Tests of the player helpers: CDR header stamps, remaps, recorder bags, the report."""

import numpy as np
import pytest
from sparse_enhance import msgconv
from sparse_enhance import player as pl
from sparse_enhance.errors import ConfigError, DataError


def _image_raw(stamp_ns, value=0, size=(4, 3)):
    from rclpy.serialization import serialize_message
    msg = msgconv.numpy_to_image(np.full((size[1], size[0], 3), value, np.uint8), 'rgb8',
                                 stamp_ns=stamp_ns, frame_id='cam',
                                 factory=msgconv.RclpyFactory())
    return serialize_message(msg)


@pytest.mark.parametrize('stamp', [0, 1, 1_317_046_775_668_269_525])
def test_header_stamp_from_cdr(stamp):
    assert pl.header_stamp_ns(_image_raw(stamp)) == stamp


def test_header_stamp_rejects_garbage():
    with pytest.raises(DataError, match='CDR'):
        pl.header_stamp_ns(b'\x07\x07')


def test_parse_remaps():
    assert pl.parse_remaps(['/a:=/b', 'c:=/d/e']) == {'/a': '/b', 'c': '/d/e'}
    with pytest.raises(ConfigError, match='FROM:=TO'):
        pl.parse_remaps(['/a=/b'])


def test_rclpy_message_class():
    from sensor_msgs.msg import Image
    assert pl.rclpy_message_class('sensor_msgs/msg/Image') is Image
    assert pl.rclpy_message_class('no_such_msgs/msg/Thing') is None


def test_recorder_bag_roundtrip_and_report(tmp_path):
    from sparse_enhance.bag import iter_bag_messages

    class FakeNode:
        def create_subscription(self, *args, **kwargs):
            self.callback = args[2]

    node = FakeNode()
    rec = pl.Recorder(node, {'/out': 'sensor_msgs/msg/Image'})
    for stamp in (10, 20, 30):
        node.callback(_image_raw(stamp, value=stamp))
    assert rec.count('/out') == 3
    assert rec.wait_for(lambda: rec.count('/out') == 3, 0.1)
    assert not rec.wait_for(lambda: rec.count('/out') == 4, 0.05)
    bag = rec.write_bag(tmp_path / 'rec')
    got = [(t, msgconv.stamp_to_ns(m.header.stamp)) for t, _, _, m in iter_bag_messages(bag)]
    assert got == [('/out', 10), ('/out', 20), ('/out', 30)]
    with pytest.raises(DataError, match='already exists'):
        rec.write_bag(tmp_path / 'rec')
    sent = {10: rec.messages['/out'][0][1] - 5_000_000, 20: rec.messages['/out'][1][1],
            30: 0, 40: 0}
    played = pl.Played(counts={'/in': 4}, sent_ns={'/in': sent},
                       types={'/in': 'sensor_msgs/msg/Image'})
    report = pl.build_report(tmp_path / 'none', played, rec, rate=1.0, quality=False)
    entry = report['outputs']['/out']
    assert entry['input_topic'] == '/in' and entry['matched'] == 3
    np.testing.assert_allclose(entry['ratio'], 3 / 4)
    np.testing.assert_allclose(entry['frames'][0]['latency_ms'], 5.0, atol=1e-6)
    assert any('ratio 0.75' in line for line in pl.report_lines(report))
