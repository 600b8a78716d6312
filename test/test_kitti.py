"""Tests of the KITTI raw reader and writers (sparse_enhance.data.kitti)."""

import calendar
import dataclasses
import filecmp
import logging
import math
from pathlib import Path
import shutil

import numpy as np
from PIL import Image
import pytest

from sparse_enhance.data import kitti
from sparse_enhance.data.kitti import KittiCalibration, KittiDrive, OXTS_FIELDS, OxtsRecord
from sparse_enhance.errors import ConfigError, DataError

CALIB_FILES = (kitti.CAM_TO_CAM, kitti.VELO_TO_CAM, kitti.IMU_TO_VELO)
FIRST_OXTS_STAMP = '2011-09-26 14:19:35.668269525'


def _ns(text: str) -> int:
    seconds, fraction = text.split('.')
    whole = calendar.timegm(
        tuple(int(v) for v in seconds.replace('-', ' ').replace(':', ' ').split()) + (0, 0, 0))
    return whole * 10**9 + int(fraction.ljust(9, '0'))


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _random_rotation(rng)
    T[:3, 3] = rng.normal(size=3)
    return T


def _random_record(rng: np.random.Generator) -> OxtsRecord:
    values = rng.normal(size=len(OXTS_FIELDS))
    values[0], values[1] = 49.0 + 0.01 * values[0], 8.4 + 0.01 * values[1]
    values[-5:] = rng.integers(0, 10, size=5)
    return OxtsRecord.from_array(values)


def _tiny_calibration() -> KittiCalibration:
    real = kitti.kitti_2011_09_26_calibration()
    P = real.P_rect_02.copy()
    P[:2, :3] /= 100.0
    return KittiCalibration.from_matrices(P_rect_02=P, R_rect_00=real.R_rect_00,
                                          T_cam0_velo=real.T_cam0_velo,
                                          T_velo_imu=real.T_velo_imu, image_size=(8, 6))


def _write_tiny_drive(root: Path, frames: int = 3, seed: int = 0) -> dict:
    """Write a 3-frame, 8x6 drive in the KITTI layout and return what was written."""
    rng = np.random.default_rng(seed)
    drive = root / '2011_09_26' / '2011_09_26_drive_9999_sync'
    calib = _tiny_calibration()
    kitti.write_calibration(drive.parent, calib)
    images = rng.integers(0, 256, size=(frames, 6, 8, 3), dtype=np.uint8)
    scans = [rng.normal(size=(5 + i, 4)).astype(np.float32) for i in range(frames)]
    records = [_random_record(rng) for _ in range(frames)]
    stamps = 1317046775668269525 + np.arange(frames, dtype=np.int64) * 100_000_000
    for sensor in ('image_02', 'velodyne_points'):
        (drive / sensor / 'data').mkdir(parents=True)
    for i in range(frames):
        Image.fromarray(images[i]).save(drive / 'image_02' / 'data' / f'{i:010d}.png')
        scans[i].tofile(drive / 'velodyne_points' / 'data' / f'{i:010d}.bin')
    kitti.write_oxts_dir(drive / 'oxts', stamps, records)
    return {'drive': drive, 'calib': calib, 'images': images, 'scans': scans,
            'records': records, 'stamps': stamps}


@pytest.fixture
def tiny(tmp_path: Path) -> dict:
    return _write_tiny_drive(tmp_path)


# --- the real drive -----------------------------------------------------------------------

def test_real_drive_known_answers(kitti_drive_dir: Path) -> None:
    drive = KittiDrive(kitti_drive_dir)
    assert drive.num_frames == len(drive) == 20
    assert drive.calib.image_size == (1242, 375)
    np.testing.assert_allclose(drive.calib.K, [[721.5377, 0.0, 609.5593],
                                               [0.0, 721.5377, 172.854],
                                               [0.0, 0.0, 1.0]], rtol=0, atol=1e-12)
    image = drive.image(0)
    assert image.shape == (375, 1242, 3) and image.dtype == np.uint8
    assert drive.image_path(3).name == '0000000003.png'
    for index, count in ((0, 114_278), (19, 111_732)):
        scan = drive.scan(index)
        assert scan.dtype == np.float32 and scan.shape == (count, 4)
        assert np.all(np.isfinite(scan))
        assert scan[:, 3].min() >= 0.0 and scan[:, 3].max() <= 1.0
    first = drive.oxts(0)
    assert first.lat == 49.014323937889 and first.lon == 8.3527311915474
    assert first.numsats == 5 and isinstance(first.navstat, int)
    poses = drive.oxts_poses()
    assert poses.shape == (20, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), rtol=0, atol=1e-12)
    # SOURCE.md: OXTS displacement frames 0-5 = 1.23 m (ICP on the scans: 1.20 m).
    travelled = np.linalg.norm(poses[5, :3, 3] - poses[0, :3, 3])
    assert travelled == pytest.approx(1.23, abs=0.02)
    # The car drives forward (IMU x): almost all of the displacement is along x.
    assert poses[5, 0, 3] > 0.99 * travelled


