"""KITTI raw drive -> rosbag2 (MCAP or SQLite 3) conversion, and bag summaries.

The bag follows the topic and frame names of kitti2bag / kitti2mcap and fixes their known
faults (rectified camera_info with D = 0, latched ``/tf_static``, stamps from the sensors'
own timestamps, the body-frame IMU fields, an atomic write). Topics (type, frame):

- ``/kitti/camera_color_left/image_raw`` (sensor_msgs/Image rgb8, camera_color_left) and
  ``/kitti/camera_color_left/camera_info`` (sensor_msgs/CameraInfo).
- ``/kitti/velo/pointcloud`` (sensor_msgs/PointCloud2: x, y, z, intensity float32,
  velo_link).
- ``/kitti/oxts/imu`` (sensor_msgs/Imu, imu_link) and ``/kitti/oxts/gps/vel``
  (geometry_msgs/TwistStamped, imu_link).
- ``/tf`` (tf2_msgs/TFMessage: world -> base_link per OXTS record) and ``/tf_static``
  (base_link -> imu_link -> velo_link -> camera_color_left, offered transient-local so a
  replay latches it).
- With ``degrade``: ``/kitti/camera_color_left/image_<task>_input`` (rgb8) and
  ``.../image_<task>_input/camera_info`` (for SR the 310x93 image and the scaled K and P).

``camera_color_left`` is the optical frame of the rectified colour camera 2 (x right, y down,
z forward): KITTI's ``image_02`` is already rectified, so camera_info carries K and P from
``P_rect_02``, R from ``R_rect_00`` and D = 0 (image_proc then copies instead of
re-rectifying). ``base_link`` is the OXTS unit (``imu_link``, x forward, y left, z up) and
``world`` is the IMU frame of the drive's first OXTS record (KITTI devkit poses).

Stamps (header and bag record time, int ns UTC) come from ``image_02/timestamps.txt``,
``velodyne_points/timestamps.txt`` and ``oxts/timestamps.txt``, with the fallbacks of
:class:`sparse_enhance.data.kitti.KittiDrive`; each topic's stamps must strictly increase.
``/tf_static`` is stamped with the bag's first stamp.

This module uses rosbags (not rclpy): it writes bags on machines without a ROS graph.
"""

import contextlib
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import shutil
import tempfile
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from sparse_enhance.core.geometry import euler_to_matrix
from sparse_enhance.data import degrade as degrade_mod
from sparse_enhance.data import kitti
from sparse_enhance.data.kitti import oxts_body_velocity  # noqa: F401 - re-exported
from sparse_enhance.errors import DataError, SparseEnhanceError
from sparse_enhance.ros import msgconv

TOPIC_IMAGE = '/kitti/camera_color_left/image_raw'
TOPIC_CAMERA_INFO = '/kitti/camera_color_left/camera_info'
TOPIC_POINTS = '/kitti/velo/pointcloud'
TOPIC_IMU = '/kitti/oxts/imu'
TOPIC_GPS_VEL = '/kitti/oxts/gps/vel'
TOPIC_TF = '/tf'
TOPIC_TF_STATIC = '/tf_static'

FRAME_WORLD = 'world'
FRAME_BASE = 'base_link'
FRAME_IMU = 'imu_link'
FRAME_VELO = 'velo_link'
FRAME_CAMERA = 'camera_color_left'

STORAGES = ('mcap', 'sqlite3')
OXTS_100HZ_DIR = 'oxts_100hz'

# OXTS RT3003 datasheet accuracies, used as 1-sigma (REP-145 wants covariances, not zeros):
# roll/pitch 0.03 deg, heading 0.1 deg; gyro bias 0.01 deg/s; accelerometer bias 10 mm/s^2.
_DEG = math.pi / 180.0
ORIENTATION_VARIANCE = ((0.03 * _DEG) ** 2, (0.03 * _DEG) ** 2, (0.1 * _DEG) ** 2)
ANGULAR_VELOCITY_VARIANCE = ((0.01 * _DEG) ** 2,) * 3
LINEAR_ACCELERATION_VARIANCE = (0.01 ** 2,) * 3


def degraded_image_topic(task: str) -> str:
    """Return the topic of the degraded input stream of ``task`` ('sr', 'deblur', 'denoise')."""
    return f'/kitti/camera_color_left/image_{task}_input'


