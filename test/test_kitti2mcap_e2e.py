"""End-to-end on a bag the project did not write: ``replay`` of a bare kitti2mcap .mcap + node.

The bag (conftest.write_kitti2mcap_bag) has no metadata.yaml, no stored QoS, no velocity topic
and a /tf_static without ``imu``; the node runs in-process in a private rclpy Context, the
replay CLI brings its own. Without a velocity topic the node may take the single-frame path:
the test checks frames in and out, the report, the recorded bag and the drain, not the path.
"""

import json
import os
import threading

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sparse_enhance.ros.bagio import iter_bag_messages
from sparse_enhance.ros.transport import apply_transport_profile
from sparse_enhance.tools import cli
import yaml

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

CAM = '/kitti/camera_color_left'
IMAGE, INFO = f'{CAM}/image_raw', f'{CAM}/camera_info'
OUTPUT = f'{CAM}/image_deblur_enhanced'
REMAPS = {'image': IMAGE, 'points': '/kitti/velodyne_points', 'imu': '/kitti/imu',
          'camera_info': INFO, 'image_enhanced': OUTPUT,
          'camera_info_enhanced': f'{OUTPUT}/camera_info'}
DEADLINE_S = 120.0
DOMAIN_ID = int(os.environ.get('ROS_DOMAIN_ID') or 1 + os.getpid() % 100)


@pytest.fixture
def deblur_node():
    """Spin the real enhance_node (deblur of the clean camera) in its own context."""
    from sparse_enhance.ros.node import EnhanceNode
    apply_transport_profile()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    params = [Parameter('task', value='deblur'),
              Parameter('calibration', value='kitti:2011_09_26'),
              Parameter('queue_size', value=20), Parameter('diagnostics_period', value=0.2),
              Parameter('image_qos', value='reliable')]
    params += [Parameter(f'qos_overrides.{t}.subscription.reliability', value='reliable')
               for t in (REMAPS['points'], REMAPS['imu'], INFO)]
    remaps = [a for k, v in REMAPS.items() for a in ('-r', f'{k}:={v}')]
    node = EnhanceNode(context=context, parameter_overrides=params,
                       cli_args=['--ros-args', *remaps])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield node
    executor.shutdown(timeout_sec=5.0)
    thread.join(timeout=5.0)
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_replay_of_a_kitti2mcap_bag_through_the_node(kitti2mcap_bag, deblur_node, tmp_path,
                                                     monkeypatch, capsys):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAIN_ID))
    out, report_file = tmp_path / 'recorded', tmp_path / 'report.json'
    rc = cli.main(['replay', str(kitti2mcap_bag), '--wait-for', OUTPUT,
                   '--record', '/diagnostics', '--out', str(out), '--json', str(report_file),
                   '--wait-timeout', str(DEADLINE_S)])
    assert rc == 0
    report = json.loads(report_file.read_text())
    assert report['played'][IMAGE] == 4 and report['played']['/kitti/imu'] == 4
    entry = report['outputs'][OUTPUT]
    assert entry['input_topic'] == IMAGE
    assert entry['matched'] == entry['input_frames'] == entry['output_frames'] == 4
    assert deblur_node.enhancer.counters['frames_out'] == 4 and deblur_node.dropped == 0
    # /diagnostics arrives every 0.2 s: the drain must end on the outputs' quiet period,
    # not at --wait-timeout.
    assert report['recorded']['/diagnostics'] > 0 and report['drained'] is True
    assert 'still arriving' not in capsys.readouterr().err
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['relative_file_paths'] == ['recorded.mcap']
    assert sorted(p.name for p in tmp_path.iterdir()) == ['recorded', 'report.json']
    counts = {}
    for topic, _, _, msg in iter_bag_messages(out):
        counts[topic] = counts.get(topic, 0) + 1
        if topic == OUTPUT:
            assert (msg.width, msg.height) == (1242, 375)
    assert counts[OUTPUT] == 4 and counts['/diagnostics'] == report['recorded']['/diagnostics']