def test_real_drive_timestamp_fallback_warns(kitti_drive_dir: Path,
                                             caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger='sparse_enhance.data.kitti'):
        drive = KittiDrive(kitti_drive_dir)
    assert len(drive.warnings) == 2
    assert any('image_02/timestamps.txt missing' in w for w in drive.warnings)
    assert any('velodyne_points/timestamps.txt missing' in w for w in drive.warnings)
    assert [r.getMessage() for r in caplog.records] == drive.warnings
    assert drive.oxts_stamps_ns.dtype == np.int64
    assert drive.oxts_stamps_ns[0] == _ns(FIRST_OXTS_STAMP)
    # The OXTS stamps step 100 / 110 ms (nearest 100 Hz sample); the camera gets the steady
    # grid through them, within 6 ms of each, and the Velodyne the camera's stamps.
    assert set(np.round(np.diff(drive.oxts_stamps_ns) / 1e7).astype(int)) == {10, 11}
    spacing = np.diff(drive.camera_stamps_ns)
    assert spacing.max() - spacing.min() <= 1
    assert 103.2e6 < spacing.mean() < 103.6e6
    assert np.abs(drive.camera_stamps_ns - drive.oxts_stamps_ns).max() <= 6_000_000
    np.testing.assert_array_equal(drive.velodyne_stamps_ns, drive.camera_stamps_ns)


def test_real_drive_uses_the_nonholonomic_velocity_model(kitti_drive_dir: Path) -> None:
    drive = KittiDrive(kitti_drive_dir)
    assert drive.velocity_model == 'nonholonomic'
    # Why: a steady ~1.1 deg sideslip in the OXTS velocity while driving straight.
    slips = [math.degrees(math.atan2(r.vl, r.vf)) for r in drive.oxts_records]
    assert -1.3 < float(np.median(slips)) < -0.8


def test_regular_stamps_recover_a_steady_clock_from_10_ms_samples() -> None:
    true = 1_317_000_000_000_000_000 + np.arange(20, dtype=np.int64) * 103_300_000
    nearest_sample = (true + 5_000_000) // 10_000_000 * 10_000_000
    fitted = kitti.regular_stamps(nearest_sample)
    assert np.abs(fitted - true).max() < 3_000_000
    assert np.abs(fitted - nearest_sample).max() <= 5_000_000
    assert np.ptp(np.diff(fitted)) <= 1


def test_regular_stamps_keep_uneven_stamps() -> None:
    stamps = np.array([0, 100, 200, 400, 500], np.int64) * 1_000_000   # a dropped frame
    np.testing.assert_array_equal(kitti.regular_stamps(stamps), stamps)
    np.testing.assert_array_equal(kitti.regular_stamps(stamps[:2]), stamps[:2])


def test_real_calibration_matches_constants_and_rewrites_byte_for_byte(
        kitti_drive_dir: Path, tmp_path: Path) -> None:
    real = kitti.load_calibration(kitti_drive_dir.parent)
    assert real == kitti.kitti_2011_09_26_calibration()
    kitti.write_calibration(tmp_path, real)
    for name in CALIB_FILES:
        assert filecmp.cmp(tmp_path / name, kitti_drive_dir.parent / name, shallow=False), name