def degraded_camera_info_topic(task: str) -> str:
    """Return the camera_info topic matching :func:`degraded_image_topic`."""
    return degraded_image_topic(task) + '/camera_info'


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag.

    Attributes:
        msgtype: ROS type name, e.g. ``'sensor_msgs/msg/Image'``.
        count: Number of messages.
        durability: Offered QoS durability of the first connection (``'transient_local'``,
            ``'volatile'``, ...) or ``''`` where none was recorded.
    """

    msgtype: str
    count: int
    durability: str = ''


@dataclass(frozen=True)
class BagSummary:
    """What a rosbag2 holds.

    Attributes:
        path: The bag folder.
        storage: ``'mcap'`` or ``'sqlite3'``.
        topics: Topic name -> :class:`TopicSummary`, sorted by name.
        message_count: Messages in all topics.
        start_ns: First record stamp (int ns UTC); 0 for an empty bag.
        end_ns: Last record stamp (int ns UTC); 0 for an empty bag.
        size_bytes: Bytes of all files in the bag folder.
    """

    path: Path
    storage: str
    topics: 'dict[str, TopicSummary]' = field(default_factory=dict)
    message_count: int = 0
    start_ns: int = 0
    end_ns: int = 0
    size_bytes: int = 0

    @property
    def duration_ns(self) -> int:
        """End minus start stamp, int ns."""
        return max(0, self.end_ns - self.start_ns)

    def lines(self) -> 'list[str]':
        """Return a human-readable summary, one line per item (for CLIs to print)."""
        out = [f'bag:      {self.path} ({self.storage}, {self.size_bytes / 1e6:.1f} MB)',
               f'duration: {self.duration_ns / 1e9:.3f} s, {self.message_count} messages']
        width = max((len(name) for name in self.topics), default=0)
        for name, topic in self.topics.items():
            latched = ' (transient_local)' if topic.durability == 'transient_local' else ''
            out.append(f'  {name:<{width}}  {topic.count:6d}  {topic.msgtype}{latched}')
        return out


def summarize_bag(path: 'Path | str') -> BagSummary:
    """Summarise a rosbag2 folder from its metadata.

    Args:
        path: The bag folder (holds ``metadata.yaml``).

    Returns:
        The :class:`BagSummary`.

    Raises:
        DataError: The folder is not a readable rosbag2.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    path = Path(path)
    try:
        with Reader(path) as reader:
            topics: 'dict[str, TopicSummary]' = {}
            for name in sorted(reader.topics):
                info = reader.topics[name]
                profiles = info.connections[0].ext.offered_qos_profiles if info.connections \
                    else []
                durability = profiles[0].durability.name.lower() if profiles else ''
                topics[name] = TopicSummary(str(info.msgtype), int(info.msgcount), durability)
            count = int(reader.message_count)
            start = int(reader.start_time) if count else 0
            end = int(reader.end_time) - 1 if count else 0
    except (ReaderError, OSError) as exc:
        raise DataError(path, f'not a readable rosbag2: {exc}') from None
    files = [p for p in path.rglob('*') if p.is_file()]
    storage = 'mcap' if any(p.suffix == '.mcap' for p in files) else 'sqlite3'
    size = sum(p.stat().st_size for p in files)
    return BagSummary(path, storage, topics, count, start, end, size)


# --------------------------------------------------------------------------- OXTS -> messages

