"""End-to-end: the real enhance_node in-process, fed over real DDS from a converted KITTI bag.

The node and the player/recorder live in two private rclpy Contexts (two DDS participants)
with their own executors; subscriptions are made reliable through REP-2003 QoS overrides;
every wait is a condition with a deadline. The CPU here is slow and shared, so deadlines are
generous and the node's queue holds a whole short bag (no frame may be dropped).
"""

import os
import threading

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from sparse_enhance.ros import msgconv
from sparse_enhance.ros.bagio import convert_drive
from sparse_enhance.ros.player import Player
from sparse_enhance.ros.recorder import Recorder
from sparse_enhance.ros.replay_report import build_report
from sparse_enhance.ros.transport import apply_transport_profile

pytestmark = [pytest.mark.slow, pytest.mark.shared, pytest.mark.timeout(300)]

CAM = '/kitti/camera_color_left'
INPUT = f'{CAM}/image_sr_input'
OUTPUT = f'{CAM}/image_sr_enhanced'
OUTPUT_INFO = f'{OUTPUT}/camera_info'
SENSORS = ['/kitti/velo/pointcloud', '/kitti/oxts/imu', '/kitti/oxts/gps/vel']
REMAPS = {'image': INPUT, 'points': '/kitti/velo/pointcloud', 'imu': '/kitti/oxts/imu',
          'velocity': '/kitti/oxts/gps/vel', 'camera_info': f'{INPUT}/camera_info',
          'image_enhanced': OUTPUT, 'camera_info_enhanced': OUTPUT_INFO}
DEADLINE_S = 90.0
# A DDS domain of our own: other test runs on this host use the same topic names.
DOMAIN_ID = 1 + os.getpid() % 100


@pytest.fixture(scope='module')
def sr_bag(kitti_drive_dir, tmp_path_factory):
    """Convert the first 6 frames of the real drive, with the SR input stream."""
    out = tmp_path_factory.mktemp('e2e') / 'bag6'
    convert_drive(kitti_drive_dir, out, degrade=['sr'], frames=6, progress=False)
    return out


@pytest.fixture(scope='module')
def sr_bag_full(kitti_drive_dir, tmp_path_factory):
    """Convert the whole real drive (20 frames), with the SR input stream."""
    out = tmp_path_factory.mktemp('e2e') / 'bag_full'
    convert_drive(kitti_drive_dir, out, degrade=['sr'], progress=False)
    return out


class Graph:
    """The node under test and a player/recorder, each in its own context and executor."""

    def __init__(self, calib_dir, overrides=(), topics=(OUTPUT, OUTPUT_INFO)):
        from sparse_enhance.ros.node import EnhanceNode
        apply_transport_profile()
        self.contexts, self.executors, self.threads = [], [], []
        params = [Parameter('task', value='sr'), Parameter('calibration', value=str(calib_dir)),
                  Parameter('queue_size', value=20), Parameter('diagnostics_period', value=0.2)]
        for topic in [INPUT] + SENSORS + [f'{INPUT}/camera_info']:
            params.append(Parameter(f'qos_overrides.{topic}.subscription.reliability',
                                    value='reliable'))
        params += [Parameter(k, value=v) for k, v in overrides]
        remaps = [a for k, v in REMAPS.items() for a in ('-r', f'{k}:={v}')]
        self.node = EnhanceNode(context=self._context(), parameter_overrides=params,
                                cli_args=['--ros-args', *remaps])
        self._spin(self.node)
        self.peer = rclpy.create_node('e2e_peer', context=self._context())
        types = {t: 'sensor_msgs/msg/CameraInfo' if t.endswith('camera_info')
                 else 'sensor_msgs/msg/Image' for t in topics}
        types['/diagnostics'] = 'diagnostic_msgs/msg/DiagnosticArray'
        self.recorder = Recorder(self.peer, types)
        self._spin(self.peer)

    def _context(self):
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=DOMAIN_ID)
        self.contexts.append(context)
        return context

    def _spin(self, node):
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True)
        thread.start()
        self.executors.append(executor)
        self.threads.append(thread)

    def play(self, bag, topics, loops=1, rate=1.0):
        player = Player(self.peer, bag, topics=topics, rate=rate)
        listened = [t for t in topics if not t.endswith('/image_raw')]  # the node's inputs
        assert player.wait_for_subscribers(listened, DEADLINE_S) == len(listened)
        assert self.recorder.wait_for(lambda: self.node.count_subscribers(OUTPUT) > 0,
                                      DEADLINE_S)
        return player.play(loops=loops)

    def wait_outputs(self, n, topic=OUTPUT):
        assert self.recorder.wait_for(lambda: len(self.recorder.messages[topic]) >= n,
                                      DEADLINE_S), \
            f'{len(self.recorder.messages[topic])} of {n} outputs on {topic}'
        return self.recorder.messages[topic]

    def close(self):
        for executor in self.executors:
            executor.shutdown(timeout_sec=5.0)
        for thread in self.threads:
            thread.join(timeout=5.0)
        self.node.destroy_node()
        self.peer.destroy_node()
        for context in self.contexts:
            rclpy.try_shutdown(context=context)