def test_real_oxts_rewrites_byte_for_byte(kitti_drive_dir: Path, tmp_path: Path) -> None:
    stamps, records = kitti.read_oxts_dir(kitti_drive_dir / 'oxts')
    kitti.write_oxts_dir(tmp_path / 'oxts', stamps, records)
    for name in ['timestamps.txt'] + [f'data/{i:010d}.txt' for i in range(20)]:
        assert filecmp.cmp(tmp_path / 'oxts' / name, kitti_drive_dir / 'oxts' / name,
                           shallow=False), name


def test_real_lidar_projects_into_the_image(kitti_drive_dir: Path) -> None:
    drive = KittiDrive(kitti_drive_dir)
    points = drive.scan(0)[:, :3].astype(np.float64)
    ahead = points[points[:, 0] > 5.0]
    p_cam = ahead @ drive.calib.T_cam2_velo[:3, :3].T + drive.calib.T_cam2_velo[:3, 3]
    uv = p_cam @ drive.calib.K.T
    u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    inside = (u >= 0) & (u < 1242) & (v >= 0) & (v < 375)
    # The HDL-64E's 26.9 deg vertical field of view covers the lower part of the image only.
    assert inside.sum() > 12_000 and inside.mean() > 0.7
    assert np.percentile(v[inside], 5) > 100.0


# --- calibration ---------------------------------------------------------------------------

@pytest.mark.parametrize('calib_name', ['real', 'perturbed'])
def test_projection_identity(calib_name: str) -> None:
    rng = np.random.default_rng(0)
    calib = kitti.kitti_2011_09_26_calibration()
    if calib_name == 'perturbed':
        P = calib.P_rect_02.copy()
        P[:, 3] = rng.normal(size=3) * [50.0, 5.0, 0.01]
        calib = KittiCalibration.from_matrices(
            P_rect_02=P, R_rect_00=_random_rotation(rng), T_cam0_velo=_random_pose(rng),
            T_velo_imu=_random_pose(rng), image_size=(1242, 375))
    points = np.vstack([rng.uniform(-40, 40, size=(3, 200)), np.ones((1, 200))])
    R_rect = np.eye(4)
    R_rect[:3, :3] = calib.R_rect_00
    expected = calib.P_rect_02 @ R_rect @ calib.T_cam0_velo @ points
    actual = calib.K @ (calib.T_cam2_velo @ points)[:3]
    np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(calib.T_cam2_imu, calib.T_cam2_velo @ calib.T_velo_imu,
                               rtol=0, atol=1e-15)
    np.testing.assert_array_equal(calib.K, calib.P_rect_02[:, :3])


def test_cam2_translation_against_devkit() -> None:
    calib = kitti.kitti_2011_09_26_calibration()
    t = np.linalg.solve(calib.K, calib.P_rect_02[:, 3])
    T_rect2 = calib.T_cam2_velo @ np.linalg.inv(calib.T_cam0_velo)
    np.testing.assert_allclose(T_rect2[:3, 3], t, rtol=0, atol=1e-12)
    # The devkit keeps only t_x = P[0, 3] / fx = 6.22 cm; solving K t = P[:, 3] moves it by the
    # cx * t_z term (2.3 mm) and adds t_y, t_z.
    devkit_tx = calib.P_rect_02[0, 3] / calib.P_rect_02[0, 0]
    assert devkit_tx == pytest.approx(0.062169004, abs=1e-9)
    assert abs(t[0] - devkit_tx) < 3e-3 and abs(t[1]) < 1e-3 and abs(t[2] - 0.002745884) < 1e-12
    # Velodyne forward (x) is the camera's optical axis (z); Velodyne up (z) is camera -y.
    np.testing.assert_allclose(calib.T_cam2_velo[:3, :3] @ [1, 0, 0], [0, 0, 1], atol=0.02)
    np.testing.assert_allclose(calib.T_cam2_velo[:3, :3] @ [0, 0, 1], [0, -1, 0], atol=0.02)