def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return the OXTS orientation ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (KITTI devkit).

    Args:
        roll: rad, positive = left side up.
        pitch: rad, positive = front down.
        yaw: rad, 0 = east, positive = counter-clockwise.

    Returns:
        3x3 float64 rotation of the IMU frame (x forward, y left, z up) in the local
        east-north-up frame, as REP-145 wants for ``Imu.orientation``.
    """
    return euler_to_matrix(roll, pitch, yaw)


def oxts_to_imu_sample(record: kitti.OxtsRecord, stamp_ns: int) -> msgconv.ImuSample:
    """Turn an OXTS record into an IMU reading in ``imu_link``.

    KITTI's dataformat defines two triads: ``ax, ay, az`` / ``wx, wy, wz`` "in direction of
    vehicle front / left / top" -- the body frame, which tilts with the car and is
    ``imu_link`` -- and ``af, al, au`` / ``wf, wl, wu``, whose forward/left axes are
    "parallel to earth-surface" (a level, heading-aligned frame). An ``Imu`` message is in the
    sensor's own frame, so the body triads are used (kitti2bag's af/al/au ignores roll and
    pitch). The real drives confirm it: on 2011_09_26_0052 ``ax - af`` equals ``-g sin(pitch)``
    and ``ay - al`` equals ``g cos(pitch) sin(roll)`` (correlation 0.99), i.e. only the body
    triad carries the tilted gravity.

    Args:
        record: One OXTS record.
        stamp_ns: Its stamp, int ns UTC.

    Returns:
        Angular velocity (rad/s) and specific force (m/s^2, gravity included) in imu_link,
        and the orientation quaternion of ``Rz(yaw) Ry(pitch) Rx(roll)`` (ENU reference).
    """
    rotation = rpy_to_matrix(record.roll, record.pitch, record.yaw)
    return msgconv.ImuSample(
        int(stamp_ns), np.array([record.wx, record.wy, record.wz]),
        np.array([record.ax, record.ay, record.az]),
        msgconv.matrix_to_quaternion_xyzw(rotation))


# --------------------------------------------------------------------------- conversion

def offered_qos(durability: str) -> Any:
    """Return the rosbags QoS a bag offers a topic with: reliable, 'volatile' or 'transient_local'.

    Args:
        durability: ``'transient_local'`` (latched: keep last 1) or ``'volatile'`` (keep last
            10).

    Returns:
        A ``rosbags.interfaces.Qos``.
    """
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    latched = durability == 'transient_local'
    return Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False)


def _stamp_file(drive: kitti.KittiDrive, sensor: str) -> Path:
    """Return the timestamps file a sensor's stamps came from (for error messages)."""
    own = drive.drive_dir / sensor / 'timestamps.txt'
    return own if own.is_file() else drive.drive_dir / 'oxts' / 'timestamps.txt'


def _check_increasing(stamps_ns: np.ndarray, path: Path) -> None:
    steps = np.diff(np.asarray(stamps_ns, dtype=np.int64))
    if steps.size and steps.min() <= 0:
        line = int(np.argmax(steps <= 0)) + 2
        raise DataError(path, f'timestamps do not strictly increase (line {line})')


def _unique_sibling(path: Path) -> Path:
    return Path(tempfile.mkdtemp(prefix=f'.{path.name}.', suffix='.partial', dir=path.parent))


@contextlib.contextmanager
def staged_bag(out_bag: 'Path | str', *, force: bool = False) -> Iterator[Path]:
    """Give the path to write a new bag at; move the bag to ``out_bag`` when the block ends.

    The bag is written as ``<hidden temporary sibling>/<out_bag's name>``, so its data file
    is named as ``convert`` names it (``NAME.mcap``, ``NAME.db3``; rosbag2 names it after the
    folder), and renamed into place only when the block ends without an exception; on one,
    nothing is left behind.

    Args:
        out_bag: The bag folder to create.
        force: Replace an existing ``out_bag`` (only once the new bag is complete).

    Yields:
        The path to open the rosbags ``Writer`` at (it must not exist yet).

    Raises:
        DataError: ``out_bag`` exists and ``force`` is not set.
    """
    out_bag = Path(out_bag)
    if (out_bag.exists() or out_bag.is_symlink()) and not force:
        raise DataError(out_bag, 'already exists (use --force to replace it)')
    out_bag.parent.mkdir(parents=True, exist_ok=True)
    staging = _unique_sibling(out_bag)
    try:
        yield staging / out_bag.name
        if out_bag.exists() or out_bag.is_symlink():
            os.rename(out_bag, staging / 'replaced')
        os.rename(staging / out_bag.name, out_bag)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def convert_drive(drive_dir: 'Path | str', out_bag: 'Path | str', *, storage: str = 'mcap',
                  degrade: Sequence[str] = (), seed: int = 0, frames: 'int | None' = None,
                  force: bool = False, progress: bool = True) -> BagSummary:
    """Convert a KITTI raw drive (real or synthetic) into a rosbag2.

    The bag is written into a hidden temporary sibling of ``out_bag`` and renamed into place
    at the end, so a failure leaves no partial bag. A synthetic drive's ``oxts_100hz/`` stream
    (if present) feeds ``/kitti/oxts/imu`` at 100 Hz instead of the 10 Hz ``oxts/``; every
    other OXTS topic stays at the frame rate.

    Args:
        drive_dir: The drive folder (calibration files in it or in its parent).
        out_bag: The bag folder to create.
        storage: ``'mcap'`` (default) or ``'sqlite3'``.
        degrade: Tasks ('sr', 'deblur', 'denoise') whose degraded input stream and camera_info
            are also written; frame i uses ``np.random.default_rng(seed + i)``.
        seed: Base seed of the degradations.
        frames: Convert only the first ``frames`` frames; None = all.
        force: Replace an existing ``out_bag``.
        progress: Show a tqdm progress bar on stderr.

    Returns:
        The :class:`BagSummary` of the new bag.

    Raises:
        DataError: A missing or corrupt input file (named), non-increasing stamps, an
            existing ``out_bag`` without ``force``, or a failure while writing.
        ConfigError: Unknown storage or task, or ``frames < 1``.
    """
    tasks = _checked_tasks(storage, degrade, frames)
    out_bag = Path(out_bag)
    if (out_bag.exists() or out_bag.is_symlink()) and not force:
        raise DataError(out_bag, 'already exists (use --force to replace it)')
    streams = _read_streams(kitti.KittiDrive(Path(drive_dir)), frames)
    try:
        with staged_bag(out_bag, force=force) as tmp_bag:
            _write_bag(tmp_bag, storage, streams, tasks, seed, progress)
    except SparseEnhanceError:
        raise
    except Exception as exc:
        # Whatever fails while writing (disk full, a rosbags error) surfaces as one DataError.
        raise DataError(out_bag, f'writing the bag failed: {type(exc).__name__}: {exc}') \
            from exc
    return summarize_bag(out_bag)


