"""Tests of the KITTI -> rosbag2 converter (ros/bagio.py, ``sparse-enhance convert``)."""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores

from sparse_enhance.data import degrade, kitti
from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.ros import bagio as bag, msgconv
from sparse_enhance.tools import cli
import yaml

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
RCLPY = msgconv.RclpyFactory()
FRAME_TOPICS = (bag.TOPIC_IMAGE, bag.TOPIC_CAMERA_INFO, bag.TOPIC_POINTS, bag.TOPIC_IMU,
                bag.TOPIC_GPS_VEL, bag.TOPIC_TF)


def _small_drive(root: Path, real: Path, frames: int = 3) -> Path:
    """Build a drive of the first ``frames`` real frames from symlinks (no data copied)."""
    date = root / real.parent.name
    drive = date / real.name
    for name in (kitti.CAM_TO_CAM, kitti.VELO_TO_CAM, kitti.IMU_TO_VELO):
        date.mkdir(parents=True, exist_ok=True)
        (date / name).symlink_to(real.parent / name)
    for sensor, suffix in (('image_02', 'png'), ('velodyne_points', 'bin'), ('oxts', 'txt')):
        (drive / sensor / 'data').mkdir(parents=True)
        for i in range(frames):
            name = f'{i:010d}.{suffix}'
            (drive / sensor / 'data' / name).symlink_to(real / sensor / 'data' / name)
    lines = (real / 'oxts' / 'timestamps.txt').read_text().splitlines()[:frames]
    (drive / 'oxts' / 'timestamps.txt').write_text('\n'.join(lines) + '\n')
    return drive


def _read_all(path: Path) -> 'dict[str, list[tuple[int, object, bytes]]]':
    """Return topic -> [(record stamp, rosbags message, raw CDR)] in record order."""
    out: 'dict[str, list]' = {}
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append(
                (stamp, reader.deserialize(raw, conn.msgtype), bytes(raw)))
    return out


def _png_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


@pytest.fixture(scope='module', params=bag.STORAGES)
def real_bag(request, kitti_drive_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp(f'real_{request.param}') / 'drive_0052'
    summary = bag.convert_drive(kitti_drive_dir, out, storage=request.param, progress=False)
    return request.param, out, summary, _read_all(out)


@pytest.fixture
def small_drive(tmp_path, kitti_drive_dir):
    return _small_drive(tmp_path / 'in', kitti_drive_dir)


# --------------------------------------------------------------------------- real drive

def test_real_drive_topics_and_stamps(real_bag, kitti_drive_dir):
    storage, out, summary, messages = real_bag
    drive = kitti.KittiDrive(kitti_drive_dir)
    assert summary.storage == storage and summary.path == out
    assert list(out.glob('*.mcap' if storage == 'mcap' else '*.db3'))
    assert summary.size_bytes == sum(p.stat().st_size for p in out.iterdir())
    assert {name: t.count for name, t in summary.topics.items()} == {
        **dict.fromkeys(FRAME_TOPICS, 20), bag.TOPIC_TF_STATIC: 1}
    # The camera's regular stamps start up to 6 ms before or after the OXTS ones.
    first = min(drive.oxts_stamps_ns[0], drive.camera_stamps_ns[0])
    last = max(drive.oxts_stamps_ns[-1], drive.camera_stamps_ns[-1])
    assert summary.start_ns == first
    assert summary.duration_ns == last - first
    expected = {bag.TOPIC_IMAGE: drive.camera_stamps_ns,
                bag.TOPIC_POINTS: drive.velodyne_stamps_ns, bag.TOPIC_IMU: drive.oxts_stamps_ns,
                bag.TOPIC_TF: drive.oxts_stamps_ns}
    for topic in FRAME_TOPICS:
        stamps = np.array([s for s, _, _ in messages[topic]])
        assert (np.diff(stamps) > 0).all(), topic
        if topic != bag.TOPIC_TF:
            headers = [msgconv.stamp_to_ns(m.header.stamp) for _, m, _ in messages[topic]]
            np.testing.assert_array_equal(headers, stamps)
        if topic in expected:
            np.testing.assert_array_equal(stamps, expected[topic])


def test_real_drive_tf_static_is_latched(real_bag):
    _, out, summary, _ = real_bag
    assert summary.topics[bag.TOPIC_TF_STATIC].durability == 'transient_local'
    assert summary.topics[bag.TOPIC_IMAGE].durability == 'volatile'
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
           for t in meta['topics_with_message_count']}
    assert qos[bag.TOPIC_TF_STATIC][0]['durability'] == 'transient_local'
    assert qos[bag.TOPIC_TF_STATIC][0]['reliability'] == 'reliable'
    with Reader(out) as reader:
        conn = reader.topics[bag.TOPIC_TF_STATIC].connections[0]
        assert conn.ext.offered_qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'


