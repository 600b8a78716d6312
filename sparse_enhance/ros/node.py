"""``enhance_node``: the ROS 2 adapter around :class:`sparse_enhance.pipeline.enhancer.Enhancer`.

Subscribes (relative names, remap them): ``image`` (sensor_msgs/Image), ``points``
(PointCloud2), ``imu`` (Imu), and optional ``camera_info``, ``velocity`` (TwistStamped) and
``odometry`` (nav_msgs/Odometry, its body-frame twist); without a velocity or odometry topic
the ego-motion's velocity comes from LiDAR odometry (``velocity_source``). All with
``qos_profile_sensor_data`` unless the ``image_qos`` parameter or a REP-2003
``qos_overrides.<topic>.subscription.*`` parameter says otherwise. Publishes
``image_enhanced`` (same stamp and frame_id as the input; SR: 4x the size),
``camera_info_enhanced`` (K of the output, D = 0), ``debug/depth`` (32FC1, metres) and
``debug/flow`` (rgb8 colour-coded flow) when ``debug`` is true, and ``/diagnostics``.

Callbacks only store messages; a worker thread converts them, runs the enhancer and publishes;
the networks run on the enhancer's network thread (``network_thread``), so that the worker
prepares frame t+1 and takes in the sensor data while frame t is in the network.
Frames wait in a bounded queue (``queue_size``); when it is full the oldest pending frame is
dropped and counted (latest-frame policy). Messages lost in transit are counted from the gaps
in each stream's header stamps (:mod:`sparse_enhance.pipeline.monitor`), warned once per stream and
reported in ``/diagnostics`` (``missing_<stream>``), as are the running medians of the
stages' times (``stage_<name>_ms``; docs/node.md).
"""

import collections
import dataclasses
from dataclasses import dataclass, field
import threading
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2

from sparse_enhance.config import check_field, check_fields, field_meta
from sparse_enhance.errors import ConfigError, MessageError, SparseEnhanceError
from sparse_enhance.pipeline.calibration import BUILTIN_CALIBRATION, load_camera_model
from sparse_enhance.pipeline.enhancer import Enhancer
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig
from sparse_enhance.pipeline.monitor import (release_free_memory, RunningMedians, StreamGaps,
                                             Throttle)
from sparse_enhance.pipeline.networks import shipped_weights
from sparse_enhance.pipeline.results import Enhanced
from sparse_enhance.pipeline.visualize import flow_to_rgb
from sparse_enhance.ros import msgconv
from sparse_enhance.ros.rosutil import QOS_CHOICES, qos_from_string
from sparse_enhance.ros.transport import apply_transport_profile

NODE_NAME = 'enhance_node'


@dataclass(frozen=True)
class NodeConfig:
    """The node's own (transport and scheduling) parameters; see EnhancerConfig for the rest."""

    calibration: str = field(default=BUILTIN_CALIBRATION, metadata=field_meta(
        'KITTI calibration folder (calib_cam_to_cam.txt, calib_velo_to_cam.txt, '
        'calib_imu_to_velo.txt), a YAML with K, size, T_cam_lidar, T_cam_imu, '
        f'or {BUILTIN_CALIBRATION} (the KITTI date the sample drives are from)'))
    image_qos: str = field(default='sensor_data', metadata=field_meta(
        'QoS of the image subscription (qos_overrides.* still apply on top)',
        choices=QOS_CHOICES))
    queue_size: int = field(default=2, metadata=field_meta(
        'Frames waiting to be enhanced; beyond it the oldest is dropped',
        int_range=(1, 100, 1)))
    lookahead_timeout: float = field(default=0.5, metadata=field_meta(
        'Shortest wall-clock wait in seconds of a frame for its t+1 (centered) or data '
        'before it is enhanced without them; the whole wait when lookahead_factor is 0',
        float_range=(0.0, 10.0)))
    lookahead_factor: float = field(default=2.0, metadata=field_meta(
        'The wait is max(lookahead_timeout, lookahead_factor x the measured frame '
        'interval), at most lookahead_max; 0: a fixed lookahead_timeout',
        float_range=(0.0, 10.0)))
    lookahead_max: float = field(default=5.0, metadata=field_meta(
        'Longest wait in seconds for t+1 (also the wait while the frame interval is '
        'unknown: the first frame)', float_range=(0.0, 60.0)))
    diagnostics_period: float = field(default=1.0, metadata=field_meta(
        'Seconds between /diagnostics messages', float_range=(0.05, 60.0)))
    network_thread: bool = field(default=True, metadata=field_meta(
        'Run the network on a thread of its own, so that the next frame (front-end, '
        'temporal slots) and the sensor data are taken in while a frame is in the network'))