def _checked_tasks(storage: str, degrade: Sequence[str], frames: 'int | None') -> list[str]:
    """Return the degradation tasks, once each; ConfigError on a bad option."""
    from sparse_enhance.errors import ConfigError

    if storage not in STORAGES:
        raise ConfigError(f'storage must be one of {STORAGES}, got {storage!r}')
    tasks = list(dict.fromkeys(degrade))
    for task in tasks:
        if task not in degrade_mod.TASKS:
            raise ConfigError(f'unknown degradation {task!r} (choose from {degrade_mod.TASKS})')
    if frames is not None and frames < 1:
        raise ConfigError(f'frames must be >= 1, got {frames}')
    return tasks


@dataclass
class _Streams:
    """A drive's streams cut to the converted frames, stamps checked (int ns)."""

    drive: kitti.KittiDrive
    count: int
    camera_ns: np.ndarray
    velo_ns: np.ndarray
    oxts_ns: np.ndarray
    records: list
    poses: np.ndarray           # (count, 4, 4) world <- base_link (IMU)
    imu_ns: np.ndarray
    imu_records: list
    first_ns: int


def _read_streams(drive: kitti.KittiDrive, frames: 'int | None') -> _Streams:
    """Read the stamps, OXTS records and poses of the first ``frames`` frames (None: all)."""
    count = drive.num_frames if frames is None else min(frames, drive.num_frames)
    camera_ns = drive.camera_stamps_ns[:count]
    velo_ns = drive.velodyne_stamps_ns[:count]
    oxts_ns = drive.oxts_stamps_ns[:count]
    _check_increasing(camera_ns, _stamp_file(drive, 'image_02'))
    _check_increasing(velo_ns, _stamp_file(drive, 'velodyne_points'))
    _check_increasing(oxts_ns, _stamp_file(drive, 'oxts'))
    records = drive.oxts_records[:count]
    poses = kitti.oxts_poses(records)

    imu_dir = drive.drive_dir / OXTS_100HZ_DIR
    if imu_dir.is_dir():
        imu_ns, imu_records = kitti.read_oxts_dir(imu_dir)
        _check_increasing(imu_ns, imu_dir / 'timestamps.txt')
        last = max(camera_ns[-1], velo_ns[-1], oxts_ns[-1])
        keep = int(np.searchsorted(imu_ns, last, side='right'))
        imu_ns, imu_records = imu_ns[:keep], imu_records[:keep]
    else:
        imu_ns, imu_records = oxts_ns, records
    first_ns = int(min(camera_ns[0], velo_ns[0], oxts_ns[0],
                       imu_ns[0] if len(imu_ns) else oxts_ns[0]))
    return _Streams(drive, count, camera_ns, velo_ns, oxts_ns, records, poses, imu_ns,
                    imu_records, first_ns)