def test_real_drive_camera(real_bag, kitti_drive_dir):
    _, _, _, messages = real_bag
    drive = kitti.KittiDrive(kitti_drive_dir)
    for i, (_, msg, _) in enumerate(messages[bag.TOPIC_IMAGE]):
        assert msg.encoding == 'rgb8' and msg.header.frame_id == bag.FRAME_CAMERA
        np.testing.assert_array_equal(msgconv.image_to_numpy(msg),
                                      _png_rgb(kitti_drive_dir / 'image_02' / 'data'
                                               / f'{i:010d}.png'))
    for _, info, _ in messages[bag.TOPIC_CAMERA_INFO]:
        K, size = msgconv.camera_info_to_K(info)
        assert size == (1242, 375) and info.header.frame_id == bag.FRAME_CAMERA
        np.testing.assert_array_equal(K, drive.calib.P_rect_02[:, :3])
        np.testing.assert_array_equal(np.asarray(info.p).reshape(3, 4), drive.calib.P_rect_02)
        np.testing.assert_array_equal(np.asarray(info.r).reshape(3, 3), drive.calib.R_rect_00)
        assert info.distortion_model == 'plumb_bob'
        np.testing.assert_array_equal(info.d, np.zeros(5))


def test_real_drive_pointcloud(real_bag, kitti_drive_dir):
    _, _, _, messages = real_bag
    for i, (_, msg, _) in enumerate(messages[bag.TOPIC_POINTS]):
        scan = np.fromfile(kitti_drive_dir / 'velodyne_points' / 'data' / f'{i:010d}.bin',
                           dtype='<f4').reshape(-1, 4)
        assert msg.header.frame_id == bag.FRAME_VELO and msg.width == len(scan) > 100_000
        assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'intensity']
        np.testing.assert_array_equal(
            msgconv.pointcloud2_to_numpy(msg, ('x', 'y', 'z', 'intensity')), scan)


