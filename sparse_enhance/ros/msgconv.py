"""Conversions between numpy arrays and ROS 2 messages, for rclpy and rosbags messages alike.

Readers duck-type on the message's attributes, so they accept an rclpy message
(``sensor_msgs.msg.Image``), a rosbags message object (from
``rosbags.typesys.get_typestore(Stores.ROS2_JAZZY)``) or anything shaped like one. Byte
buffers are wrapped with ``np.frombuffer`` whenever the message holds ``bytes``,
``array.array`` or a numpy array, so reading copies nothing unless a byte swap, a channel
reorder or a dtype change is needed; arrays returned by a reader may therefore share memory
with the message.

Writers build messages through a small factory, :class:`RclpyFactory` or
:class:`RosbagsFactory`, with the same interface, so one function produces either flavour.

Malformed messages raise :class:`sparse_enhance.errors.MessageError` with the reason.
"""

import array
from dataclasses import dataclass
import importlib
from typing import Any, Protocol, Sequence

import numpy as np

from sparse_enhance.core.geometry import quaternion_to_matrix, quaternion_xyzw_from_matrix
from sparse_enhance.errors import MessageError

__all__ = [
    'IMAGE_ENCODINGS', 'MAX_ACCELERATION_M_S2', 'MAX_ANGULAR_VELOCITY_RAD_S', 'MAX_SPEED_M_S',
    'POINTFIELD_DTYPES', 'RGB_ENCODINGS', 'ImuSample', 'MessageFactory', 'RclpyFactory',
    'RosbagsFactory', 'camera_info_to_K', 'image_to_numpy', 'image_to_rgb',
    'imu_to_sample', 'make_camera_info', 'make_header', 'make_tf_message',
    'make_transform_stamped', 'make_twist_stamped', 'matrix_to_quaternion_xyzw',
    'ns_to_stamp', 'numpy_to_image', 'numpy_to_pointcloud2', 'pointcloud2_to_numpy',
    'quaternion_xyzw_to_matrix', 'sample_to_imu', 'stamp_to_ns', 'transform_to_matrix',
    'twist_to_velocity',
]

_NS_PER_S = 1_000_000_000

# Encoding -> (little-endian numpy dtype, channels), as in sensor_msgs/image_encodings.hpp.
IMAGE_ENCODINGS: 'dict[str, tuple[np.dtype, int]]' = {
    'rgb8': (np.dtype('u1'), 3),
    'bgr8': (np.dtype('u1'), 3),
    'rgba8': (np.dtype('u1'), 4),
    'bgra8': (np.dtype('u1'), 4),
    'mono8': (np.dtype('u1'), 1),
    'mono16': (np.dtype('<u2'), 1),
    '32FC1': (np.dtype('<f4'), 1),
}

# sensor_msgs/PointField datatype constant -> little-endian numpy dtype.
POINTFIELD_DTYPES: 'dict[int, np.dtype]' = {
    1: np.dtype('i1'),   # INT8
    2: np.dtype('u1'),   # UINT8
    3: np.dtype('<i2'),  # INT16
    4: np.dtype('<u2'),  # UINT16
    5: np.dtype('<i4'),  # INT32
    6: np.dtype('<u4'),  # UINT32
    7: np.dtype('<f4'),  # FLOAT32
    8: np.dtype('<f8'),  # FLOAT64
}
_FLOAT32 = 7
#: The encodings :func:`image_to_rgb` converts.
RGB_ENCODINGS = ('rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8')

# Plausibility limits: a reading beyond them is a broken message, not a motion.
#: Largest angular velocity accepted, rad/s (a +-2000 deg/s gyro saturates at 35).
MAX_ANGULAR_VELOCITY_RAD_S = 100.0
#: Largest specific force accepted, m/s^2 (100 g).
MAX_ACCELERATION_M_S2 = 1000.0
#: Largest linear speed accepted, m/s (the speed of sound).
MAX_SPEED_M_S = 343.0


# --------------------------------------------------------------------------- factories

class MessageFactory(Protocol):
    """Builds messages of one flavour (rclpy or rosbags) from ROS type names and fields."""

    def make(self, msgtype: str, **fields: Any) -> Any:
        """Build a message of ``msgtype`` (e.g. ``'sensor_msgs/msg/Image'``) from all fields."""

    def uint8_sequence(self, data: np.ndarray) -> Any:
        """Wrap a contiguous uint8 array as this flavour's ``uint8[]`` field value."""

    def float64_sequence(self, values: 'np.ndarray | Sequence[float]') -> Any:
        """Wrap values as this flavour's unbounded ``float64[]`` field value."""