_PARAM_TYPES = {str: ParameterType.PARAMETER_STRING, int: ParameterType.PARAMETER_INTEGER,
                float: ParameterType.PARAMETER_DOUBLE, bool: ParameterType.PARAMETER_BOOL}


def parameter_descriptor(f: 'dataclasses.Field') -> ParameterDescriptor:
    """Build the ROS parameter descriptor of one config dataclass field.

    Args:
        f: A field of EnhancerConfig or NodeConfig (metadata: description, choices, int_range
            (from, to, step), float_range (from, to), live).

    Returns:
        The descriptor: typed, with ranges, read-only unless the field is live.
    """
    meta = f.metadata
    desc = ParameterDescriptor(name=f.name, type=_PARAM_TYPES[f.type],
                               description=meta['description'], read_only=not meta['live'])
    if meta['choices']:
        desc.additional_constraints = 'one of: ' + ', '.join(meta['choices'])
    if meta['int_range']:
        lo, hi, step = meta['int_range']
        desc.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=step)]
    if meta['float_range']:
        lo, hi = meta['float_range']
        desc.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                        to_value=float(hi), step=0.0)]
    return desc


class _Stats:
    """Rates and latency percentiles over the last diagnostics window."""

    def __init__(self) -> None:
        self.window_start = time.monotonic()
        self.inputs = 0
        self.outputs = 0
        self.latencies_ms: collections.deque = collections.deque(maxlen=1000)
        self.coverage = 0.0

    def snapshot(self) -> dict[str, float]:
        now = time.monotonic()
        span = max(now - self.window_start, 1e-6)
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.array([np.nan])
        out = {'input_rate_hz': self.inputs / span, 'output_rate_hz': self.outputs / span,
               'latency_p50_ms': float(np.percentile(lat, 50)),
               'latency_p90_ms': float(np.percentile(lat, 90)),
               'latency_p99_ms': float(np.percentile(lat, 99))}
        self.window_start, self.inputs, self.outputs = now, 0, 0
        return out