def _write_bag(tmp_bag: Path, storage: str, streams: _Streams, tasks: list[str], seed: int,
               progress: bool) -> None:
    """Write every topic of the drive into a new bag at ``tmp_bag``, frame by frame."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from tqdm import tqdm

    writer = Writer(tmp_bag, version=9, storage_plugin=StoragePlugin[storage.upper()])
    writer.open()
    try:
        out = _DriveWriter(writer, streams, tasks, seed)
        out.write_static_tf()
        for i in tqdm(range(streams.count), desc='convert', unit='frame', disable=not progress):
            out.write_camera(i)
            out.write_points(i)
            out.write_imu(i)
            out.write_oxts(i)
    finally:
        writer.close()


class _DriveWriter:
    """The bag's topics (connections created in a fixed order) and one writer per stream.

    Args:
        writer: An open rosbags ``Writer``.
        streams: The drive's streams.
        tasks: Degradation tasks with an input stream of their own.
        seed: Base seed of the degradations (frame i: ``seed + i``).
    """

    def __init__(self, writer: Any, streams: _Streams, tasks: list[str], seed: int) -> None:
        from rosbags.typesys import get_typestore, Stores

        self._writer = writer
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self.factory = msgconv.RosbagsFactory(self._typestore)
        self.streams = streams
        self.tasks = tasks
        self.seed = seed
        self.imu_start = 0
        calib = streams.drive.calib
        self.K_lr = {task: degrade_mod.degraded_intrinsics(calib.K, task) for task in tasks}
        # The SR resize maps pixels by the affine A (K' = A K), which applies to P alike.
        self.P_lr = {task: degrade_mod.degraded_intrinsics(np.eye(3), task) @ calib.P_rect_02
                     for task in tasks}
        self.tf_static = self._topic(TOPIC_TF_STATIC, 'tf2_msgs/msg/TFMessage',
                                     'transient_local')
        self.tf = self._topic(TOPIC_TF, 'tf2_msgs/msg/TFMessage')
        self.image = self._topic(TOPIC_IMAGE, 'sensor_msgs/msg/Image')
        self.info = self._topic(TOPIC_CAMERA_INFO, 'sensor_msgs/msg/CameraInfo')
        self.points = self._topic(TOPIC_POINTS, 'sensor_msgs/msg/PointCloud2')
        self.imu = self._topic(TOPIC_IMU, 'sensor_msgs/msg/Imu')
        self.vel = self._topic(TOPIC_GPS_VEL, 'geometry_msgs/msg/TwistStamped')
        self.degraded = {task: (self._topic(degraded_image_topic(task), 'sensor_msgs/msg/Image'),
                                self._topic(degraded_camera_info_topic(task),
                                            'sensor_msgs/msg/CameraInfo'))
                         for task in tasks}

    def _topic(self, topic: str, msgtype: str,
               durability: str = 'volatile') -> Callable[[Any, int], None]:
        conn = self._writer.add_connection(topic, msgtype, typestore=self._typestore,
                                           offered_qos_profiles=[offered_qos(durability)])

        def write(msg: Any, stamp_ns: int) -> None:
            self._writer.write(conn, int(stamp_ns), self._typestore.serialize_cdr(msg, msgtype))
        return write

    def write_static_tf(self) -> None:
        """Write base_link -> imu_link -> velo_link -> camera_color_left once, latched."""
        calib, first_ns, factory = self.streams.drive.calib, self.streams.first_ns, self.factory
        static = [
            (FRAME_BASE, FRAME_IMU, np.eye(4)),
            (FRAME_IMU, FRAME_VELO, np.linalg.inv(calib.T_velo_imu)),
            (FRAME_VELO, FRAME_CAMERA, np.linalg.inv(calib.T_cam2_velo)),
        ]
        self.tf_static(msgconv.make_tf_message(
            [msgconv.make_transform_stamped(T, stamp_ns=first_ns, parent_frame=parent,
                                            child_frame=child, factory=factory)
             for parent, child, T in static], factory), first_ns)

    def write_camera(self, i: int) -> None:
        """Write frame i's image and camera_info, and each task's degraded pair."""
        drive, calib, factory = self.streams.drive, self.streams.drive.calib, self.factory
        stamp_ns = self.streams.camera_ns[i]
        image = drive.image(i)
        self.image(msgconv.numpy_to_image(image, 'rgb8', stamp_ns=stamp_ns,
                                          frame_id=FRAME_CAMERA, factory=factory), stamp_ns)
        self.info(msgconv.make_camera_info(
            calib.K, calib.image_size, stamp_ns=stamp_ns, frame_id=FRAME_CAMERA,
            factory=factory, P=calib.P_rect_02, R=calib.R_rect_00), stamp_ns)
        for task in self.tasks:
            low = degrade_mod.degrade(image, task, rng=np.random.default_rng(self.seed + i))
            write_low, write_low_info = self.degraded[task]
            write_low(msgconv.numpy_to_image(low, 'rgb8', stamp_ns=stamp_ns,
                                             frame_id=FRAME_CAMERA, factory=factory), stamp_ns)
            write_low_info(msgconv.make_camera_info(
                self.K_lr[task], (low.shape[1], low.shape[0]), stamp_ns=stamp_ns,
                frame_id=FRAME_CAMERA, factory=factory, P=self.P_lr[task],
                R=calib.R_rect_00), stamp_ns)

    def write_points(self, i: int) -> None:
        """Write sweep i as a PointCloud2 (x, y, z, intensity) in velo_link."""
        stamp_ns = self.streams.velo_ns[i]
        self.points(msgconv.numpy_to_pointcloud2(
            self.streams.drive.scan(i), ('x', 'y', 'z', 'intensity'), stamp_ns=stamp_ns,
            frame_id=FRAME_VELO, factory=self.factory), stamp_ns)

    def write_imu(self, i: int) -> None:
        """Write the IMU samples up to OXTS frame i's stamp (the last frame: all the rest)."""
        s = self.streams
        imu_end = len(s.imu_ns) if i == s.count - 1 else int(
            np.searchsorted(s.imu_ns, s.oxts_ns[i], side='right'))
        for j in range(self.imu_start, imu_end):
            self.imu(msgconv.sample_to_imu(
                oxts_to_imu_sample(s.imu_records[j], s.imu_ns[j]), frame_id=FRAME_IMU,
                factory=self.factory, orientation_covariance=ORIENTATION_VARIANCE,
                angular_velocity_covariance=ANGULAR_VELOCITY_VARIANCE,
                linear_acceleration_covariance=LINEAR_ACCELERATION_VARIANCE), s.imu_ns[j])
        self.imu_start = max(self.imu_start, imu_end)

    def write_oxts(self, i: int) -> None:
        """Write OXTS frame i's body velocity and its world -> base_link pose (/tf)."""
        stamp_ns, factory = self.streams.oxts_ns[i], self.factory
        linear, angular = oxts_body_velocity(self.streams.records[i])
        self.vel(msgconv.make_twist_stamped(linear, angular, stamp_ns=stamp_ns,
                                            frame_id=FRAME_IMU, factory=factory), stamp_ns)
        self.tf(msgconv.make_tf_message([msgconv.make_transform_stamped(
            self.streams.poses[i], stamp_ns=stamp_ns, parent_frame=FRAME_WORLD,
            child_frame=FRAME_BASE, factory=factory)], factory), stamp_ns)


def iter_bag_messages(path: 'Path | str', topics: 'Iterable[str] | None' = None) -> Iterable:
    """Yield ``(topic, msgtype, stamp_ns, message)`` from a bag in record-time order.

    Messages are rosbags objects (read them with :mod:`sparse_enhance.ros.msgconv`).

    Args:
        path: The bag folder.
        topics: Topics to read; None = all.

    Yields:
        ``(topic, msgtype, stamp_ns, message)``.

    Raises:
        DataError: The bag cannot be read.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.typesys import get_typestore, Stores

    path = Path(path)
    wanted = None if topics is None else set(topics)
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for conn, stamp_ns, raw in reader.messages(connections=connections):
                yield conn.topic, conn.msgtype, int(stamp_ns), reader.deserialize(raw,
                                                                                  conn.msgtype)
    except (AnyReaderError, ReaderError, OSError) as exc:
        raise DataError(path, f'cannot read bag: {exc}') from None