class RclpyFactory:
    """Builds rclpy messages (``sensor_msgs.msg.Image`` and friends).

    ``uint8[]`` fields are given as ``array.array('B')``: rclpy accepts those without checking
    every element, which would cost seconds per image otherwise.
    """

    def __init__(self) -> None:
        """Create a factory; message classes are imported on first use."""
        self._classes: 'dict[str, type]' = {}

    def message_class(self, msgtype: str) -> type:
        """Return the rclpy class of ``msgtype`` (``'pkg/msg/Name'``).

        Raises:
            MessageError: The type name is malformed or its package is not installed.
        """
        cls = self._classes.get(msgtype)
        if cls is None:
            try:
                pkg, kind, name = msgtype.split('/')
                cls = getattr(importlib.import_module(f'{pkg}.{kind}'), name)
            except (ValueError, ImportError, AttributeError) as exc:
                raise MessageError(f'no rclpy message class for {msgtype!r}: {exc}') from exc
            self._classes[msgtype] = cls
        return cls

    def make(self, msgtype: str, **fields: Any) -> Any:
        """Build an rclpy message of ``msgtype`` from keyword fields."""
        return self.message_class(msgtype)(**fields)

    def uint8_sequence(self, data: np.ndarray) -> 'array.array':
        """Return ``data``'s bytes as ``array.array('B')`` (one copy)."""
        out = array.array('B')
        out.frombytes(np.ascontiguousarray(data).view(np.uint8).data)
        return out

    def float64_sequence(self, values: 'np.ndarray | Sequence[float]') -> 'array.array':
        """Return ``values`` as ``array.array('d')``."""
        return array.array('d', np.asarray(values, dtype=np.float64).ravel().tolist())


class RosbagsFactory:
    """Builds rosbags message objects from a typestore.

    Args:
        typestore: e.g. ``rosbags.typesys.get_typestore(Stores.ROS2_JAZZY)``.
    """

    def __init__(self, typestore: Any) -> None:
        """Bind the factory to ``typestore``."""
        self.typestore = typestore

    def message_class(self, msgtype: str) -> type:
        """Return the rosbags class of ``msgtype`` (``'pkg/msg/Name'``).

        Raises:
            MessageError: The typestore does not know the type.
        """
        try:
            return self.typestore.types[msgtype]
        except KeyError:
            raise MessageError(f'typestore has no message type {msgtype!r}') from None

    def make(self, msgtype: str, **fields: Any) -> Any:
        """Build a rosbags message of ``msgtype`` from keyword fields (all fields required)."""
        return self.message_class(msgtype)(**fields)

    def uint8_sequence(self, data: np.ndarray) -> np.ndarray:
        """Return ``data`` viewed as a flat uint8 array.

        No copy is made when ``data`` is contiguous, so the message shares memory with the
        caller's array: do not modify the array while the message is in use.
        """
        return np.ascontiguousarray(data).reshape(-1).view(np.uint8)

    def float64_sequence(self, values: 'np.ndarray | Sequence[float]') -> np.ndarray:
        """Return ``values`` as a flat float64 array."""
        return np.asarray(values, dtype=np.float64).ravel().copy()


# --------------------------------------------------------------------------- helpers

def _rows_buffer(data: Any, what: str, step_name: str, step: int, height: int) -> np.ndarray:
    """Return the uint8 buffer of a message whose data must hold ``height`` rows of ``step``."""
    buf = _buffer(data, what)
    if buf.size < step * height:
        raise MessageError(f'{what} data has {buf.size} bytes, expected {step_name} * height = '
                           f'{step} * {height} = {step * height}')
    return buf


def _buffer(data: Any, what: str) -> np.ndarray:
    """Return a flat uint8 view of a message's byte field (bytes, array.array, ndarray, list)."""
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise MessageError(f'{what}: data has dtype {data.dtype}, expected uint8')
        return data.reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview, array.array)):
        return np.frombuffer(data, dtype=np.uint8)
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise MessageError(f'{what}: data is not a byte sequence ({type(data).__name__})') from exc