@pytest.fixture
def graph_factory(kitti_drive_dir):
    graphs = []

    def make(**kw):
        graphs.append(Graph(kitti_drive_dir.parent, **kw))
        return graphs[-1]

    yield make
    for g in graphs:
        g.close()


def _images(msgs):
    return {s: msgconv.image_to_rgb(deserialize_message(raw, _image_type()))
            for s, _, raw in msgs}


def _image_type():
    from sensor_msgs.msg import Image
    return Image


def _diagnostics(graph):
    from diagnostic_msgs.msg import DiagnosticArray
    msgs = graph.recorder.messages['/diagnostics']
    return [{kv.key: kv.value for kv in deserialize_message(raw, DiagnosticArray).status[0]
             .values} for _, _, raw in msgs]


def test_every_frame_is_enhanced_with_its_stamp_size_and_camera_info(sr_bag_full,
                                                                     graph_factory):
    sr_bag = sr_bag_full
    g = graph_factory()
    from rclpy.qos import ReliabilityPolicy

    # qos_profile_sensor_data by default; the REP-2003 overrides made it reliable.
    def node_subs():
        return [i for i in g.peer.get_subscriptions_info_by_topic(INPUT)
                if i.node_name == 'enhance_node']

    assert g.recorder.wait_for(lambda: len(node_subs()) == 1, DEADLINE_S)
    assert node_subs()[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    played = g.play(sr_bag, [INPUT, f'{INPUT}/camera_info'] + SENSORS + [f'{CAM}/image_raw'])
    sent = played.sent_ns[INPUT]
    outs = g.wait_outputs(len(sent))
    infos = g.wait_outputs(len(sent), OUTPUT_INFO)
    assert sorted(s for s, _, _ in outs) == sorted(sent)
    images = _images(outs)
    assert {im.shape for im in images.values()} == {(372, 1240, 3)}
    from sensor_msgs.msg import CameraInfo
    info = deserialize_message(infos[0][2], CameraInfo)
    assert (info.width, info.height) == (1240, 372) and info.header.frame_id == \
        'camera_color_left'
    cal = g.node.enhancer._calibrated
    np.testing.assert_allclose(np.reshape(info.k, (3, 3)), cal.K, atol=1e-9)
    assert g.node.dropped == 0 and g.node.enhancer.counters['dropped'] == 0
    assert g.node.enhancer.counters['fallback_frames'] == 0
    report = build_report(sr_bag, played, g.recorder, rate=1.0)
    entry = report['outputs'][OUTPUT]
    assert entry['input_topic'] == INPUT and entry['ratio'] == 1.0
    assert len(entry['frames']) == len(sent) and all(
        f['latency_ms'] > 0 for f in entry['frames'])
    # The shipped SR weights are loaded, and they beat the (PIL bicubic) input.
    assert not g.node.enhancer.weights_metadata.get('untrained')
    assert entry['psnr'] > entry['input_psnr'] + 0.1
    assert g.recorder.wait_for(lambda: any(
        d['frames_out'] == str(len(sent)) for d in _diagnostics(g)), DEADLINE_S)
    diag = [d for d in _diagnostics(g) if d['frames_out'] == str(len(sent))][-1]
    assert diag['dropped_frames'] == '0' and diag['fallback_state'] == 'none'
    assert diag['network'] == 'sr_ours_m.pt' and diag['fallback_network'] == 'sr_single.pt'
    # Only frame 0 (no t-1) and the last frame (no t+1 after the stream) lack a neighbour.
    assert diag['missing_neighbour_frames'] == '2'
    # The stamps are 0.1 s apart; arrivals on this loaded CPU may be spaced wider.
    assert 0.09 < float(diag['frame_interval_s']) < 0.5
    assert 0.2 < float(diag['flow_coverage']) <= 1.0


def _set(graph, **values):
    from rcl_interfaces.srv import SetParameters
    client = graph.peer.create_client(SetParameters, '/enhance_node/set_parameters')
    assert client.wait_for_service(timeout_sec=DEADLINE_S)
    request = SetParameters.Request(
        parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    future = client.call_async(request)
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    assert done.wait(DEADLINE_S)
    return future.result().results


def test_live_block_size_change_is_accepted_and_invalid_ones_rejected(sr_bag, graph_factory):
    g = graph_factory(overrides=[('debug', True), ('refine', 'rotation')],
                      topics=(OUTPUT, '/debug/depth', '/debug/flow'))
    (ok,) = _set(g, block_size=5)
    assert ok.successful
    for bad, match in (({'block_size': 4}, 'step'), ({'block_size': 17}, 'out of range'),
                       ({'num_sweeps': 0}, 'out of range'), ({'task': 'deblur'}, 'read-only')):
        (res,) = _set(g, **bad)
        assert not res.successful and match in res.reason, res.reason
    assert g.node.get_parameter('block_size').value == 5
    played = {}
    thread = threading.Thread(target=lambda: played.update(
        p=g.play(sr_bag, [INPUT] + SENSORS)))
    thread.start()
    g.wait_outputs(2)
    # Mid-stream: the change applies from the next frame and loses none.
    assert all(r.successful for r in _set(g, block_size=7, num_sweeps=2))
    thread.join(DEADLINE_S)
    outs = g.wait_outputs(len(played['p'].sent_ns[INPUT]))
    assert sorted(s for s, _, _ in outs) == sorted(played['p'].sent_ns[INPUT])
    assert g.node.dropped == 0 and g.node.enhancer.counters['dropped'] == 0
    assert g.node.enhancer.config.block_size == 7
    assert g.node.enhancer._front.block_size == 7 and g.node.enhancer._front.num_sweeps == 2
    # debug: projected depth (32FC1, metres) and colour-coded flow on the input grid.
    depth_msgs = g.wait_outputs(4, '/debug/depth')
    flow_msgs = g.wait_outputs(4, '/debug/flow')
    from sensor_msgs.msg import Image
    depth = msgconv.image_to_numpy(deserialize_message(depth_msgs[-1][2], Image))
    assert depth.shape == (93, 310) and depth.dtype == np.float32
    assert 0.05 < (depth > 0).mean() < 0.9 and 1.0 < depth[depth > 0].mean() < 80.0
    assert _images(flow_msgs[-1:])[flow_msgs[-1][0]].shape == (93, 310, 3)
    # refine: each frame pair's rotation was fitted, and /diagnostics says so.
    status = g.node.enhancer.egomotion_status()
    assert status['refine_fits'] > 0
    assert g.recorder.wait_for(lambda: any(
        d.get('refine') == 'rotation' and d['refine_accepted'].endswith(
            f"/{status['refine_fits']}") for d in _diagnostics(g)), DEADLINE_S)


def test_fallback_without_imu_still_enhances_every_frame(sr_bag, graph_factory):
    g = graph_factory()
    topics = [INPUT, '/kitti/velo/pointcloud']
    played = g.play(sr_bag, topics)
    outs = g.wait_outputs(len(played.sent_ns[INPUT]))
    assert sorted(s for s, _, _ in outs) == sorted(played.sent_ns[INPUT])
    assert g.node.enhancer.counters['fallback_frames'] == len(outs)
    assert g.recorder.wait_for(lambda: any(
        d['fallback_state'] == 'no_imu' and d['network'] == 'sr_single.pt'
        for d in _diagnostics(g)), DEADLINE_S)


def test_looping_bag_does_not_break_the_node(sr_bag, graph_factory):
    g = graph_factory()
    played = g.play(sr_bag, [INPUT] + SENSORS, loops=2)
    n = len(played.sent_ns[INPUT])
    outs = g.wait_outputs(2 * n)
    stamps = [s for s, _, _ in outs]
    assert sorted(stamps) == sorted(list(played.sent_ns[INPUT]) * 2)
    counters = g.node.enhancer.counters
    assert counters['resets'] >= 1 and counters['dropped'] == 0
    # The second pass runs on the full multi-frame path again.
    assert g.node.last_fallback == ''


def test_replay_cli_drives_the_node_records_and_reports(sr_bag, graph_factory, tmp_path,
                                                        capsys, monkeypatch):
    import json
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAIN_ID))

    from sparse_enhance.tools import cli
    graph_factory(topics=())  # the node under test; the CLI brings its own player/recorder
    out, report_file = tmp_path / 'recorded', tmp_path / 'report.json'
    rc = cli.main(['replay', str(sr_bag), '--topics', INPUT, f'{CAM}/image_raw', *SENSORS,
                   '--wait-for', OUTPUT, '--record', OUTPUT_INFO, '--out', str(out),
                   '--json', str(report_file), '--wait-timeout', str(DEADLINE_S)])
    assert rc == 0
    report = json.loads(report_file.read_text())
    entry = report['outputs'][OUTPUT]
    assert entry['ratio'] == 1.0 and entry['matched'] == 6 and 'psnr' in entry
    assert report['recorded'] == {OUTPUT: 6, OUTPUT_INFO: 6}
    assert 'PSNR' in capsys.readouterr().out
    from sparse_enhance.ros.bagio import summarize_bag
    assert {t: s.count for t, s in summarize_bag(out).topics.items()} == {OUTPUT: 6,
                                                                          OUTPUT_INFO: 6}