def test_calibration_roundtrip_full_precision(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    P = kitti.kitti_2011_09_26_calibration().P_rect_02 * (1 + 1e-9 * rng.normal(size=(3, 4)))
    P[1, 0] = P[2, 0] = P[2, 1] = 0.0
    P[2, 2] = 1.0
    calib = KittiCalibration.from_matrices(
        P_rect_02=P, R_rect_00=_random_rotation(rng), T_cam0_velo=_random_pose(rng),
        T_velo_imu=_random_pose(rng), image_size=(640, 480))
    kitti.write_calibration(tmp_path, calib)
    assert kitti.load_calibration(tmp_path) == calib
    assert calib != kitti.kitti_2011_09_26_calibration()
    text = (tmp_path / kitti.CAM_TO_CAM).read_text()
    assert 'S_rect_03: 6.400000e+02 4.800000e+02\n' in text
    assert text.startswith('calib_time: ')


def test_calibration_is_read_only_and_checked() -> None:
    calib = kitti.kitti_2011_09_26_calibration()
    with pytest.raises(ValueError, match='read-only'):
        calib.K[0, 0] = 1.0
    with pytest.raises(ConfigError, match='T_cam2_velo is inconsistent'):
        KittiCalibration(K=calib.K, P_rect_02=calib.P_rect_02, R_rect_00=calib.R_rect_00,
                         T_cam0_velo=calib.T_cam0_velo, T_velo_imu=calib.T_velo_imu,
                         T_cam2_velo=np.eye(4), T_cam2_imu=calib.T_cam2_imu,
                         image_size=calib.image_size)
    with pytest.raises(ConfigError, match=r'P_rect_02 must have shape \(3, 4\)'):
        KittiCalibration.from_matrices(P_rect_02=np.eye(3), R_rect_00=np.eye(3),
                                       T_cam0_velo=np.eye(4), T_velo_imu=np.eye(4),
                                       image_size=(10, 10))


@pytest.mark.parametrize('name, old, new, match', [
    (kitti.CAM_TO_CAM, 'P_rect_02:', 'P_rect_2:', "missing key 'P_rect_02'"),
    (kitti.CAM_TO_CAM, 'P_rect_02: 7.215377e+02 ', 'P_rect_02: ',
     "key 'P_rect_02': expected 12 values, got 11"),
    (kitti.CAM_TO_CAM, 'S_rect_02: 1.242000e+03', 'S_rect_02: 1.242500e+03',
     'not a positive integer size'),
    (kitti.VELO_TO_CAM, 'T: -4.069766e-03', 'T: abc', "key 'T': values are not numbers"),
    (kitti.IMU_TO_VELO, 'R: ', 'R ', 'line 2: expected "key: values"'),
])
def test_load_calibration_errors_name_the_file(tmp_path: Path, name: str, old: str, new: str,
                                               match: str) -> None:
    kitti.write_calibration(tmp_path, kitti.kitti_2011_09_26_calibration())
    text = (tmp_path / name).read_text()
    assert old in text
    (tmp_path / name).write_text(text.replace(old, new, 1))
    with pytest.raises(DataError, match=match) as info:
        kitti.load_calibration(tmp_path)
    assert info.value.path == tmp_path / name


def test_load_calibration_missing_file(tmp_path: Path) -> None:
    kitti.write_calibration(tmp_path, kitti.kitti_2011_09_26_calibration())
    (tmp_path / kitti.IMU_TO_VELO).unlink()
    with pytest.raises(DataError, match='calib_imu_to_velo.txt: calibration file not found'):
        kitti.load_calibration(tmp_path)


# --- timestamps ----------------------------------------------------------------------------

def test_read_timestamps_full_nanosecond_precision(tmp_path: Path) -> None:
    path = tmp_path / 'timestamps.txt'
    path.write_text('2011-09-26 13:02:44.334218817\n2011-09-26 13:02:44.3\n'
                    '2011-09-26 13:02:45\n\n')
    stamps = kitti.read_timestamps(path)
    assert stamps.dtype == np.int64
    # 1317042164334218817 is not representable in float64: a float path would lose the ns.
    assert float(1317042164334218817) != 1317042164334218817
    assert stamps.tolist() == [_ns('2011-09-26 13:02:44.334218817'),
                               _ns('2011-09-26 13:02:44.3'), _ns('2011-09-26 13:02:45.0')]
    assert stamps[0] == 1317042164334218817


def test_timestamps_roundtrip_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    stamps = np.sort(rng.integers(1_300_000_000 * 10**9, 1_400_000_000 * 10**9, size=500))
    path = tmp_path / 'timestamps.txt'
    kitti.write_timestamps(path, stamps)
    np.testing.assert_array_equal(kitti.read_timestamps(path), stamps)
    kitti.write_timestamps(path, np.array([_ns(FIRST_OXTS_STAMP)]))
    assert path.read_text() == FIRST_OXTS_STAMP + '\n'


def test_real_velodyne_timestamps_format(kitti_drive_dir: Path) -> None:
    extras = kitti_drive_dir.parents[1] / 'extras' / '2011_09_26_drive_0001_sync_metadata'
    velo = extras / 'velodyne_points'
    if not velo.is_dir():
        pytest.skip('extras/ not present')
    middle = kitti.read_timestamps(velo / 'timestamps.txt')
    start = kitti.read_timestamps(velo / 'timestamps_start.txt')
    end = kitti.read_timestamps(velo / 'timestamps_end.txt')
    assert middle.shape == start.shape == end.shape == (108,)
    # The forward-facing time is the middle of the sweep (the reader's fallback).
    assert np.abs(start + (end - start) // 2 - middle).max() < 2_000_000


@pytest.mark.parametrize('content, match', [
    ('2011-09-26 13:02:44.334218817\n2011-09-26 13:02:44,5\n', 'line 2: not a timestamp'),
    ('2011-09-26T13:02:44.334218817\n', 'line 1: not a timestamp'),
    ('2011-09-26 13:02:44.3342188170\n', 'line 1: not a timestamp'),
    ('2011-13-26 13:02:44.33\n', 'invalid timestamp'),
])
def test_read_timestamps_errors(tmp_path: Path, content: str, match: str) -> None:
    path = tmp_path / 'timestamps.txt'
    path.write_text(content)
    with pytest.raises(DataError, match=match) as info:
        kitti.read_timestamps(path)
    assert info.value.path == path


# --- OXTS ----------------------------------------------------------------------------------

def test_oxts_record_array_roundtrip() -> None:
    record = _random_record(np.random.default_rng(0))
    values = record.as_array()
    assert values.shape == (30,) and values.dtype == np.float64
    assert OxtsRecord.from_array(values) == record
    assert tuple(f.name for f in dataclasses.fields(OxtsRecord)) == OXTS_FIELDS
    assert OXTS_FIELDS[13] == 'az' and OXTS_FIELDS[-1] == 'orimode'
    with pytest.raises(ConfigError, match='needs 30 values, got 29'):
        OxtsRecord.from_array(values[:29])
    values[-1] = 0.5
    with pytest.raises(ConfigError, match='must be integers'):
        OxtsRecord.from_array(values)


def test_oxts_dir_roundtrip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    records = [_random_record(rng) for _ in range(12)]
    stamps = 1317046775668269525 + np.arange(12, dtype=np.int64) * 10_000_017
    kitti.write_oxts_dir(tmp_path / 'oxts_100hz', stamps, records)
    assert (tmp_path / 'oxts_100hz' / 'data' / '0000000011.txt').is_file()
    assert 'az:    acceleration in z' in (tmp_path / 'oxts_100hz' / 'dataformat.txt').read_text()
    read_stamps, read_records = kitti.read_oxts_dir(tmp_path / 'oxts_100hz')
    np.testing.assert_array_equal(read_stamps, stamps)
    assert read_records == records
    with pytest.raises(ConfigError, match='12 stamps for 11 OXTS records'):
        kitti.write_oxts_dir(tmp_path / 'bad', stamps, records[:11])


def test_read_oxts_dir_count_mismatch(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    kitti.write_oxts_dir(tmp_path, np.arange(3, dtype=np.int64),
                         [_random_record(rng) for _ in range(3)])
    (tmp_path / 'data' / '0000000002.txt').unlink()
    with pytest.raises(DataError, match='3 stamps but 2 files'):
        kitti.read_oxts_dir(tmp_path)


def test_oxts_poses_known_answers() -> None:
    base = np.zeros(30)
    base[:3] = [49.0, 8.4, 110.0]
    scale = np.cos(np.deg2rad(49.0))
    east_10m = np.rad2deg(10.0 / (scale * kitti.EARTH_RADIUS_M))
    north_facing = base.copy()
    north_facing[5] = np.pi / 2
    moved = north_facing.copy()
    moved[1] += east_10m
    moved[2] += 2.0
    turned = north_facing.copy()
    turned[3:6] = [0.1, -0.2, np.pi / 2 + 0.3]
    poses = kitti.oxts_poses([OxtsRecord.from_array(v) for v in (north_facing, moved, turned)])
    np.testing.assert_array_equal(poses[0], np.eye(4))
    # Facing north, 10 m east is 10 m to the right (-y) and 2 m up (+z) in the first IMU frame.
    np.testing.assert_allclose(poses[1][:3, 3], [0.0, -10.0, 2.0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(poses[1][:3, :3], np.eye(3), rtol=0, atol=1e-12)

    def rot(axis: int, angle: float) -> np.ndarray:
        c, s = np.cos(angle), np.sin(angle)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    expected = rot(2, 0.3) @ rot(1, -0.2) @ rot(0, 0.1)
    np.testing.assert_allclose(poses[2][:3, :3], expected, rtol=0, atol=1e-12)
    assert kitti.oxts_poses([]).shape == (0, 4, 4)


# --- drives --------------------------------------------------------------------------------

def test_tiny_drive_reads_back(tiny: dict) -> None:
    drive = KittiDrive(tiny['drive'])
    assert drive.num_frames == 3
    assert drive.calib == tiny['calib']
    for i in range(3):
        np.testing.assert_array_equal(drive.image(i), tiny['images'][i])
        np.testing.assert_array_equal(drive.scan(i), tiny['scans'][i])
        assert drive.oxts(i) == tiny['records'][i]
    assert drive.oxts_records == tiny['records']
    np.testing.assert_array_equal(drive.oxts_stamps_ns, tiny['stamps'])
    np.testing.assert_allclose(drive.oxts_poses(), kitti.oxts_poses(tiny['records']), atol=0)
    with pytest.raises(IndexError, match='frame 3 out of range'):
        drive.image(3)
    with pytest.raises(IndexError):
        drive.scan(-1)


def test_calib_dir_in_drive_folder_wins(tiny: dict) -> None:
    drive_dir = tiny['drive']
    own = KittiCalibration.from_matrices(
        P_rect_02=tiny['calib'].P_rect_02, R_rect_00=np.eye(3), T_cam0_velo=np.eye(4),
        T_velo_imu=np.eye(4), image_size=(8, 6))
    kitti.write_calibration(drive_dir, own)
    assert KittiDrive(drive_dir).calib == own
    assert KittiDrive(drive_dir, calib_dir=drive_dir.parent).calib == tiny['calib']


def test_sensor_timestamps_are_preferred(tiny: dict) -> None:
    drive_dir = tiny['drive']
    camera = tiny['stamps'] + 3_000_000
    velo = tiny['stamps'] - 7_000_001
    kitti.write_timestamps(drive_dir / 'image_02' / 'timestamps.txt', camera)
    kitti.write_timestamps(drive_dir / 'velodyne_points' / 'timestamps.txt', velo)
    kitti.write_timestamps(drive_dir / 'velodyne_points' / 'timestamps_start.txt', velo - 10)
    drive = KittiDrive(drive_dir)
    assert drive.warnings == []
    np.testing.assert_array_equal(drive.camera_stamps_ns, camera)
    np.testing.assert_array_equal(drive.velodyne_stamps_ns, velo)


def test_velodyne_start_end_midpoint_fallback(tiny: dict) -> None:
    velo_dir = tiny['drive'] / 'velodyne_points'
    start = tiny['stamps'] - 50_000_001
    kitti.write_timestamps(velo_dir / 'timestamps_start.txt', start)
    kitti.write_timestamps(velo_dir / 'timestamps_end.txt', start + 103_000_000)
    drive = KittiDrive(tiny['drive'])
    np.testing.assert_array_equal(drive.velodyne_stamps_ns, start + 51_500_000)
    assert any('midpoint' in w for w in drive.warnings)
    assert any('image_02/timestamps.txt missing' in w for w in drive.warnings)


def test_scans_are_loaded_lazily(tiny: dict) -> None:
    drive = KittiDrive(tiny['drive'])
    bad = tiny['drive'] / 'velodyne_points' / 'data' / '0000000001.bin'
    bad.write_bytes(b'\0' * 17)
    np.testing.assert_array_equal(drive.scan(0), tiny['scans'][0])
    with pytest.raises(DataError, match='size 17 bytes is not a multiple of 16') as info:
        drive.scan(1)
    assert info.value.path == bad


def _corrupt(drive_dir: Path, case: str) -> Path:
    """Break the tiny drive in one way; return the file or folder the error must name."""
    if case == 'png':
        path = drive_dir / 'image_02' / 'data' / '0000000002.png'
        path.write_bytes(b'not a png at all')
    elif case == 'png_size':
        path = drive_dir / 'image_02' / 'data' / '0000000002.png'
        Image.fromarray(np.zeros((6, 9, 3), np.uint8)).save(path)
    elif case == 'bin_size':
        path = drive_dir / 'velodyne_points' / 'data' / '0000000000.bin'
        path.write_bytes(path.read_bytes()[:-4])
    elif case == 'oxts_values':
        path = drive_dir / 'oxts' / 'data' / '0000000001.txt'
        path.write_text(' '.join(path.read_text().split()[:29]) + '\n')
    elif case == 'oxts_text':
        path = drive_dir / 'oxts' / 'data' / '0000000001.txt'
        path.write_text(path.read_text().replace(' ', ' x', 1))
    elif case == 'velo_count':
        path = drive_dir / 'velodyne_points' / 'data'
        (path / '0000000002.bin').unlink()
    elif case == 'oxts_count':
        path = drive_dir / 'oxts' / 'data'
        shutil.copy(path / '0000000002.txt', path / '0000000003.txt')
    elif case == 'velo_names':
        folder = drive_dir / 'velodyne_points' / 'data'
        path = folder / '0000000005.bin'
        (folder / '0000000002.bin').rename(path)
    elif case == 'stamp_count':
        path = drive_dir / 'image_02' / 'timestamps.txt'
        kitti.write_timestamps(path, np.arange(2, dtype=np.int64))
    elif case == 'no_stamps':
        path = drive_dir / 'oxts' / 'timestamps.txt'
        path.unlink()
    elif case == 'no_images':
        path = drive_dir / 'image_02' / 'data'
        shutil.rmtree(path)
    elif case == 'no_calib':
        path = drive_dir.parent / kitti.CAM_TO_CAM
        path.unlink()
    else:
        raise AssertionError(case)
    return path


@pytest.mark.parametrize('case, match', [
    ('png', 'unreadable image'),
    ('png_size', 'image is 9x6 but S_rect_02 says 8x6'),
    ('bin_size', 'not a multiple of 16'),
    ('oxts_values', 'expected 30 OXTS values, got 29'),
    ('oxts_text', 'bad OXTS values'),
    ('velo_count', '2 \\*.bin files but 3 frames'),
    ('oxts_count', '4 \\*.txt files but 3 frames'),
    ('velo_names', 'does not match the image_02/data frame names'),
    ('stamp_count', '2 timestamps for 3 frames'),
    ('no_stamps', 'timestamps file not found'),
    ('no_images', 'folder not found'),
    ('no_calib', 'calibration file not found'),
])
def test_corrupt_drive_errors_name_the_file(tiny: dict, case: str, match: str) -> None:
    path = _corrupt(tiny['drive'], case)
    with pytest.raises(DataError, match=match) as info:
        drive = KittiDrive(tiny['drive'])
        drive.image(2)
        drive.scan(0)
        drive.oxts_records
    assert info.value.path == path
    assert str(path) in str(info.value)


def test_real_drive_imu_stream_is_the_sync_oxts_and_feeds_an_integrator(
        kitti_drive_dir: Path) -> None:
    from sparse_enhance.core.imu import ImuIntegrator
    drive = KittiDrive(kitti_drive_dir)
    stamps, records = drive.imu_stream()       # no oxts_100hz/ on a real sync drive
    np.testing.assert_array_equal(stamps, drive.oxts_stamps_ns)
    assert len(records) == drive.num_frames
    integrator = ImuIntegrator('velocity', velocity_model=drive.velocity_model)
    kitti.feed_oxts(integrator, stamps, records)
    T = integrator.relative_pose(int(stamps[0]), int(stamps[5]))
    # SOURCE.md: 1.23 m along the OXTS track over frames 0-5, forward (IMU x).
    assert -T[0, 3] == pytest.approx(1.23, abs=0.05)
    assert abs(T[1, 3]) < 0.01