def _native(values: np.ndarray) -> np.ndarray:
    """Return ``values`` in native byte order (a copy only when it is not native)."""
    if values.dtype.isnative:
        return values
    return values.astype(values.dtype.newbyteorder('='))


def stamp_to_ns(stamp: Any) -> int:
    """Convert a ``builtin_interfaces/Time`` (``sec``, ``nanosec``) to int nanoseconds.

    Args:
        stamp: A Time message of either flavour.

    Returns:
        Nanoseconds since the epoch (UTC), an int.
    """
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int, factory: MessageFactory) -> Any:
    """Convert int nanoseconds to a ``builtin_interfaces/Time`` of the factory's flavour.

    Args:
        stamp_ns: Nanoseconds since the epoch; ``0 <= stamp_ns < 2**31 s``.
        factory: Message factory.

    Returns:
        The Time message.

    Raises:
        MessageError: The stamp does not fit Time's int32 seconds (or is negative).
    """
    stamp_ns = int(stamp_ns)
    sec, nanosec = divmod(stamp_ns, _NS_PER_S)
    if not 0 <= sec < 2**31:
        raise MessageError(f'stamp {stamp_ns} ns is outside builtin_interfaces/Time')
    return factory.make('builtin_interfaces/msg/Time', sec=sec, nanosec=nanosec)


def make_header(stamp_ns: int, frame_id: str, factory: MessageFactory) -> Any:
    """Build a ``std_msgs/Header``.

    Args:
        stamp_ns: Stamp in int nanoseconds (UTC).
        frame_id: The tf frame of the data.
        factory: Message factory.

    Returns:
        The Header message.
    """
    return factory.make('std_msgs/msg/Header', stamp=ns_to_stamp(stamp_ns, factory),
                        frame_id=frame_id)


# --------------------------------------------------------------------------- Image

