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
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    from tqdm import tqdm

    from sparse_enhance.errors import ConfigError

    if storage not in STORAGES:
        raise ConfigError(f'storage must be one of {STORAGES}, got {storage!r}')
    tasks = list(dict.fromkeys(degrade))
    for task in tasks:
        if task not in degrade_mod.TASKS:
            raise ConfigError(f'unknown degradation {task!r} (choose from {degrade_mod.TASKS})')
    if frames is not None and frames < 1:
        raise ConfigError(f'frames must be >= 1, got {frames}')
    out_bag = Path(out_bag)
    if (out_bag.exists() or out_bag.is_symlink()) and not force:
        raise DataError(out_bag, 'already exists (use --force to replace it)')

    drive = kitti.KittiDrive(Path(drive_dir))
    count = drive.num_frames if frames is None else min(frames, drive.num_frames)
    calib = drive.calib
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

    typestore = get_typestore(Stores.ROS2_JAZZY)
    factory = msgconv.RosbagsFactory(typestore)
    K_lr = {task: degrade_mod.degraded_intrinsics(calib.K, task) for task in tasks}
    # The SR resize maps pixels by the affine A (K' = A K), which applies to P alike.
    P_lr = {task: degrade_mod.degraded_intrinsics(np.eye(3), task) @ calib.P_rect_02
            for task in tasks}

    out_bag.parent.mkdir(parents=True, exist_ok=True)
    staging = _unique_sibling(out_bag)
    tmp_bag = staging / out_bag.name
    try:
        writer = Writer(tmp_bag, version=9, storage_plugin=StoragePlugin[storage.upper()])
        writer.open()
        try:
            def connection(topic: str, msgtype: str, durability: str = 'volatile') -> Any:
                return writer.add_connection(topic, msgtype, typestore=typestore,
                                             offered_qos_profiles=[offered_qos(durability)])

            def writer_for(topic: str, msgtype: str,
                           durability: str = 'volatile') -> Callable[[Any, int], None]:
                conn = connection(topic, msgtype, durability)

                def write(msg: Any, stamp_ns: int) -> None:
                    writer.write(conn, int(stamp_ns), typestore.serialize_cdr(msg, msgtype))
                return write

            write_tf_static = writer_for(TOPIC_TF_STATIC, 'tf2_msgs/msg/TFMessage',
                                         'transient_local')
            write_tf = writer_for(TOPIC_TF, 'tf2_msgs/msg/TFMessage')
            write_image = writer_for(TOPIC_IMAGE, 'sensor_msgs/msg/Image')
            write_info = writer_for(TOPIC_CAMERA_INFO, 'sensor_msgs/msg/CameraInfo')
            write_points = writer_for(TOPIC_POINTS, 'sensor_msgs/msg/PointCloud2')
            write_imu = writer_for(TOPIC_IMU, 'sensor_msgs/msg/Imu')
            write_vel = writer_for(TOPIC_GPS_VEL, 'geometry_msgs/msg/TwistStamped')
            write_degraded = {task: (writer_for(degraded_image_topic(task),
                                                'sensor_msgs/msg/Image'),
                                     writer_for(degraded_camera_info_topic(task),
                                                'sensor_msgs/msg/CameraInfo'))
                              for task in tasks}

            static = [
                (FRAME_BASE, FRAME_IMU, np.eye(4)),
                (FRAME_IMU, FRAME_VELO, np.linalg.inv(calib.T_velo_imu)),
                (FRAME_VELO, FRAME_CAMERA, np.linalg.inv(calib.T_cam2_velo)),
            ]
            write_tf_static(msgconv.make_tf_message(
                [msgconv.make_transform_stamped(T, stamp_ns=first_ns, parent_frame=parent,
                                                child_frame=child, factory=factory)
                 for parent, child, T in static], factory), first_ns)

            imu_start = 0
            for i in tqdm(range(count), desc='convert', unit='frame', disable=not progress):
                image = drive.image(i)
                write_image(msgconv.numpy_to_image(image, 'rgb8', stamp_ns=camera_ns[i],
                                                   frame_id=FRAME_CAMERA, factory=factory),
                            camera_ns[i])
                write_info(msgconv.make_camera_info(
                    calib.K, calib.image_size, stamp_ns=camera_ns[i], frame_id=FRAME_CAMERA,
                    factory=factory, P=calib.P_rect_02, R=calib.R_rect_00), camera_ns[i])
                for task in tasks:
                    low = degrade_mod.degrade(image, task, rng=np.random.default_rng(seed + i))
                    write_low, write_low_info = write_degraded[task]
                    write_low(msgconv.numpy_to_image(low, 'rgb8', stamp_ns=camera_ns[i],
                                                     frame_id=FRAME_CAMERA, factory=factory),
                              camera_ns[i])
                    write_low_info(msgconv.make_camera_info(
                        K_lr[task], (low.shape[1], low.shape[0]), stamp_ns=camera_ns[i],
                        frame_id=FRAME_CAMERA, factory=factory, P=P_lr[task],
                        R=calib.R_rect_00), camera_ns[i])
                write_points(msgconv.numpy_to_pointcloud2(
                    drive.scan(i), ('x', 'y', 'z', 'intensity'), stamp_ns=velo_ns[i],
                    frame_id=FRAME_VELO, factory=factory), velo_ns[i])
                imu_end = len(imu_ns) if i == count - 1 else int(
                    np.searchsorted(imu_ns, oxts_ns[i], side='right'))
                for j in range(imu_start, imu_end):
                    write_imu(msgconv.sample_to_imu(
                        oxts_to_imu_sample(imu_records[j], imu_ns[j]), frame_id=FRAME_IMU,
                        factory=factory, orientation_covariance=ORIENTATION_VARIANCE,
                        angular_velocity_covariance=ANGULAR_VELOCITY_VARIANCE,
                        linear_acceleration_covariance=LINEAR_ACCELERATION_VARIANCE),
                        imu_ns[j])
                imu_start = max(imu_start, imu_end)
                linear, angular = oxts_body_velocity(records[i])
                write_vel(msgconv.make_twist_stamped(linear, angular, stamp_ns=oxts_ns[i],
                                                     frame_id=FRAME_IMU, factory=factory),
                          oxts_ns[i])
                write_tf(msgconv.make_tf_message([msgconv.make_transform_stamped(
                    poses[i], stamp_ns=oxts_ns[i], parent_frame=FRAME_WORLD,
                    child_frame=FRAME_BASE, factory=factory)], factory), oxts_ns[i])
        finally:
            writer.close()
        if out_bag.exists() or out_bag.is_symlink():
            os.rename(out_bag, staging / 'replaced')
        os.rename(tmp_bag, out_bag)
    except SparseEnhanceError:
        raise
    except Exception as exc:
        # Whatever fails while writing (disk full, a rosbags error) surfaces as one DataError.
        raise DataError(out_bag, f'writing the bag failed: {type(exc).__name__}: {exc}') \
            from exc
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return summarize_bag(out_bag)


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
