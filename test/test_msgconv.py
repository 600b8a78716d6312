"""Tests of sparse_enhance.ros.msgconv on rclpy and rosbags messages, and across the two."""

from types import SimpleNamespace

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import get_typestore, Stores

from sparse_enhance.errors import MessageError
from sparse_enhance.ros import msgconv

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
FACTORIES = {'rclpy': msgconv.RclpyFactory(), 'rosbags': msgconv.RosbagsFactory(TYPESTORE)}
STAMP_NS = 1_317_046_452_123_456_789


@pytest.fixture(params=sorted(FACTORIES))
def factory(request):
    return FACTORIES[request.param]


def _random_image(encoding, rng, shape=(5, 7)):
    dtype, channels = msgconv.IMAGE_ENCODINGS[encoding]
    full = shape if channels == 1 else (*shape, channels)
    if dtype.kind == 'f':
        return rng.normal(size=full).astype(np.float32)
    top = np.iinfo(dtype).max
    return rng.integers(0, top, size=full, endpoint=True).astype(dtype.newbyteorder('='))


def _raw_image(factory, encoding, height, width, step, data, is_bigendian=0):
    return factory.make(
        'sensor_msgs/msg/Image', header=msgconv.make_header(STAMP_NS, 'cam', factory),
        height=height, width=width, encoding=encoding, is_bigendian=is_bigendian, step=step,
        data=factory.uint8_sequence(np.asarray(data, dtype=np.uint8)))


# --------------------------------------------------------------------------- stamps

@pytest.mark.parametrize('stamp_ns', [0, 1, 999_999_999, 1_000_000_000, STAMP_NS])
def test_stamp_roundtrip(factory, stamp_ns):
    stamp = msgconv.ns_to_stamp(stamp_ns, factory)
    assert stamp.sec == stamp_ns // 10**9 and stamp.nanosec == stamp_ns % 10**9
    assert msgconv.stamp_to_ns(stamp) == stamp_ns


@pytest.mark.parametrize('stamp_ns', [-1, 2**31 * 10**9])
def test_stamp_out_of_range(factory, stamp_ns):
    with pytest.raises(MessageError, match='outside builtin_interfaces/Time'):
        msgconv.ns_to_stamp(stamp_ns, factory)


# --------------------------------------------------------------------------- Image

@pytest.mark.parametrize('encoding', sorted(msgconv.IMAGE_ENCODINGS))
@pytest.mark.parametrize('is_bigendian', [False, True])
def test_image_roundtrip(factory, encoding, is_bigendian):
    image = _random_image(encoding, np.random.default_rng(0))
    msg = msgconv.numpy_to_image(image, encoding, stamp_ns=STAMP_NS, frame_id='cam',
                                 factory=factory, is_bigendian=is_bigendian)
    assert msg.header.frame_id == 'cam'
    assert msgconv.stamp_to_ns(msg.header.stamp) == STAMP_NS
    assert (msg.width, msg.height, msg.encoding) == (7, 5, encoding)
    assert msg.step == image[0].nbytes
    out = msgconv.image_to_numpy(msg)
    assert out.dtype == image.dtype and out.dtype.isnative
    np.testing.assert_array_equal(out, image)


def test_image_big_endian_known_bytes(factory):
    # mono16 value 0x0102 = 258 is stored as bytes 01 02 big-endian, 02 01 little-endian.
    big = _raw_image(factory, 'mono16', 1, 2, 4, [1, 2, 0, 255], is_bigendian=1)
    little = _raw_image(factory, 'mono16', 1, 2, 4, [2, 1, 255, 0], is_bigendian=0)
    np.testing.assert_array_equal(msgconv.image_to_numpy(big), [[258, 255]])
    np.testing.assert_array_equal(msgconv.image_to_numpy(little), [[258, 255]])
    one = np.float32(1.0).tobytes()  # little-endian 00 00 80 3f
    big_f = _raw_image(factory, '32FC1', 1, 1, 4, list(one[::-1]), is_bigendian=1)
    assert msgconv.image_to_numpy(big_f)[0, 0] == 1.0
    written = msgconv.numpy_to_image(np.array([[258]], np.uint16), 'mono16', stamp_ns=0,
                                     frame_id='c', factory=factory, is_bigendian=True)
    assert written.is_bigendian and bytes(written.data) == b'\x01\x02'