def image_to_numpy(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/Image`` into an array, honouring ``step`` and ``is_bigendian``.

    Args:
        msg: Image message with encoding in :data:`IMAGE_ENCODINGS`.

    Returns:
        ``H x W`` (one channel) or ``H x W x C`` array of the encoding's dtype (uint8, uint16
        or float32, native byte order), channels in the encoded order (bgr8 stays BGR). It may
        be a read-only view of the message's buffer.

    Raises:
        MessageError: Unknown encoding, a zero width or height, ``step`` shorter than a row,
            or too little data.
    """
    encoding = str(msg.encoding)
    if encoding not in IMAGE_ENCODINGS:
        raise MessageError(f'unsupported image encoding {encoding!r} '
                           f'(supported: {", ".join(IMAGE_ENCODINGS)})')
    dtype, channels = IMAGE_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if width <= 0 or height <= 0:
        raise MessageError(f'image has size {width} x {height}: no pixels')
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise MessageError(f'image step {step} is smaller than a row of {width} {encoding} '
                           f'pixels ({row_bytes} bytes)')
    buf = _rows_buffer(msg.data, 'image', 'step', step, height)
    if msg.is_bigendian:
        dtype = dtype.newbyteorder('>')
    rows = buf[:step * height].reshape(height, step)[:, :row_bytes]
    image = _native(rows.view(dtype))
    shape = (height, width) if channels == 1 else (height, width, channels)
    return image.reshape(shape)


def image_to_rgb(msg: Any) -> np.ndarray:
    """Decode an 8-bit colour or mono ``sensor_msgs/Image`` into RGB.

    Args:
        msg: Image message in rgb8, bgr8, rgba8, bgra8 or mono8.

    Returns:
        ``H x W x 3`` uint8 RGB (mono is replicated, alpha is dropped).

    Raises:
        MessageError: Any other encoding, or a malformed message.
    """
    encoding = str(msg.encoding)
    if encoding not in RGB_ENCODINGS:
        raise MessageError(f'unsupported image encoding {encoding!r} '
                           f'(supported: {", ".join(RGB_ENCODINGS)})')
    image = image_to_numpy(msg)
    if encoding == 'rgb8':
        return image
    if encoding == 'rgba8':
        return image[..., :3]
    if encoding in ('bgr8', 'bgra8'):
        return image[..., 2::-1]
    if encoding == 'mono8':
        return np.repeat(image[..., None], 3, axis=2)
    raise MessageError(f'cannot convert a {encoding} image to RGB (8-bit colour or mono only)')


def numpy_to_image(array_: np.ndarray, encoding: str, *, stamp_ns: int, frame_id: str,
                   factory: MessageFactory, is_bigendian: bool = False) -> Any:
    """Encode an array as a ``sensor_msgs/Image`` with unpadded rows.

    Args:
        array_: ``H x W`` or ``H x W x C`` array matching ``encoding`` (uint8 for the 8-bit
            encodings, uint16 for mono16, float32 for 32FC1), channels in the encoded order.
        encoding: One of :data:`IMAGE_ENCODINGS`.
        stamp_ns: Header stamp, int nanoseconds.
        frame_id: Header frame.
        factory: Message factory (flavour of the result).
        is_bigendian: Write multi-byte pixels big-endian.

    Returns:
        The Image message (a rosbags message may share memory with ``array_``; see
        :meth:`RosbagsFactory.uint8_sequence`).

    Raises:
        MessageError: Unknown encoding or an array whose shape/dtype does not match it.
    """
    if encoding not in IMAGE_ENCODINGS:
        raise MessageError(f'unsupported image encoding {encoding!r}')
    dtype, channels = IMAGE_ENCODINGS[encoding]
    values = np.asarray(array_)
    if values.ndim == 3 and channels == 1 and values.shape[2] == 1:
        values = values[..., 0]
    expected_ndim = 2 if channels == 1 else 3
    if values.ndim != expected_ndim or (channels > 1 and values.shape[2] != channels):
        raise MessageError(f'{encoding} needs an array of shape H x W'
                           f'{"" if channels == 1 else f" x {channels}"}, got {values.shape}')
    if values.dtype.kind != dtype.kind or values.dtype.itemsize != dtype.itemsize:
        raise MessageError(f'{encoding} needs dtype {dtype.name}, got {values.dtype}')
    height, width = values.shape[:2]
    wire = np.ascontiguousarray(values, dtype=dtype.newbyteorder('>' if is_bigendian else '<'))
    return factory.make(
        'sensor_msgs/msg/Image', header=make_header(stamp_ns, frame_id, factory),
        height=height, width=width, encoding=encoding,
        is_bigendian=int(bool(is_bigendian) and dtype.itemsize > 1),
        step=width * channels * dtype.itemsize, data=factory.uint8_sequence(wire))


# --------------------------------------------------------------------------- PointCloud2

def pointcloud2_to_numpy(msg: Any, fields: Sequence[str] = ('x', 'y', 'z')) -> np.ndarray:
    """Read named fields of a ``sensor_msgs/PointCloud2``, dropping non-finite points.

    Fields are located by name and offset, so any ``point_step``, ``row_step``, field order,
    extra fields, organised (``height > 1``) or unorganised cloud and either byte order is
    read. A point is dropped when its x, y or z is NaN or infinite.

    Args:
        msg: PointCloud2 message with at least the fields x, y and z.
        fields: Names of the fields to return, in the column order wanted.

    Returns:
        ``N x len(fields)`` float32 array, points in row-major (row, column) order.

    Raises:
        MessageError: Missing field, unknown datatype, field outside the point, ``point_step``
            / ``row_step`` too small, or too little data.
    """
    by_name = {str(f.name): f for f in msg.fields}
    for name in ('x', 'y', 'z', *fields):
        if name not in by_name:
            raise MessageError(f'PointCloud2 has no field {name!r} '
                               f'(fields: {", ".join(by_name) or "none"})')
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    byteorder = '>' if msg.is_bigendian else '<'
    wanted = list(dict.fromkeys(('x', 'y', 'z', *fields)))
    formats, offsets = [], []
    for name in wanted:
        field = by_name[name]
        datatype = int(field.datatype)
        if datatype not in POINTFIELD_DTYPES:
            raise MessageError(f'PointCloud2 field {name!r} has unknown datatype {datatype}')
        dtype = POINTFIELD_DTYPES[datatype].newbyteorder(byteorder)
        offset = int(field.offset)
        if offset < 0 or offset + dtype.itemsize > point_step:
            raise MessageError(f'PointCloud2 field {name!r} at offset {offset} '
                               f'({dtype.itemsize} bytes) lies outside point_step {point_step}')
        formats.append(dtype)
        offsets.append(offset)
    if row_step < width * point_step:
        raise MessageError(f'PointCloud2 row_step {row_step} is smaller than width * '
                           f'point_step = {width} * {point_step}')
    buf = _rows_buffer(msg.data, 'PointCloud2', 'row_step', row_step, height)
    record = np.dtype({'names': wanted, 'formats': formats, 'offsets': offsets,
                       'itemsize': point_step})
    if width * height == 0:
        return np.zeros((0, len(fields)), dtype=np.float32)
    rows = buf[:row_step * height].reshape(height, row_step)[:, :width * point_step]
    points = rows.view(record)
    keep = np.ones(points.shape, dtype=bool)
    for name in ('x', 'y', 'z'):
        keep &= np.isfinite(points[name])
    out = np.empty((int(keep.sum()), len(fields)), dtype=np.float32)
    for column, name in enumerate(fields):
        out[:, column] = points[name][keep]
    return out


def numpy_to_pointcloud2(points: np.ndarray,
                         fields: Sequence[str] = ('x', 'y', 'z', 'intensity'), *,
                         stamp_ns: int, frame_id: str, factory: MessageFactory) -> Any:
    """Encode an ``N x F`` array as an unorganised float32 ``sensor_msgs/PointCloud2``.

    Args:
        points: ``N x len(fields)`` array (cast to little-endian float32), e.g. points in the
            LiDAR frame (metres) with intensity.
        fields: Field names, one per column.
        stamp_ns: Header stamp, int nanoseconds.
        frame_id: Header frame (the frame the points are expressed in).
        factory: Message factory (flavour of the result).

    Returns:
        The PointCloud2 message (height 1, point_step ``4 F``, ``is_dense`` when all finite).

    Raises:
        MessageError: ``points`` is not ``N x len(fields)``.
    """
    values = np.asarray(points)
    if values.ndim != 2 or values.shape[1] != len(fields):
        raise MessageError(f'points must be N x {len(fields)} for fields {tuple(fields)}, '
                           f'got shape {values.shape}')
    wire = np.ascontiguousarray(values, dtype='<f4')
    point_step = 4 * len(fields)
    point_fields = [factory.make('sensor_msgs/msg/PointField', name=name, offset=4 * i,
                                 datatype=_FLOAT32, count=1) for i, name in enumerate(fields)]
    return factory.make(
        'sensor_msgs/msg/PointCloud2', header=make_header(stamp_ns, frame_id, factory),
        height=1, width=values.shape[0], fields=point_fields, is_bigendian=False,
        point_step=point_step, row_step=point_step * values.shape[0],
        data=factory.uint8_sequence(wire), is_dense=bool(np.isfinite(wire).all()))


# --------------------------------------------------------------------------- Imu

@dataclass
class ImuSample:
    """One IMU reading in the IMU's frame.

    Attributes:
        stamp_ns: Stamp, int nanoseconds (UTC).
        angular_velocity: (3,) float64 rad/s about the IMU's x, y, z.
        linear_acceleration: (3,) float64 m/s^2 (specific force, gravity included).
        orientation_xyzw: (4,) float64 unit quaternion (x, y, z, w) of the IMU frame in its
            reference frame, or None when the sensor gives no orientation.
    """

    stamp_ns: int
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    orientation_xyzw: 'np.ndarray | None' = None


def _vector3(msg: Any) -> np.ndarray:
    return np.array([msg.x, msg.y, msg.z], dtype=np.float64)


def _covariance(values: 'np.ndarray | Sequence[float] | None', what: str) -> np.ndarray:
    """Return a 9-vector row-major 3x3 covariance from None (unknown: zeros), 3 or 9 values."""
    if values is None:
        return np.zeros(9)
    cov = np.asarray(values, dtype=np.float64)
    if cov.size == 3:
        return np.diag(cov.ravel()).ravel()
    if cov.size == 9:
        return cov.ravel().copy()
    raise MessageError(f'{what} covariance needs 3 (diagonal) or 9 values, got {cov.size}')


def imu_to_sample(msg: Any) -> ImuSample:
    """Read a ``sensor_msgs/Imu``.

    Per REP-145, ``orientation_covariance[0] == -1`` means the sensor gives no orientation;
    an all-zero quaternion is treated the same way.

    Args:
        msg: Imu message.

    Returns:
        The :class:`ImuSample` (in the message's frame).

    Raises:
        MessageError: The message marks angular velocity or linear acceleration as absent
            (covariance[0] == -1), or holds non-finite values or values beyond
            MAX_ANGULAR_VELOCITY_RAD_S / MAX_ACCELERATION_M_S2.
    """
    for name in ('angular_velocity', 'linear_acceleration'):
        if float(getattr(msg, f'{name}_covariance')[0]) == -1.0:
            raise MessageError(f'Imu message has no {name} ({name}_covariance[0] == -1)')
    omega = _vector3(msg.angular_velocity)
    accel = _vector3(msg.linear_acceleration)
    if not (np.isfinite(omega).all() and np.isfinite(accel).all()):
        raise MessageError('Imu message holds non-finite angular velocity or acceleration')
    if np.abs(omega).max() > MAX_ANGULAR_VELOCITY_RAD_S or \
            np.abs(accel).max() > MAX_ACCELERATION_M_S2:
        raise MessageError(f'Imu message holds an implausible angular velocity {omega} rad/s or '
                           f'acceleration {accel} m/s^2 (limits {MAX_ANGULAR_VELOCITY_RAD_S:g}, '
                           f'{MAX_ACCELERATION_M_S2:g})')
    orientation = None
    if float(msg.orientation_covariance[0]) != -1.0:
        q = msg.orientation
        quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
        if np.isfinite(quat).all() and np.linalg.norm(quat) > 1e-6:
            orientation = quat
    return ImuSample(stamp_to_ns(msg.header.stamp), omega, accel, orientation)


def sample_to_imu(sample: ImuSample, *, frame_id: str, factory: MessageFactory,
                  orientation_covariance: 'np.ndarray | Sequence[float] | None' = None,
                  angular_velocity_covariance: 'np.ndarray | Sequence[float] | None' = None,
                  linear_acceleration_covariance: 'np.ndarray | Sequence[float] | None' = None,
                  ) -> Any:
    """Build a ``sensor_msgs/Imu`` per REP-145.

    Args:
        sample: The reading; ``orientation_xyzw`` None writes a zero quaternion with
            ``orientation_covariance[0] = -1``.
        frame_id: The IMU frame.
        factory: Message factory (flavour of the result).
        orientation_covariance: 3 (diagonal, rad^2) or 9 values; None = unknown (zeros).
        angular_velocity_covariance: 3 or 9 values ((rad/s)^2); None = unknown (zeros).
        linear_acceleration_covariance: 3 or 9 values ((m/s^2)^2); None = unknown (zeros).

    Returns:
        The Imu message.

    Raises:
        MessageError: A covariance with the wrong number of values.
    """
    if sample.orientation_xyzw is None:
        quat = np.zeros(4)
        orientation_cov = np.zeros(9)
        orientation_cov[0] = -1.0
    else:
        quat = np.asarray(sample.orientation_xyzw, dtype=np.float64)
        orientation_cov = _covariance(orientation_covariance, 'orientation')

    def vector3(v: np.ndarray) -> Any:
        x, y, z = (float(c) for c in np.asarray(v, dtype=np.float64))
        return factory.make('geometry_msgs/msg/Vector3', x=x, y=y, z=z)

    return factory.make(
        'sensor_msgs/msg/Imu', header=make_header(sample.stamp_ns, frame_id, factory),
        orientation=factory.make('geometry_msgs/msg/Quaternion', x=float(quat[0]),
                                 y=float(quat[1]), z=float(quat[2]), w=float(quat[3])),
        orientation_covariance=orientation_cov,
        angular_velocity=vector3(sample.angular_velocity),
        angular_velocity_covariance=_covariance(angular_velocity_covariance,
                                                'angular velocity'),
        linear_acceleration=vector3(sample.linear_acceleration),
        linear_acceleration_covariance=_covariance(linear_acceleration_covariance,
                                                   'linear acceleration'))


# --------------------------------------------------------------------------- CameraInfo

def camera_info_to_K(msg: Any) -> 'tuple[np.ndarray, tuple[int, int]]':
    """Read the intrinsics of a ``sensor_msgs/CameraInfo``.

    Args:
        msg: CameraInfo message.

    Returns:
        ``(K, (width, height))``: K is 3x3 float64 (pixels), the image size in pixels.

    Raises:
        MessageError: Uncalibrated (zero) K, a non-finite K, or a zero image size.
    """
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0:
        raise MessageError(f'CameraInfo K is not a calibrated camera matrix: {K.ravel()}')
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise MessageError(f'CameraInfo has image size {width} x {height}')
    return K, (width, height)


def make_camera_info(K: np.ndarray, size: 'tuple[int, int]', *,
                     stamp_ns: int, frame_id: str, factory: MessageFactory,
                     P: 'np.ndarray | None' = None, R: 'np.ndarray | None' = None,
                     D: 'np.ndarray | Sequence[float] | None' = None,
                     distortion_model: str = 'plumb_bob') -> Any:
    """Build a ``sensor_msgs/CameraInfo``.

    Args:
        K: 3x3 camera matrix (pixels).
        size: ``(width, height)`` in pixels.
        stamp_ns: Header stamp, int nanoseconds.
        frame_id: The camera's optical frame.
        factory: Message factory (flavour of the result).
        P: 3x4 projection matrix; default ``[K | 0]``.
        R: 3x3 rectification rotation; default identity.
        D: Distortion coefficients; default five zeros (a rectified image).
        distortion_model: e.g. ``'plumb_bob'``.

    Returns:
        The CameraInfo message.

    Raises:
        MessageError: A matrix of the wrong shape.
    """
    K = np.asarray(K, dtype=np.float64)
    P = np.hstack([K, np.zeros((3, 1))]) if P is None else np.asarray(P, np.float64)
    R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    D = np.zeros(5) if D is None else np.asarray(D, dtype=np.float64)
    for name, matrix, shape in (('K', K, (3, 3)), ('P', P, (3, 4)), ('R', R, (3, 3))):
        if matrix.shape != shape:
            raise MessageError(f'CameraInfo {name} must be {shape}, got {matrix.shape}')
    width, height = (int(v) for v in size)
    roi = factory.make('sensor_msgs/msg/RegionOfInterest', x_offset=0, y_offset=0, height=0,
                       width=0, do_rectify=False)
    return factory.make(
        'sensor_msgs/msg/CameraInfo', header=make_header(stamp_ns, frame_id, factory),
        height=height, width=width, distortion_model=distortion_model,
        d=factory.float64_sequence(D), k=K.ravel().copy(), r=R.ravel().copy(),
        p=P.ravel().copy(), binning_x=0, binning_y=0, roi=roi)


# --------------------------------------------------------------------------- Twist

def twist_to_velocity(msg: Any) -> 'tuple[int, np.ndarray, np.ndarray]':
    """Read a ``geometry_msgs/TwistStamped``.

    Args:
        msg: TwistStamped message.

    Returns:
        ``(stamp_ns, linear (3,) float64 m/s, angular (3,) float64 rad/s)`` in the header frame.

    Raises:
        MessageError: Non-finite values, a speed beyond MAX_SPEED_M_S or an angular velocity
            beyond MAX_ANGULAR_VELOCITY_RAD_S.
    """
    linear, angular = _vector3(msg.twist.linear), _vector3(msg.twist.angular)
    if not (np.isfinite(linear).all() and np.isfinite(angular).all()):
        raise MessageError('TwistStamped holds non-finite values')
    if np.linalg.norm(linear) > MAX_SPEED_M_S or \
            np.abs(angular).max() > MAX_ANGULAR_VELOCITY_RAD_S:
        raise MessageError(f'TwistStamped holds an implausible velocity {linear} m/s or angular '
                           f'velocity {angular} rad/s (limits {MAX_SPEED_M_S:g}, '
                           f'{MAX_ANGULAR_VELOCITY_RAD_S:g})')
    return stamp_to_ns(msg.header.stamp), linear, angular


def odometry_to_velocity(msg: Any) -> 'tuple[int, np.ndarray]':
    """Read the body velocity of a ``nav_msgs/Odometry`` (wheel or visual-inertial odometry).

    REP-105: ``twist`` is in ``child_frame_id`` (the robot's body frame), which the node
    takes as the IMU's axes (a lever arm between them is not corrected).

    Args:
        msg: Odometry message.

    Returns:
        ``(stamp_ns, linear (3,) float64 m/s)``.
    """
    return stamp_to_ns(msg.header.stamp), _vector3(msg.twist.twist.linear)


def make_twist_stamped(linear: np.ndarray, angular: np.ndarray, *, stamp_ns: int,
                       frame_id: str, factory: MessageFactory) -> Any:
    """Build a ``geometry_msgs/TwistStamped``.

    Args:
        linear: (3,) velocity, m/s, in ``frame_id``.
        angular: (3,) angular velocity, rad/s, in ``frame_id``.
        stamp_ns: Header stamp, int nanoseconds.
        frame_id: Frame of both vectors.
        factory: Message factory (flavour of the result).

    Returns:
        The TwistStamped message.
    """
    def vector3(v: np.ndarray) -> Any:
        x, y, z = (float(c) for c in np.asarray(v, dtype=np.float64))
        return factory.make('geometry_msgs/msg/Vector3', x=x, y=y, z=z)

    twist = factory.make('geometry_msgs/msg/Twist', linear=vector3(linear),
                         angular=vector3(angular))
    return factory.make('geometry_msgs/msg/TwistStamped',
                        header=make_header(stamp_ns, frame_id, factory), twist=twist)


# --------------------------------------------------------------------------- tf

def matrix_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Convert a 3x3 rotation matrix to a unit quaternion (x, y, z, w) with w >= 0.

    See :func:`sparse_enhance.core.geometry.quaternion_xyzw_from_matrix` (the one definition).
    """
    return quaternion_xyzw_from_matrix(R)


def quaternion_xyzw_to_matrix(q: 'np.ndarray | Sequence[float]') -> np.ndarray:
    """Convert a quaternion (x, y, z, w) (normalised first) to a 3x3 rotation matrix.

    Args:
        q: (4,) quaternion, any non-zero norm.

    Returns:
        3x3 float64 rotation matrix.

    Raises:
        MessageError: A zero or non-finite quaternion.
    """
    quat = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(quat)
    if not np.isfinite(norm) or norm < 1e-12:
        raise MessageError(f'quaternion {quat} is not a rotation')
    return quaternion_to_matrix(quat)


def make_transform_stamped(T_parent_child: np.ndarray, *, stamp_ns: int,
                           parent_frame: str, child_frame: str,
                           factory: MessageFactory) -> Any:
    """Build a ``geometry_msgs/TransformStamped`` (tf: pose of ``child`` in ``parent``).

    Args:
        T_parent_child: 4x4 float64 mapping points in the child frame into the parent frame.
        stamp_ns: Header stamp, int nanoseconds.
        parent_frame: ``header.frame_id``.
        child_frame: ``child_frame_id``.
        factory: Message factory (flavour of the result).

    Returns:
        The TransformStamped message.
    """
    T = np.asarray(T_parent_child, dtype=np.float64)
    x, y, z, w = matrix_to_quaternion_xyzw(T[:3, :3])
    tx, ty, tz = (float(v) for v in T[:3, 3])
    transform = factory.make(
        'geometry_msgs/msg/Transform',
        translation=factory.make('geometry_msgs/msg/Vector3', x=tx, y=ty, z=tz),
        rotation=factory.make('geometry_msgs/msg/Quaternion', x=float(x), y=float(y),
                              z=float(z), w=float(w)))
    return factory.make('geometry_msgs/msg/TransformStamped',
                        header=make_header(stamp_ns, parent_frame, factory),
                        child_frame_id=child_frame, transform=transform)


def transform_to_matrix(msg: Any) -> np.ndarray:
    """Read a ``geometry_msgs/Transform`` or ``TransformStamped`` as a 4x4 matrix.

    Args:
        msg: Transform, or TransformStamped (its ``transform`` is used).

    Returns:
        4x4 float64 ``T_parent_child``.

    Raises:
        MessageError: A zero or non-finite rotation quaternion.
    """
    transform = getattr(msg, 'transform', msg)
    r, t = transform.rotation, transform.translation
    T = np.eye(4)
    T[:3, :3] = quaternion_xyzw_to_matrix([r.x, r.y, r.z, r.w])
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def make_tf_message(transforms: Sequence[Any], factory: MessageFactory) -> Any:
    """Build a ``tf2_msgs/TFMessage`` from TransformStamped messages of the same flavour.

    Args:
        transforms: TransformStamped messages.
        factory: Message factory (flavour of the result).

    Returns:
        The TFMessage (for ``/tf`` or ``/tf_static``).
    """
    return factory.make('tf2_msgs/msg/TFMessage', transforms=list(transforms))