def test_real_drive_oxts(real_bag, kitti_drive_dir):
    _, _, _, messages = real_bag
    drive = kitti.KittiDrive(kitti_drive_dir)
    records = drive.oxts_records
    poses = kitti.oxts_poses(records)
    for i, (_, msg, _) in enumerate(messages[bag.TOPIC_IMU]):
        r = records[i]
        sample = msgconv.imu_to_sample(msg)
        assert msg.header.frame_id == bag.FRAME_IMU
        np.testing.assert_array_equal(sample.angular_velocity, [r.wx, r.wy, r.wz])
        np.testing.assert_array_equal(sample.linear_acceleration, [r.ax, r.ay, r.az])
        np.testing.assert_allclose(msgconv.quaternion_xyzw_to_matrix(sample.orientation_xyzw),
                                   bag.rpy_to_matrix(r.roll, r.pitch, r.yaw), atol=1e-12)
        np.testing.assert_allclose(np.asarray(msg.orientation_covariance).reshape(3, 3),
                                   np.diag(bag.ORIENTATION_VARIANCE), rtol=1e-12)
        assert np.diag(np.asarray(msg.angular_velocity_covariance).reshape(3, 3)).min() > 0
        assert np.diag(np.asarray(msg.linear_acceleration_covariance).reshape(3, 3)).min() > 0
    for i, (_, msg, _) in enumerate(messages[bag.TOPIC_GPS_VEL]):
        r = records[i]
        _, linear, angular = msgconv.twist_to_velocity(msg)
        assert msg.header.frame_id == bag.FRAME_IMU
        np.testing.assert_allclose(np.linalg.norm(linear), np.linalg.norm([r.vf, r.vl, r.vu]),
                                   rtol=1e-12)
        np.testing.assert_allclose(bag.rpy_to_matrix(r.roll, r.pitch, 0.0) @ linear,
                                   [r.vf, r.vl, r.vu], atol=1e-12)
        np.testing.assert_array_equal(angular, [r.wx, r.wy, r.wz])
    for i, (_, msg, _) in enumerate(messages[bag.TOPIC_TF]):
        (tf,) = msg.transforms
        assert (tf.header.frame_id, tf.child_frame_id) == (bag.FRAME_WORLD, bag.FRAME_BASE)
        np.testing.assert_allclose(msgconv.transform_to_matrix(tf), poses[i], atol=1e-9)
    (_, static, _), = messages[bag.TOPIC_TF_STATIC]
    chain = {(t.header.frame_id, t.child_frame_id): msgconv.transform_to_matrix(t)
             for t in static.transforms}
    assert set(chain) == {(bag.FRAME_BASE, bag.FRAME_IMU), (bag.FRAME_IMU, bag.FRAME_VELO),
                          (bag.FRAME_VELO, bag.FRAME_CAMERA)}
    T_base_camera = (chain[bag.FRAME_BASE, bag.FRAME_IMU] @ chain[bag.FRAME_IMU, bag.FRAME_VELO]
                     @ chain[bag.FRAME_VELO, bag.FRAME_CAMERA])
    # KITTI's calibrated rotations are orthonormal to ~1e-9 only; a quaternion cannot carry that.
    np.testing.assert_allclose(T_base_camera @ drive.calib.T_cam2_imu, np.eye(4), atol=1e-7)


def test_real_drive_deserializes_with_rclpy(real_bag):
    _, _, _, messages = real_bag
    # tf2_msgs has no PyPI wheel here, so /tf and /tf_static are checked with rosbags only.
    for topic in FRAME_TOPICS[:-1]:
        _, original, raw = messages[topic][0]
        msgtype = type(original).__msgtype__
        msg = deserialize_message(raw, RCLPY.message_class(msgtype))
        assert msgconv.stamp_to_ns(msg.header.stamp) == msgconv.stamp_to_ns(
            original.header.stamp)
        assert msg.header.frame_id == original.header.frame_id
        if topic == bag.TOPIC_IMAGE:
            np.testing.assert_array_equal(msgconv.image_to_rgb(msg),
                                          msgconv.image_to_rgb(original))
        if topic == bag.TOPIC_POINTS:
            np.testing.assert_array_equal(msgconv.pointcloud2_to_numpy(msg),
                                          msgconv.pointcloud2_to_numpy(original))
        if topic == bag.TOPIC_IMU:
            np.testing.assert_array_equal(msgconv.imu_to_sample(msg).orientation_xyzw,
                                          msgconv.imu_to_sample(original).orientation_xyzw)


# --------------------------------------------------------------------------- OXTS frames