@pytest.mark.parametrize('encoding', ['rgb8', 'mono16', '32FC1'])
def test_image_padded_step(factory, encoding):
    rng = np.random.default_rng(0)
    image = _random_image(encoding, rng, shape=(4, 3))
    row = image.reshape(4, -1).view(np.uint8).reshape(4, -1)
    pad = rng.integers(0, 256, size=(4, 5), dtype=np.uint8)
    padded = np.hstack([row, pad])
    msg = _raw_image(factory, encoding, 4, 3, padded.shape[1], padded.ravel())
    np.testing.assert_array_equal(msgconv.image_to_numpy(msg), image)


def test_image_is_a_view_of_the_message(factory):
    image = _random_image('rgb8', np.random.default_rng(0))
    msg = msgconv.numpy_to_image(image, 'rgb8', stamp_ns=0, frame_id='c', factory=factory)
    out = msgconv.image_to_numpy(msg)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))


def test_image_to_rgb(factory):
    rgb = _random_image('rgb8', np.random.default_rng(0))
    bgr = msgconv.numpy_to_image(rgb[..., ::-1], 'bgr8', stamp_ns=0, frame_id='c',
                                 factory=factory)
    np.testing.assert_array_equal(msgconv.image_to_rgb(bgr), rgb)
    rgba = np.concatenate([rgb, np.full((5, 7, 1), 9, np.uint8)], axis=2)
    bgra = np.concatenate([rgb[..., ::-1], np.full((5, 7, 1), 9, np.uint8)], axis=2)
    for array_, encoding in ((rgb, 'rgb8'), (rgba, 'rgba8'), (bgra, 'bgra8')):
        msg = msgconv.numpy_to_image(array_, encoding, stamp_ns=0, frame_id='c',
                                     factory=factory)
        np.testing.assert_array_equal(msgconv.image_to_rgb(msg), rgb)
    mono = rgb[..., 1].copy()
    msg = msgconv.numpy_to_image(mono, 'mono8', stamp_ns=0, frame_id='c', factory=factory)
    np.testing.assert_array_equal(msgconv.image_to_rgb(msg), np.stack([mono] * 3, axis=2))
    msg16 = msgconv.numpy_to_image(mono.astype(np.uint16), 'mono16', stamp_ns=0,
                                   frame_id='c', factory=factory)
    with pytest.raises(MessageError, match=r"encoding 'mono16' \(supported: rgb8, bgr8, "
                                           r'rgba8, bgra8, mono8\)'):
        msgconv.image_to_rgb(msg16)


@pytest.mark.parametrize('encoding, height, width, step, size, match', [
    ('rgb8', 2, 3, 8, 16, 'step 8 is smaller than a row of 3 rgb8 pixels'),
    ('mono16', 2, 3, 5, 10, 'step 5 is smaller than a row'),
    ('rgb8', 2, 3, 9, 17, 'data has 17 bytes, expected step \\* height = 9 \\* 2 = 18'),
    ('yuv422', 2, 2, 4, 8, "unsupported image encoding 'yuv422'"),
])
def test_image_malformed(factory, encoding, height, width, step, size, match):
    msg = _raw_image(factory, encoding, height, width, step, np.zeros(size))
    with pytest.raises(MessageError, match=match):
        msgconv.image_to_numpy(msg)


@pytest.mark.parametrize('array_, encoding, match', [
    (np.zeros((2, 3, 3), np.uint16), 'rgb8', 'rgb8 needs dtype uint8'),
    (np.zeros((2, 3), np.uint8), 'rgb8', 'rgb8 needs an array of shape H x W x 3'),
    (np.zeros((2, 3), np.float64), '32FC1', '32FC1 needs dtype float32'),
    (np.zeros((2, 3), np.uint8), 'jpeg', "unsupported image encoding 'jpeg'"),
])
def test_image_write_rejects_mismatch(factory, array_, encoding, match):
    with pytest.raises(MessageError, match=match):
        msgconv.numpy_to_image(array_, encoding, stamp_ns=0, frame_id='c', factory=factory)


# --------------------------------------------------------------------------- PointCloud2

