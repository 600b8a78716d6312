"""Tests of EnhanceNode's parameter layer and inbox policy (private context, no traffic)."""

import os
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, Imu, PointCloud2
from sparse_enhance.errors import ConfigError, WeightsError
from sparse_enhance.ros.node import EnhanceNode


@pytest.fixture
def make_node():
    made = []

    def make(**params):
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=1 + os.getpid() % 100)
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        node = EnhanceNode(context=context, parameter_overrides=overrides)
        made.append((node, context))
        return node

    yield make
    for node, context in made:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_parameters_are_declared_from_the_config_with_ranges(make_node):
    node = make_node(task='deblur')
    assert node.get_parameter('block_size').value == 7  # the task default
    desc = node.describe_parameter('block_size')
    r = desc.integer_range[0]
    assert (r.from_value, r.to_value, r.step) == (1, 15, 2) and not desc.read_only
    assert node.describe_parameter('num_sweeps').integer_range[0].to_value == 10
    assert node.describe_parameter('task').read_only
    assert 'sr, deblur, denoise' in node.describe_parameter('task').additional_constraints
    assert node.describe_parameter('sync_tolerance').floating_point_range[0].to_value == 1.0
    assert node.get_parameter('calibration').value == 'kitti:2011_09_26'


@pytest.mark.parametrize('name, value, reason', [
    ('block_size', 4, 'step'), ('block_size', 0, 'out of range'),
    ('num_sweeps', 11, 'out of range'), ('mode', 'causal', 'read-only'),
    ('block_size', 'three', 'type')])
def test_invalid_changes_are_rejected_without_side_effects(make_node, name, value, reason):
    node = make_node()
    (result,) = node.set_parameters([Parameter(name, value=value)])
    assert not result.successful and reason in result.reason.lower(), result.reason
    assert node.get_parameter('block_size').value == 3 and node._updates == {}
    assert node.enhancer.config.block_size == 3


def test_valid_live_change_is_handed_to_the_worker(make_node):
    node = make_node()
    with node._lock:  # hold the worker off to see what it will apply
        (result,) = node.set_parameters([Parameter('block_size', value=9)])
        assert result.successful and node._updates == {'block_size': 9}
        assert node.config.block_size == 9


def test_bad_task_and_calibration_fail_at_start(make_node):
    with pytest.raises(ConfigError, match='task must be one of'):
        make_node(task='inpaint')
    with pytest.raises(ConfigError, match='not found'):
        make_node(calibration='/no/such/calib')


def test_inbox_keeps_queue_size_frames_and_counts_the_dropped(make_node):
    node = make_node(queue_size=2)
    images = []
    for i in range(5):
        msg = Image(height=1, width=1, encoding='rgb8', step=3, data=bytes(3))
        msg.header.stamp.sec = i + 1
        images.append(msg)
    with node._lock:
        for msg in images:
            node._on_image(msg)
            node._on_sensor('imu')(Imu())
        kept = [item[1].header.stamp.sec for item in node._inbox if item[0] == 'image']
        assert kept == [4, 5] and node.dropped == 3
        assert sum(item[0] == 'imu' for item in node._inbox) == 5  # sensors are never dropped
        node._inbox.clear()  # nothing for the worker to convert after the test
        node._inbox_frames = 0


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
@pytest.mark.parametrize('p_first', [True, False])
def test_p_overrides_weights_and_calibration_of_the_shipped_params_file(task, p_first, tmp_path):
    # An entry in a params file beats a -p given before it: the shipped YAMLs leave them out.
    yaml_path = Path(__file__).resolve().parents[1] / 'config' / f'{task}.yaml'
    for arg, error, match in ((f'weights:={tmp_path}/mine.pt', WeightsError, 'mine.pt'),
                              (f'calibration:={tmp_path}/calib', ConfigError, 'calib')):
        args = [['-p', arg], ['--params-file', str(yaml_path)]]
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=1 + os.getpid() % 100,
                   args=['--ros-args', *args[not p_first], *args[p_first]])
        try:
            with pytest.raises(error, match=match):
                EnhanceNode(context=context)
        finally:
            rclpy.try_shutdown(context=context)


def test_messages_missing_in_transit_are_counted_warned_once_and_in_diagnostics(make_node):
    node = make_node(queue_size=2)
    warnings, published = [], []

    class Logger:
        def warning(self, message):
            warnings.append(message)

    node.get_logger = Logger
    node.diag_pub = type('Pub', (), {'publish': staticmethod(published.append)})()
    # Every 100 ms, with 200-300 missing (too early to judge) and 1000-1200 missing.
    stamps_ms = [0, 100, 400, 500, 600, 700, 800, 900, 1300, 1400]
    with node._lock:
        for i, ms in enumerate(stamps_ms):
            msg = Image(height=1, width=1, encoding='rgb8', step=3, data=bytes(3))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ms * 1_000_000, 10 ** 9)
            node._on_image(msg)
            imu = Imu()
            imu.header.stamp.sec, imu.header.stamp.nanosec = divmod(ms * 1_000_000, 10 ** 9)
            node._on_sensor('imu')(imu)
        node._inbox.clear()  # nothing for the worker to convert after the test
        node._inbox_frames = 0
    # 100 -> 400 is judged before 5 intervals are known: only 900 -> 1300 counts (3 missing).
    assert node._gaps.missing('image') == 3 and node._gaps.missing('imu') == 3
    assert len(warnings) == 2 and all('docs/transport.md' in w for w in warnings)
    assert warnings[0].startswith('image: 3 message(s) missing in transit')
    node._publish_diagnostics()
    values = {kv.key: kv.value for kv in published[-1].status[0].values}
    assert values['missing_image'] == '3' and values['missing_imu'] == '3'
    assert values['missing_points'] == '0' and values['missing_velocity'] == '0'
    # The fill's epipolar search: on by default, nothing searched before a frame.
    assert values['fill_search'] == 'true'
    assert values['fill_searched'] == values['fill_refilled'] == '0.000'
    assert values['fill_standstill'] == 'false'


def test_lookahead_wait_parameters_and_the_fixed_override(make_node):
    node = make_node()
    assert node.get_parameter('lookahead_factor').value == 2.0
    assert node.describe_parameter('lookahead_max').floating_point_range[0].to_value == 60.0
    assert node.lookahead_wait_s() == 5.0   # no frame yet: the interval is unknown, the cap
    with node._lock:  # hold the worker off: the frames are not to be enhanced
        for i in range(3):   # stamps 0.6 s apart (arrivals closer: the stamps decide)
            node.enhancer.add_frame(1_000_000_000 + i * 600_000_000,
                                    np.zeros((93, 310, 3), np.uint8))
        assert node.lookahead_wait_s() == pytest.approx(1.2)
        node.enhancer._pending.clear()
    fixed = make_node(lookahead_factor=0.0, lookahead_timeout=0.7)
    assert fixed.lookahead_wait_s() == pytest.approx(0.7)


def test_sweeps_waiting_in_the_inbox_are_counted(make_node):
    node = make_node()
    with node._lock:  # hold the worker off
        for _ in range(3):
            node._on_sensor('points')(PointCloud2())
        node._on_sensor('imu')(Imu())
        assert node._inbox_sweeps == 3
        node._inbox.clear()
        node._inbox_sweeps = 0