def test_rpy_matches_kitti_poses(kitti_drive_dir):
    records = kitti.KittiDrive(kitti_drive_dir).oxts_records
    poses = kitti.oxts_poses(records)
    R0 = bag.rpy_to_matrix(records[0].roll, records[0].pitch, records[0].yaw)
    for r, pose in zip(records, poses):
        np.testing.assert_allclose(R0 @ pose[:3, :3], bag.rpy_to_matrix(r.roll, r.pitch, r.yaw),
                                   atol=1e-12)
    np.testing.assert_allclose(bag.rpy_to_matrix(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-15)
    # Positive pitch is front down (KITTI dataformat): the forward axis points below horizon.
    assert (bag.rpy_to_matrix(0, 0.1, 0) @ [1, 0, 0])[2] < 0


def test_body_frame_fields_are_the_tilted_triad(kitti_drive_dir):
    # ax/ay/az rotated by roll and pitch give the level af/al/au: the x/y/z triad is the body
    # frame (imu_link), the f/l/u triad is not (it differs by tilted gravity, ~0.3 m/s^2).
    for r in kitti.KittiDrive(kitti_drive_dir).oxts_records:
        level_R_body = bag.rpy_to_matrix(r.roll, r.pitch, 0.0)
        sample = bag.oxts_to_imu_sample(r, 0)
        np.testing.assert_allclose(level_R_body @ sample.linear_acceleration,
                                   [r.af, r.al, r.au], atol=0.01)
        np.testing.assert_allclose(level_R_body @ sample.angular_velocity,
                                   [r.wf, r.wl, r.wu], atol=1e-5)
    assert abs(r.ay - r.al) > 0.1


def test_body_velocity_known_answer():
    values = np.zeros(len(kitti.OXTS_FIELDS))
    for name, value in (('pitch', 0.2), ('vf', 10.0), ('wx', 0.5)):
        values[kitti.OXTS_FIELDS.index(name)] = value
    record = kitti.OxtsRecord.from_array(values)
    linear, angular = bag.oxts_body_velocity(record)
    np.testing.assert_allclose(linear, [10 * math.cos(0.2), 0, 10 * math.sin(0.2)], atol=1e-12)
    np.testing.assert_array_equal(angular, [0.5, 0, 0])


# --------------------------------------------------------------------------- small drives

def test_frames_option_and_sqlite(small_drive, tmp_path):
    summary = bag.convert_drive(small_drive, tmp_path / 'out', storage='sqlite3', frames=2,
                                progress=False)
    assert summary.storage == 'sqlite3'
    assert {t: s.count for t, s in summary.topics.items()} == {
        **dict.fromkeys(FRAME_TOPICS, 2), bag.TOPIC_TF_STATIC: 1}


def test_oxts_100hz_feeds_imu(small_drive, tmp_path):
    stamps, records = kitti.read_oxts_dir(small_drive / 'oxts')
    fine_ns = stamps[0] - 20_000_000 + 10_000_000 * np.arange(26)
    fine = []
    for k in range(len(fine_ns)):
        values = records[0].as_array()
        values[kitti.OXTS_FIELDS.index('wz')] = 0.001 * k
        fine.append(kitti.OxtsRecord.from_array(values))
    kitti.write_oxts_dir(small_drive / bag.OXTS_100HZ_DIR, fine_ns, fine)
    out = tmp_path / 'out'
    summary = bag.convert_drive(small_drive, out, progress=False)
    keep = fine_ns <= stamps[-1]
    assert summary.topics[bag.TOPIC_IMU].count == keep.sum() == 23
    assert summary.topics[bag.TOPIC_IMAGE].count == 3
    imu = _read_all(out)[bag.TOPIC_IMU]
    np.testing.assert_array_equal([s for s, _, _ in imu], fine_ns[keep])
    np.testing.assert_allclose([m.angular_velocity.z for _, m, _ in imu],
                               0.001 * np.arange(23), atol=1e-12)
    assert summary.start_ns == fine_ns[0]


def test_degraded_streams(small_drive, tmp_path, capsys):
    out = tmp_path / 'out'
    rc = cli.main(['convert', str(small_drive), str(out), '--degrade', 'sr,denoise',
                   '--degrade', 'deblur', '--seed', '5', '--no-progress'])
    assert rc == 0
    printed = capsys.readouterr().out
    assert bag.degraded_image_topic('sr') in printed and 'transient_local' in printed
    messages = _read_all(out)
    calib = kitti.KittiDrive(small_drive).calib
    for task in degrade.TASKS:
        images = messages[bag.degraded_image_topic(task)]
        infos = messages[bag.degraded_camera_info_topic(task)]
        assert len(images) == len(infos) == 3
        for i, ((stamp, msg, _), (info_stamp, info, _)) in enumerate(zip(images, infos)):
            raw = _png_rgb(small_drive / 'image_02' / 'data' / f'{i:010d}.png')
            want = degrade.degrade(raw, task, rng=np.random.default_rng(5 + i))
            assert stamp == info_stamp == messages[bag.TOPIC_IMAGE][i][0]
            np.testing.assert_array_equal(msgconv.image_to_numpy(msg), want)
            K, size = msgconv.camera_info_to_K(info)
            assert size == (want.shape[1], want.shape[0])
            np.testing.assert_allclose(K, degrade.degraded_intrinsics(calib.K, task),
                                       rtol=1e-12)
    _, sr_info, _ = messages[bag.degraded_camera_info_topic('sr')][0]
    K, size = msgconv.camera_info_to_K(sr_info)
    assert size == (310, 93)
    fx, cx = calib.K[0, 0], calib.K[0, 2]
    np.testing.assert_allclose(K[0, [0, 2]], [fx / 4, (cx + 0.5) / 4 - 0.5], rtol=1e-12)
    P = np.asarray(sr_info.p).reshape(3, 4)
    np.testing.assert_allclose(P[:, :3], K, rtol=1e-12)
    np.testing.assert_allclose(P[0, 3], calib.P_rect_02[0, 3] / 4 - 0.375
                               * calib.P_rect_02[2, 3], rtol=1e-12)
    # Denoise noise differs between frames (seed + i), so frames 0 and 1 are not the same draw.
    noisy = [msgconv.image_to_numpy(m).astype(int) for _, m, _ in
             messages[bag.degraded_image_topic('denoise')][:2]]
    clean = [msgconv.image_to_numpy(m[1]).astype(int) for m in messages[bag.TOPIC_IMAGE][:2]]
    assert not np.array_equal(noisy[0] - clean[0], noisy[1] - clean[1])


def _leftovers(folder: Path) -> 'list[str]':
    return sorted(p.name for p in folder.iterdir())


def test_corrupt_scan_leaves_nothing(small_drive, tmp_path, kitti_drive_dir):
    bad = small_drive / 'velodyne_points' / 'data' / '0000000001.bin'
    bad.unlink()
    bad.write_bytes((kitti_drive_dir / 'velodyne_points' / 'data' / bad.name).read_bytes()[:1003])
    outdir = tmp_path / 'bags'
    outdir.mkdir()
    with pytest.raises(DataError, match='0000000001.bin: size 1003 bytes') as info:
        bag.convert_drive(small_drive, outdir / 'out', progress=False)
    assert info.value.path == bad
    assert _leftovers(outdir) == []


def test_non_increasing_stamps(small_drive, tmp_path):
    stamps_file = small_drive / 'oxts' / 'timestamps.txt'
    lines = stamps_file.read_text().splitlines()
    stamps_file.write_text('\n'.join([lines[0], lines[2], lines[1]]) + '\n')
    with pytest.raises(DataError, match='timestamps do not strictly increase \\(line 3\\)') \
            as info:
        bag.convert_drive(small_drive, tmp_path / 'out', progress=False)
    assert info.value.path == stamps_file
    assert _leftovers(tmp_path) == ['in']


def test_existing_bag_needs_force(small_drive, tmp_path):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'old.txt').write_text('old')
    with pytest.raises(DataError, match='already exists \\(use --force'):
        bag.convert_drive(small_drive, out, progress=False)
    assert _leftovers(out) == ['old.txt']
    summary = bag.convert_drive(small_drive, out, frames=1, force=True, progress=False)
    assert summary.topics[bag.TOPIC_IMAGE].count == 1
    assert 'old.txt' not in _leftovers(out)
    assert _leftovers(tmp_path) == ['in', 'out']