def _odd_cloud(factory, rng, height=3, width=4, is_bigendian=False, nan_rows=()):
    """Build a cloud with fields out of order, mixed datatypes, point_step 27 and row padding."""
    order = '>' if is_bigendian else '<'
    record = np.dtype({'names': ['ring', 'z', 'x', 'intensity', 'y'],
                       'formats': [order + 'u2', order + 'f8', order + 'f4', 'u1',
                                   order + 'f4'],
                       'offsets': [0, 2, 10, 14, 19], 'itemsize': 27})
    points = np.zeros((height, width), dtype=record)
    xyz = rng.normal(size=(height, width, 3))
    points['x'], points['y'], points['z'] = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    points['intensity'] = rng.integers(0, 256, size=(height, width))
    points['ring'] = np.arange(height)[:, None]
    for r, c, axis in nan_rows:
        points[['x', 'y', 'z'][axis]][r, c] = np.nan if axis != 1 else np.inf
    row_pad = 3
    rows = np.hstack([points.view(np.uint8).reshape(height, -1),
                      np.full((height, row_pad), 0xAB, np.uint8)])
    datatypes = {'ring': 4, 'z': 8, 'x': 7, 'intensity': 2, 'y': 7}
    fields = [factory.make('sensor_msgs/msg/PointField', name=n, offset=record.fields[n][1],
                           datatype=datatypes[n], count=1) for n in record.names]
    msg = factory.make(
        'sensor_msgs/msg/PointCloud2', header=msgconv.make_header(STAMP_NS, 'velo', factory),
        height=height, width=width, fields=fields, is_bigendian=is_bigendian, point_step=27,
        row_step=27 * width + row_pad, data=factory.uint8_sequence(rows.ravel()),
        is_dense=not nan_rows)
    expected = np.stack([points['x'], points['y'], points['z'], points['intensity'],
                         points['ring']], axis=-1).reshape(-1, 5).astype(np.float32)
    return msg, expected


def test_pointcloud_roundtrip(factory):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(100, 4)).astype(np.float32)
    msg = msgconv.numpy_to_pointcloud2(points, stamp_ns=STAMP_NS, frame_id='velo_link',
                                       factory=factory)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 100, 16, 1600)
    assert msg.is_dense and msg.header.frame_id == 'velo_link'
    np.testing.assert_array_equal(
        msgconv.pointcloud2_to_numpy(msg, ('x', 'y', 'z', 'intensity')), points)
    np.testing.assert_array_equal(msgconv.pointcloud2_to_numpy(msg), points[:, :3])
    np.testing.assert_array_equal(msgconv.pointcloud2_to_numpy(msg, ('intensity', 'x')),
                                  points[:, [3, 0]])


@pytest.mark.parametrize('is_bigendian', [False, True])
def test_pointcloud_organised_odd_layout(factory, is_bigendian):
    msg, expected = _odd_cloud(factory, np.random.default_rng(0), is_bigendian=is_bigendian)
    out = msgconv.pointcloud2_to_numpy(msg, ('x', 'y', 'z', 'intensity', 'ring'))
    assert out.dtype == np.float32 and out.shape == (12, 5)
    np.testing.assert_array_equal(out, expected)


def test_pointcloud_drops_non_finite(factory):
    msg, expected = _odd_cloud(factory, np.random.default_rng(0),
                               nan_rows=[(0, 1, 0), (2, 3, 1), (1, 0, 2)])
    out = msgconv.pointcloud2_to_numpy(msg, ('x', 'y', 'z', 'intensity'))
    keep = np.ones(12, bool)
    keep[[1, 11, 4]] = False
    np.testing.assert_array_equal(out, expected[keep, :4])
    points = np.array([[1, 2, 3, 0.5], [np.nan, 0, 0, 1]], np.float32)
    written = msgconv.numpy_to_pointcloud2(points, stamp_ns=0, frame_id='v', factory=factory)
    assert not written.is_dense
    np.testing.assert_array_equal(msgconv.pointcloud2_to_numpy(written), [[1, 2, 3]])


def test_pointcloud_empty(factory):
    msg = msgconv.numpy_to_pointcloud2(np.zeros((0, 4)), stamp_ns=0, frame_id='v',
                                       factory=factory)
    assert msgconv.pointcloud2_to_numpy(msg).shape == (0, 3)