class EnhanceNode(Node):
    """Video enhancement from sparse LiDAR depth and IMU ego-motion (see the module docstring).

    Args:
        node_name: Node name (default 'enhance_node').
        net: Network to use instead of the one the parameters name (tests).
        front_end_factory: Flow front-end factory for the Enhancer (tests).
        **kwargs: Passed to rclpy's Node (context, parameter_overrides, cli_args, namespace).

    Raises:
        ConfigError: A missing or unreadable calibration, or invalid parameters.
        WeightsError: A weights file that cannot be loaded.
    """

    def __init__(self, node_name: str = NODE_NAME, *, net: Any = None,
                 front_end_factory: 'Callable | None' = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        task_field = dataclasses.fields(EnhancerConfig)[0]
        task = self._declare(task_field, task_field.default)
        check_field(EnhancerConfig, 'task', task)
        defaults = EnhancerConfig.for_task(task)
        values = {f.name: self._declare(f, getattr(defaults, f.name))
                  for f in dataclasses.fields(EnhancerConfig)[1:]}
        self.config = EnhancerConfig.for_task(task, **values)
        self.node_config = NodeConfig(**{f.name: self._declare(f, f.default)
                                         for f in dataclasses.fields(NodeConfig)})
        check_fields(self.node_config)
        if not self.node_config.calibration:
            raise ConfigError('the calibration parameter is required (a KITTI calibration '
                              'folder or a YAML with K, size, T_cam_lidar, T_cam_imu)')
        camera = load_camera_model(self.node_config.calibration)
        queue = self.node_config.queue_size
        self._lock = threading.Condition()
        self.enhancer = Enhancer(self.config, camera, net=net,
                                 front_end_factory=front_end_factory, max_pending=queue,
                                 warn=self.get_logger().warning,
                                 network_thread=self.node_config.network_thread,
                                 on_network_done=self._wake)
        self._throttle = Throttle(5.0, log=self.get_logger().warning)
        # Before any publisher exists: whoever waits for image_enhanced gets a warm node.
        warm_s = self.enhancer.warm_up()

        # Everything in arrival order: at a loop of the bag, the order of the streams' jumps
        # back is what the enhancer's reset logic sees.
        self._inbox: collections.deque = collections.deque()
        self._inbox_frames = 0
        self._inbox_sweeps = 0   # PointCloud2 messages in the inbox (the worker is behind)
        self._updates: dict[str, Any] = {}
        self._camera_info: 'Any | None' = None
        self._stop = False
        self.dropped = 0
        self._stats = _Stats()
        self.last_fallback = ''
        self._stages = RunningMedians(window=200)
        self._gaps = StreamGaps()
        self._trimmed_at = time.monotonic()
        self._gaps_warned: set[str] = set()
        self.last_network = ''

        overrides = QoSOverridingOptions.with_default_policies()
        image_qos = qos_from_string(self.node_config.image_qos, depth=max(queue, 5))
        sensor_qos = QoSProfile(**{k: getattr(qos_profile_sensor_data, k) for k in (
            'reliability', 'durability', 'history')}, depth=10)
        imu_qos = QoSProfile(**{k: getattr(qos_profile_sensor_data, k) for k in (
            'reliability', 'durability', 'history')}, depth=200)
        self.create_subscription(Image, 'image', self._on_image, image_qos,
                                 qos_overriding_options=overrides)
        self.create_subscription(PointCloud2, 'points', self._on_sensor('points'), sensor_qos,
                                 qos_overriding_options=overrides)
        self.create_subscription(Imu, 'imu', self._on_sensor('imu'), imu_qos,
                                 qos_overriding_options=overrides)
        self.create_subscription(TwistStamped, 'velocity', self._on_sensor('velocity'),
                                 imu_qos, qos_overriding_options=overrides)
        self.create_subscription(Odometry, 'odometry', self._on_sensor('odometry'),
                                 imu_qos, qos_overriding_options=overrides)
        self.create_subscription(CameraInfo, 'camera_info', self._on_camera_info, sensor_qos,
                                 qos_overriding_options=overrides)
        self.image_pub = self.create_publisher(Image, 'image_enhanced', 10,
                                               qos_overriding_options=overrides)
        self.info_pub = self.create_publisher(CameraInfo, 'camera_info_enhanced', 10,
                                              qos_overriding_options=overrides)
        self.depth_pub = self.create_publisher(Image, 'debug/depth', 5)
        self.flow_pub = self.create_publisher(Image, 'debug/flow', 5)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(self.node_config.diagnostics_period, self._publish_diagnostics)

        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._factory = msgconv.RclpyFactory()
        self._worker = threading.Thread(target=self._work, name='enhance_worker', daemon=True)
        self._worker.start()
        weights = self.config.weights or str(shipped_weights(task, self.config.mode))
        if net is not None:
            weights = 'given by the caller'
        elif self.enhancer.weights_metadata.get('untrained'):
            weights = f'untrained (no file at {weights})'
        self.get_logger().info(
            f'{task}: block_size {self.config.block_size}, num_sweeps {self.config.num_sweeps},'
            f' {self.config.mode}, egomotion {self.config.egomotion}, device '
            f'{self.enhancer.device}, weights {weights}, single-frame fallback '
            f'{self.enhancer.fallback_network_name}, velocity {self.config.velocity_source}, '
            f'warm-up {warm_s:.2f} s')

    # ------------------------------------------------------------------ parameters
    def _declare(self, f: 'dataclasses.Field', default: Any) -> Any:
        return self.declare_parameter(f.name, default, parameter_descriptor(f)).value

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        enhancer_fields = {f.name for f in dataclasses.fields(EnhancerConfig)}
        changes = {}
        for p in params:
            try:
                if p.name in enhancer_fields:
                    check_field(EnhancerConfig, p.name, p.value)
                    changes[p.name] = p.value
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        try:
            dataclasses.replace(self.config, **changes).validate()
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        live = {f.name for f in dataclasses.fields(EnhancerConfig) if f.metadata['live']}
        with self._lock:
            for p in params:
                if p.name in live:
                    self._updates[p.name] = p.value
            self._lock.notify()
        changed = {p.name: p.value for p in params if p.name in live}
        if changed:
            self.config = dataclasses.replace(self.config, **changed)
            self.get_logger().info(f'from the next frame: {changed}')

    # ------------------------------------------------------------------ callbacks
    def _count_missing(self, stream: str, msg: Any) -> None:
        if self._gaps.add(stream, msgconv.stamp_to_ns(msg.header.stamp)) and \
                stream not in self._gaps_warned:
            self._gaps_warned.add(stream)
            gaps = self._gaps.counters[stream]
            self.get_logger().warning(
                f'{stream}: {gaps.missing} message(s) missing in transit (a stamp gap of '
                f'{gaps.last_gap_ns / 1e6:.0f} ms, the nominal interval is '
                f'{gaps.last_nominal_ns / 1e6:.0f} ms); counted in /diagnostics as '
                f'missing_{stream}, warned once; see docs/transport.md (transport profile, '
                'reliable QoS)')

    def _on_image(self, msg: Image) -> None:
        with self._lock:
            self._count_missing('image', msg)
            if self._inbox_frames >= self.node_config.queue_size:
                oldest = next(i for i, item in enumerate(self._inbox) if item[0] == 'image')
                del self._inbox[oldest]
                self._inbox_frames -= 1
                self.dropped += 1
            self._inbox.append(('image', msg, time.monotonic()))
            self._inbox_frames += 1
            self._stats.inputs += 1
            self._lock.notify()

    def _on_sensor(self, kind: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            with self._lock:
                self._count_missing(kind, msg)
                if len(self._inbox) > 100_000:
                    # Nobody drains it: never grow without bound.
                    self._inbox_sweeps -= self._inbox.popleft()[0] == 'points'
                self._inbox.append((kind, msg, 0.0))
                self._inbox_sweeps += kind == 'points'
                self._lock.notify()
        return callback

    def _wake(self) -> None:
        """Wake the worker (a frame's network has finished: poll() returns it)."""
        with self._lock:
            self._lock.notify()

    def _on_camera_info(self, msg: CameraInfo) -> None:
        self._camera_info = msg

    # ------------------------------------------------------------------ worker
    def lookahead_wait_s(self) -> float:
        """Return the wall-clock wait of a frame for its t+1, from the measured interval."""
        c = self.node_config
        return self.enhancer.lookahead_wait_s(c.lookahead_timeout, c.lookahead_factor,
                                              c.lookahead_max)

    def _work(self) -> None:
        while True:
            with self._lock:
                if not (self._inbox or self._updates or self._stop):
                    self._lock.wait(timeout=0.05)
                if self._stop:
                    return
                item = self._inbox.popleft() if self._inbox else None
                if item is not None and item[0] == 'image':
                    self._inbox_frames -= 1
                elif item is not None and item[0] == 'points':
                    self._inbox_sweeps -= 1
                # A frame still in the inbox may be the t+1 that a pending frame waits for.
                frames_queued = self._inbox_frames > 0
                # A newer sweep already waiting: the worker is behind, this one is buffered
                # without its LiDAR-odometry registration (the newer one gives the velocity;
                # FlowFrontEnd.add_sweep registers it all the same once the last is too old).
                sweep_behind = item is not None and item[0] == 'points' and \
                    self._inbox_sweeps > 0
                updates, self._updates = self._updates, {}
            try:
                if updates:
                    self.enhancer.update(**updates)
                if item is not None:
                    kind, msg, arrived = item
                    if kind == 'image':
                        self._feed_frame(msg, arrived)
                    else:
                        self._feed_sensor(kind, msg, register=not sweep_behind)
                wait = None if frames_queued else self.lookahead_wait_s()
                for result in self.enhancer.poll(timeout_s=wait):
                    self._publish(result)
            except SparseEnhanceError as exc:
                self._throttle('worker', f'frame skipped: {exc}')
            except Exception as exc:  # noqa: B902 - the worker must outlive one bad frame
                if not self.context.ok():
                    return  # shut down (Ctrl-C) while publishing
                self.get_logger().error(f'enhancement failed: {exc!r}')

    def _feed_sensor(self, kind: str, msg: Any, *, register: bool = True) -> None:
        try:
            if kind == 'imu':
                s = msgconv.imu_to_sample(msg)
                self.enhancer.add_imu(s.stamp_ns, s.angular_velocity, s.linear_acceleration,
                                      s.orientation_xyzw)
            elif kind == 'points':
                t0 = time.perf_counter()
                points = msgconv.pointcloud2_to_numpy(msg)
                t1 = time.perf_counter()
                self.enhancer.add_sweep(msgconv.stamp_to_ns(msg.header.stamp), points,
                                        register=register)
                self._stages.add('deserialize_points', (t1 - t0) * 1e3)
                self._stages.add('sweep_add', (time.perf_counter() - t1) * 1e3)
            elif kind == 'odometry':
                stamp, linear = msgconv.odometry_to_velocity(msg)
                self.enhancer.add_velocity(stamp, linear)
            else:
                stamp, linear, _ = msgconv.twist_to_velocity(msg)
                self.enhancer.add_velocity(stamp, linear)
        except MessageError as exc:
            self._throttle(f'bad:{kind}', f'{kind} message ignored: {exc}')

    def _feed_frame(self, msg: Image, arrived: float) -> None:
        t0 = time.perf_counter()
        try:
            image = msgconv.image_to_rgb(msg)
        except MessageError as exc:
            self._throttle('bad:image', f'image ignored: {exc}')
            return
        t1 = time.perf_counter()
        self.enhancer.add_frame(msgconv.stamp_to_ns(msg.header.stamp), image,
                                meta=(msg.header.frame_id, arrived))
        self._stages.add('deserialize', (t1 - t0) * 1e3)
        self._stages.add('sync', (time.perf_counter() - t1) * 1e3)
        info = self._camera_info
        if info is not None and (info.width, info.height) == (image.shape[1], image.shape[0]):
            try:
                K_info, _ = msgconv.camera_info_to_K(info)
            except MessageError as exc:  # the frame is enhanced with the calibration anyway
                self._throttle('bad:camera_info', f'camera_info ignored: {exc}')
                return
            if np.abs(K_info - self.enhancer.camera.K).max() > 1.0:
                self._throttle('camera_info', 'camera_info K differs from the calibration by '
                               'more than 1 px; using the calibration')

    def _publish(self, result: Enhanced) -> None:
        frame_id, arrived = result.meta
        stamp = result.stamp_ns
        f = self._factory
        t0 = time.perf_counter()
        image_msg = msgconv.numpy_to_image(result.image, 'rgb8', stamp_ns=stamp,
                                           frame_id=frame_id, factory=f)
        size = (result.image.shape[1], result.image.shape[0])
        info_msg = msgconv.make_camera_info(result.K, size, stamp_ns=stamp, frame_id=frame_id,
                                            factory=f)
        t1 = time.perf_counter()
        self.image_pub.publish(image_msg)   # rclpy serialises in publish()
        self.info_pub.publish(info_msg)
        t2 = time.perf_counter()
        self._stages.add_all(result.timings_ms)
        self._stages.add_all({'serialize': (t1 - t0) * 1e3, 'publish': (t2 - t1) * 1e3})
        if self.config.debug and result.depth is not None:
            self.depth_pub.publish(msgconv.numpy_to_image(
                result.depth.astype(np.float32), '32FC1', stamp_ns=stamp, frame_id=frame_id,
                factory=f))
        if self.config.debug and result.flow is not None:
            self.flow_pub.publish(msgconv.numpy_to_image(
                flow_to_rgb(result.flow), 'rgb8', stamp_ns=stamp, frame_id=frame_id, factory=f))
        with self._lock:
            self._stats.outputs += 1
            self._stats.latencies_ms.append((time.monotonic() - arrived) * 1e3)
            self._stats.coverage = result.flow_coverage
            self.last_fallback = result.fallback
            self.last_network = result.network

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        if now - self._trimmed_at > 10.0:
            self._trimmed_at = now
            release_free_memory()
        with self._lock:
            snap = self._stats.snapshot()
            coverage = self._stats.coverage
            dropped = self.dropped + self.enhancer.counters['dropped']
            counters = dict(self.enhancer.counters)
            fallback = self.last_fallback
            ego = self.enhancer.egomotion_status()
            missing = {f'missing_{s}': str(self._gaps.missing(s))
                       for s in ('image', 'points', 'imu', 'velocity', 'odometry')}
            network = self.last_network
            interval = self.enhancer.frame_interval_s
            wait = self.lookahead_wait_s()
        stages = {f'stage_{k}_ms': f'{v:.2f}' for k, v in self._stages.medians().items()}
        level = DiagnosticStatus.WARN if fallback else DiagnosticStatus.OK
        values = {**{k: f'{v:.2f}' for k, v in snap.items()}, 'dropped_frames': str(dropped),
                  'flow_coverage': f'{coverage:.3f}', 'fallback_state': fallback or 'none',
                  'frames_in': str(counters['frames_in']),
                  'frames_out': str(counters['frames_out']),
                  'fallback_frames': str(counters['fallback_frames']),
                  'missing_neighbour_frames': str(counters['missing_neighbour_frames']),
                  'far_frames_dropped': str(counters['far_frames_dropped']),
                  'feedback_frames': str(counters['feedback_frames']),
                  'feedback': f'{self.config.feedback:.2f}',
                  'feedback_gain': f"{self.enhancer.feedback_state.get('gain', 0.0):.2f}",
                  'feedback_noise': f"{self.enhancer.feedback_state.get('noise', 0.0):.1f}",
                  'fill_search': str(self.config.fill_search).lower(),
                  'fill_searched': f"{self.enhancer.fill_state.get('searched', 0.0):.3f}",
                  'fill_refilled': f"{self.enhancer.fill_state.get('refilled', 0.0):.3f}",
                  'fill_standstill': str(bool(self.enhancer.fill_state.get('standstill'))).lower(),
                  'frame_interval_s': 'unknown' if interval is None else f'{interval:.3f}',
                  'lookahead_wait_s': f'{wait:.3f}',
                  'resets': str(counters['resets']), 'network': network or 'none',
                  'fallback_network': self.enhancer.fallback_network_name,
                  'task': self.config.task,
                  'device': self.enhancer.device, 'block_size': str(self.config.block_size),
                  'num_sweeps': str(self.config.num_sweeps),
                  'egomotion': self.config.egomotion,
                  'velocity_source': ego.get('velocity_source', 'none yet'),
                  'lidar_odometry': ego.get('odometry') or 'off',
                  'lidar_odometry_failures': str(ego.get('odometry_failed', 0)),
                  'lidar_odometry_registered': str(ego.get('odometry_registered', 0)),
                  'lidar_odometry_skipped': str(ego.get('odometry_skipped', 0)),
                  'lidar_odometry_ms': f"{ego.get('odometry_ms', 0.0):.1f}",
                  'lidar_odometry_cpu_ms': f"{ego.get('odometry_cpu_ms', 0.0):.1f}",
                  'lidar_velocity_age_ms': f"{ego.get('lidar_velocity_age_ms', 0.0):.0f}",
                  'refine': self.config.refine,
                  'refine_accepted': f"{ego.get('refine_accepted', 0)}/"
                                     f"{ego.get('refine_fits', 0)}",
                  'refine_deg': f"{ego.get('refine_deg', 0.0):.4f}",
                  **missing, **stages}
        status = DiagnosticStatus(
            level=level, name=f'{self.get_name()}: enhancement', hardware_id='sparse_enhance',
            message=f'single-frame fallback ({fallback})' if fallback else 'full path',
            values=[KeyValue(key=k, value=v) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def destroy_node(self) -> None:
        """Stop the worker thread, then destroy the node."""
        with self._lock:
            self._stop = True
            self._lock.notify()
        self._worker.join(timeout=30.0)
        self.enhancer.close()
        super().destroy_node()


def main(args: 'list[str] | None' = None) -> None:
    """Run enhance_node (``ros2 run sparse_enhance enhance_node --ros-args ...``)."""
    apply_transport_profile()  # before rclpy.init: Fast DDS reads it once per process
    rclpy.init(args=args)
    try:
        node = EnhanceNode()
    except SparseEnhanceError as exc:  # a bad parameter or file: one clear line, no traceback
        rclpy.logging.get_logger(NODE_NAME).fatal(str(exc))
        rclpy.try_shutdown()
        raise SystemExit(1)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