@pytest.mark.parametrize('kwargs, match', [
    ({'storage': 'rosbag1'}, 'storage must be one of'),
    ({'degrade': ['upscale']}, "unknown degradation 'upscale'"),
    ({'frames': 0}, 'frames must be >= 1'),
])
def test_bad_options(small_drive, tmp_path, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        bag.convert_drive(small_drive, tmp_path / 'out', progress=False, **kwargs)


def test_cli_errors(small_drive, tmp_path, capsys):
    rc = cli.main(['convert', str(tmp_path / 'nope'), str(tmp_path / 'out')])
    err = capsys.readouterr().err
    assert rc == 1 and err.count('\n') == 1
    assert err.startswith('sparse-enhance convert: error: ') and 'drive folder not found' in err
    (tmp_path / 'out').mkdir()
    rc = cli.main(['convert', str(small_drive), str(tmp_path / 'out'), '--no-progress'])
    err = capsys.readouterr().err
    assert rc == 1 and 'already exists' in err and err.count('\n') == 1


def test_summarize_not_a_bag(tmp_path):
    with pytest.raises(DataError, match='not a readable rosbag2'):
        bag.summarize_bag(tmp_path)


def test_iter_bag_messages(small_drive, tmp_path):
    out = tmp_path / 'out'
    bag.convert_drive(small_drive, out, progress=False)
    items = list(bag.iter_bag_messages(out, [bag.TOPIC_IMU, bag.TOPIC_TF_STATIC]))
    assert [topic for topic, _, _, _ in items] == [bag.TOPIC_TF_STATIC] + [bag.TOPIC_IMU] * 3
    assert items[1][1] == 'sensor_msgs/msg/Imu'
    assert msgconv.imu_to_sample(items[1][3]).stamp_ns == items[1][2]


def test_cli_progress_bar_on_stderr(small_drive, tmp_path, capsys):
    assert cli.main(['convert', str(small_drive), str(tmp_path / 'out'), '--frames', '2']) == 0
    captured = capsys.readouterr()
    assert 'convert' in captured.err and '2/2' in captured.err
    assert '2/2' not in captured.out and bag.TOPIC_IMAGE in captured.out


@pytest.mark.slow
def test_synthetic_drive(tmp_path):
    synthetic = pytest.importorskip('sparse_enhance.data.synthetic')
    drive = synthetic.generate_drive(tmp_path / 'syn', frames=2, seed=0, progress=False)
    out = tmp_path / 'bag'
    summary = bag.convert_drive(drive, out, degrade=['sr'], progress=False)
    imu_ns, imu_records = kitti.read_oxts_dir(drive / bag.OXTS_100HZ_DIR)
    keep = imu_ns <= kitti.KittiDrive(drive).oxts_stamps_ns[-1]
    assert summary.topics[bag.TOPIC_IMU].count == keep.sum() > 2
    assert summary.topics[bag.TOPIC_IMAGE].count == 2
    messages = _read_all(out)
    for (stamp, msg, _), record, want_ns in zip(messages[bag.TOPIC_IMU], imu_records, imu_ns):
        assert stamp == want_ns
        np.testing.assert_array_equal(msgconv.imu_to_sample(msg).angular_velocity,
                                      [record.wx, record.wy, record.wz])
    _, low, _ = messages[bag.degraded_image_topic('sr')][0]
    assert (low.width, low.height) == (310, 93)
    np.testing.assert_array_equal(msgconv.image_to_numpy(messages[bag.TOPIC_IMAGE][0][1]),
                                  _png_rgb(drive / 'image_02' / 'data' / '0000000000.png'))


@pytest.mark.parametrize('storage', bag.STORAGES)
def test_staged_bag_names_the_data_file_after_the_bag(tmp_path, storage):
    from rosbags.rosbag2 import StoragePlugin, Writer

    def write(out, **kwargs):
        with bag.staged_bag(out, **kwargs) as path, \
                Writer(path, version=9, storage_plugin=StoragePlugin[storage.upper()]) as w:
            conn = w.add_connection('/a', 'std_msgs/msg/String', typestore=TYPESTORE)
            w.write(conn, 1, TYPESTORE.serialize_cdr(
                TYPESTORE.types['std_msgs/msg/String'](data='x'), 'std_msgs/msg/String'))

    out = tmp_path / 'rec'
    write(out)
    suffix = '.mcap' if storage == 'mcap' else '.db3'
    assert sorted(p.name for p in out.iterdir()) == ['metadata.yaml', f'rec{suffix}']
    assert [p.name for p in tmp_path.iterdir()] == ['rec']
    assert bag.summarize_bag(out).topics['/a'].count == 1
    with pytest.raises(DataError, match='already exists'):
        write(out)
    with pytest.raises(RuntimeError, match='boom'):
        with bag.staged_bag(out, force=True):
            raise RuntimeError('boom')
    assert [p.name for p in tmp_path.iterdir()] == ['rec']  # the old bag is kept
    write(out, force=True)
    assert [p.name for p in tmp_path.iterdir()] == ['rec']