def _edit_cloud(factory, **changes):
    msg, _ = _odd_cloud(factory, np.random.default_rng(0))
    fields = {f.name: f for f in msg.fields}
    if 'drop' in changes:
        msg.fields = [f for f in msg.fields if f.name != changes['drop']]
    if 'datatype' in changes:
        fields['x'].datatype = changes['datatype']
    if 'offset' in changes:
        fields['z'].offset = changes['offset']
    for key in ('row_step', 'point_step'):
        if key in changes:
            setattr(msg, key, changes[key])
    if 'truncate' in changes:
        msg.data = factory.uint8_sequence(np.asarray(msg.data[:-changes['truncate']],
                                                     np.uint8))
    return msg


@pytest.mark.parametrize('changes, match', [
    ({'drop': 'y'}, "PointCloud2 has no field 'y'"),
    ({'datatype': 9}, "field 'x' has unknown datatype 9"),
    ({'offset': 20}, "field 'z' at offset 20 \\(8 bytes\\) lies outside point_step 27"),
    ({'row_step': 100}, 'row_step 100 is smaller than width \\* point_step = 4 \\* 27'),
    ({'truncate': 1}, 'data has 332 bytes, expected row_step \\* height = 111 \\* 3 = 333'),
])
def test_pointcloud_malformed(factory, changes, match):
    with pytest.raises(MessageError, match=match):
        msgconv.pointcloud2_to_numpy(_edit_cloud(factory, **changes),
                                     ('x', 'y', 'z', 'intensity'))


def test_pointcloud_missing_requested_field(factory):
    msg, _ = _odd_cloud(factory, np.random.default_rng(0))
    with pytest.raises(MessageError, match="no field 'rgb'"):
        msgconv.pointcloud2_to_numpy(msg, ('x', 'y', 'z', 'rgb'))
    with pytest.raises(MessageError, match='points must be N x 4'):
        msgconv.numpy_to_pointcloud2(np.zeros((3, 3)), stamp_ns=0, frame_id='v',
                                     factory=factory)


# --------------------------------------------------------------------------- Imu

def test_imu_roundtrip(factory):
    sample = msgconv.ImuSample(STAMP_NS, np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.0, 9.8]),
                               np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)]))
    msg = msgconv.sample_to_imu(sample, frame_id='imu_link', factory=factory,
                                orientation_covariance=[1e-4, 2e-4, 3e-4],
                                angular_velocity_covariance=np.eye(3).ravel() * 1e-6)
    assert msg.header.frame_id == 'imu_link'
    np.testing.assert_allclose(np.asarray(msg.orientation_covariance).reshape(3, 3),
                               np.diag([1e-4, 2e-4, 3e-4]), rtol=0, atol=0)
    np.testing.assert_allclose(msg.linear_acceleration_covariance, np.zeros(9), atol=0)
    out = msgconv.imu_to_sample(msg)
    assert out.stamp_ns == STAMP_NS
    for name in ('angular_velocity', 'linear_acceleration', 'orientation_xyzw'):
        np.testing.assert_allclose(getattr(out, name), getattr(sample, name), rtol=0, atol=0)


def test_imu_without_orientation(factory):
    sample = msgconv.ImuSample(5, np.zeros(3), np.array([0, 0, 9.81]), None)
    msg = msgconv.sample_to_imu(sample, frame_id='imu', factory=factory,
                                orientation_covariance=[1, 1, 1])
    assert msg.orientation_covariance[0] == -1.0
    assert msgconv.imu_to_sample(msg).orientation_xyzw is None
    msg.angular_velocity_covariance[0] = -1.0
    with pytest.raises(MessageError, match='no angular_velocity'):
        msgconv.imu_to_sample(msg)
    with pytest.raises(MessageError, match='covariance needs 3 \\(diagonal\\) or 9 values'):
        msgconv.sample_to_imu(sample, frame_id='imu', factory=factory,
                              angular_velocity_covariance=[1, 2])


# --------------------------------------------------------------------------- CameraInfo, Twist

def test_camera_info_roundtrip(factory):
    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]])
    P = np.hstack([K, [[44.9], [0.2], [0.003]]])
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    msg = msgconv.make_camera_info(K, (1242, 375), stamp_ns=STAMP_NS, frame_id='cam',
                                   factory=factory, P=P, R=R)
    out_K, size = msgconv.camera_info_to_K(msg)
    assert size == (1242, 375)
    np.testing.assert_array_equal(out_K, K)
    np.testing.assert_array_equal(np.asarray(msg.p).reshape(3, 4), P)
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), R)
    np.testing.assert_array_equal(np.asarray(msg.d), np.zeros(5))
    assert msg.distortion_model == 'plumb_bob'
    default = msgconv.make_camera_info(K, (4, 3), stamp_ns=0, frame_id='c', factory=factory)
    np.testing.assert_array_equal(np.asarray(default.p).reshape(3, 4)[:, :3], K)
    np.testing.assert_array_equal(np.asarray(default.r), np.eye(3).ravel())


def test_camera_info_errors(factory):
    msg = msgconv.make_camera_info(np.eye(3), (4, 3), stamp_ns=0, frame_id='c',
                                   factory=factory)
    msg.k = np.zeros(9)
    with pytest.raises(MessageError, match='not a calibrated camera matrix'):
        msgconv.camera_info_to_K(msg)
    with pytest.raises(MessageError, match=r'CameraInfo P must be \(3, 4\)'):
        msgconv.make_camera_info(np.eye(3), (4, 3), stamp_ns=0, frame_id='c',
                                 factory=factory, P=np.eye(3))


def test_twist_roundtrip(factory):
    msg = msgconv.make_twist_stamped([1.5, 0.1, -0.2], [0.0, 0.01, 0.3], stamp_ns=STAMP_NS,
                                     frame_id='imu_link', factory=factory)
    stamp_ns, linear, angular = msgconv.twist_to_velocity(msg)
    assert stamp_ns == STAMP_NS and msg.header.frame_id == 'imu_link'
    np.testing.assert_array_equal(linear, [1.5, 0.1, -0.2])
    np.testing.assert_array_equal(angular, [0.0, 0.01, 0.3])


# --------------------------------------------------------------------------- tf

def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    skew = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew


def test_quaternion_known_answers():
    np.testing.assert_allclose(msgconv.matrix_to_quaternion_xyzw(_rotation([0, 0, 1], np.pi / 2)),
                               [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(msgconv.matrix_to_quaternion_xyzw(np.diag([1.0, -1, -1])),
                               [1, 0, 0, 0], atol=1e-12)
    rng = np.random.default_rng(0)
    for angle in (0.0, 0.5, np.pi - 1e-9, np.pi):
        R = _rotation(rng.normal(size=3), angle)
        q = msgconv.matrix_to_quaternion_xyzw(R)
        assert q[3] >= 0
        np.testing.assert_allclose(msgconv.quaternion_xyzw_to_matrix(q), R, atol=1e-9)
    with pytest.raises(MessageError, match='is not a rotation'):
        msgconv.quaternion_xyzw_to_matrix([0, 0, 0, 0])


def test_transform_roundtrip(factory):
    T = np.eye(4)
    T[:3, :3] = _rotation([1, 2, 3], 0.7)
    T[:3, 3] = [0.81, -0.32, 0.8]
    msg = msgconv.make_transform_stamped(T, stamp_ns=STAMP_NS, parent_frame='base_link',
                                         child_frame='velo_link', factory=factory)
    assert msg.header.frame_id == 'base_link' and msg.child_frame_id == 'velo_link'
    np.testing.assert_allclose(msgconv.transform_to_matrix(msg), T, atol=1e-12)


def test_tf_message_rosbags():
    factory = FACTORIES['rosbags']
    tfs = [msgconv.make_transform_stamped(np.eye(4), stamp_ns=0, parent_frame='a',
                                          child_frame=c, factory=factory) for c in 'bc']
    msg = msgconv.make_tf_message(tfs, factory)
    back = TYPESTORE.deserialize_cdr(TYPESTORE.serialize_cdr(msg, 'tf2_msgs/msg/TFMessage'),
                                     'tf2_msgs/msg/TFMessage')
    assert [t.child_frame_id for t in back.transforms] == ['b', 'c']


def test_unknown_message_type():
    with pytest.raises(MessageError, match="no rclpy message class for 'nope_msgs/msg/X'"):
        FACTORIES['rclpy'].make('nope_msgs/msg/X')
    with pytest.raises(MessageError, match="typestore has no message type 'nope_msgs/msg/X'"):
        FACTORIES['rosbags'].make('nope_msgs/msg/X')


# --------------------------------------------------------------------------- cross-flavour

def _sample_messages(factory):
    rng = np.random.default_rng(0)
    padded = np.hstack([_random_image('mono16', rng, (3, 4)).view(np.uint8).reshape(3, -1),
                        np.zeros((3, 2), np.uint8)])
    return {
        'sensor_msgs/msg/Image': msgconv.numpy_to_image(
            _random_image('rgb8', rng), 'rgb8', stamp_ns=STAMP_NS, frame_id='cam',
            factory=factory),
        'padded': _raw_image(factory, 'mono16', 3, 4, 10, padded.ravel(), is_bigendian=0),
        'sensor_msgs/msg/PointCloud2': _odd_cloud(factory, rng, is_bigendian=True)[0],
        'sensor_msgs/msg/Imu': msgconv.sample_to_imu(
            msgconv.ImuSample(STAMP_NS, rng.normal(size=3), rng.normal(size=3), None),
            frame_id='imu', factory=factory, angular_velocity_covariance=[1, 2, 3]),
        'sensor_msgs/msg/CameraInfo': msgconv.make_camera_info(
            np.array([[700.0, 0, 600], [0, 710, 180], [0, 0, 1]]), (1242, 375),
            stamp_ns=STAMP_NS, frame_id='cam', factory=factory),
        'geometry_msgs/msg/TwistStamped': msgconv.make_twist_stamped(
            rng.normal(size=3), rng.normal(size=3), stamp_ns=STAMP_NS, frame_id='imu',
            factory=factory),
        'geometry_msgs/msg/TransformStamped': msgconv.make_transform_stamped(
            np.eye(4), stamp_ns=STAMP_NS, parent_frame='a', child_frame='b', factory=factory),
    }


def _decode(key, msg):
    if key in ('sensor_msgs/msg/Image', 'padded'):
        return [msgconv.image_to_numpy(msg)]
    if key == 'sensor_msgs/msg/PointCloud2':
        return [msgconv.pointcloud2_to_numpy(msg, ('x', 'y', 'z', 'intensity', 'ring'))]
    if key == 'sensor_msgs/msg/Imu':
        sample = msgconv.imu_to_sample(msg)
        return [sample.stamp_ns, sample.angular_velocity, sample.linear_acceleration,
                sample.orientation_xyzw is None, np.asarray(msg.angular_velocity_covariance)]
    if key == 'sensor_msgs/msg/CameraInfo':
        K, size = msgconv.camera_info_to_K(msg)
        return [K, size, np.asarray(msg.d), np.asarray(msg.p), msg.distortion_model]
    if key == 'geometry_msgs/msg/TwistStamped':
        return list(msgconv.twist_to_velocity(msg))
    return [msgconv.transform_to_matrix(msg), msg.child_frame_id]


@pytest.mark.parametrize('key', sorted(_sample_messages(FACTORIES['rosbags'])))
@pytest.mark.parametrize('source', ['rclpy', 'rosbags'])
def test_cross_flavour_serialization(key, source):
    msgtype = 'sensor_msgs/msg/Image' if key == 'padded' else key
    original = _sample_messages(FACTORIES[source])[key]
    if source == 'rclpy':
        received = TYPESTORE.deserialize_cdr(serialize_message(original), msgtype)
    else:
        cls = FACTORIES['rclpy'].message_class(msgtype)
        received = deserialize_message(bytes(TYPESTORE.serialize_cdr(original, msgtype)), cls)
    assert msgconv.stamp_to_ns(received.header.stamp) == STAMP_NS
    for want, got in zip(_decode(key, original), _decode(key, received)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize('wrap', [bytes, bytearray, list, lambda b: np.frombuffer(b, np.uint8)])
def test_duck_typed_image_data(wrap):
    msg = SimpleNamespace(height=1, width=2, encoding='mono16', is_bigendian=0, step=4,
                          data=wrap(b'\x02\x01\xff\x00'))
    np.testing.assert_array_equal(msgconv.image_to_numpy(msg), [[258, 255]])
    msg.data = np.zeros(4, np.float32)
    with pytest.raises(MessageError, match='data has dtype float32, expected uint8'):
        msgconv.image_to_numpy(msg)
