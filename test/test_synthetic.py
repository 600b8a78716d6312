"""Tests of the synthetic drive generator: layout, determinism and proofs of its ground truth."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from sparse_enhance.core.geometry import euler_to_matrix
from sparse_enhance.data import kitti, synthetic
from sparse_enhance.data.synthetic.raycast import _camera_rects, _cast_grid, _ground, _lidar_rects
from sparse_enhance.data.synthetic.render import _cull, _Renderer
from sparse_enhance.data.synthetic.scene import _Scene
from sparse_enhance.data.synthetic.trajectory import _tilt, _Trajectory
from sparse_enhance.data.synthetic.writer import _streams
from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.tools import cli

FRAMES = 4
SMALL = synthetic.SynthConfig(width=320, height=96, lidar_columns=720)


@pytest.fixture(scope='session')
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Generate one full-size 4-frame drive with two moving vehicles, through the CLI."""
    out = tmp_path_factory.mktemp('synth') / 'drive'
    rc = cli.main(['synth', str(out), '--frames', str(FRAMES), '--seed', '3', '--moving', '2',
                   '--no-progress'])
    assert rc == 0
    return out


def _field(records: list, name: str) -> np.ndarray:
    return np.array([getattr(r, name) for r in records], dtype=np.float64)


def _smooth_depth(depth: np.ndarray, ratio: float = 1.03) -> np.ndarray:
    """Return pixels whose 3x3 neighbourhood has no sky and no depth jump above ``ratio``."""
    kernel = np.ones((3, 3), np.uint8)
    low = cv2.erode(depth, kernel)
    high = cv2.dilate(depth, kernel)
    return (low > 0) & (high < ratio * low)


def _rotation_angle(R: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


def _exp_so3(w: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(w)
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def test_layout_loads_with_kitti_drive(drive: Path) -> None:
    kd = kitti.KittiDrive(drive)
    assert len(kd) == FRAMES
    assert kd.warnings == []
    assert kd.calib == kitti.kitti_2011_09_26_calibration()
    np.testing.assert_array_equal(kd.camera_stamps_ns, kd.velodyne_stamps_ns)
    np.testing.assert_array_equal(kd.camera_stamps_ns, kd.oxts_stamps_ns)
    np.testing.assert_array_equal(np.diff(kd.camera_stamps_ns), 100_000_000)
    assert kd.image(0).shape == (375, 1242, 3)
    scan = kd.scan(0)
    assert 80_000 < scan.shape[0] < 200_000
    assert np.all((scan[:, 3] >= 0) & (scan[:, 3] <= 1))
    assert np.all(np.linalg.norm(scan[:, :3], axis=1) < 121.0)
    for name in ('README.md', 'poses_cam2.txt', 'moving_boxes.json', 'meta.json'):
        assert (drive / 'ground_truth' / name).is_file()
    stamps, records = kitti.read_oxts_dir(drive / 'oxts_100hz')
    assert len(records) == (FRAMES - 1) * 10 + 1
    np.testing.assert_array_equal(np.diff(stamps), 10_000_000)
    assert kd.oxts_records == records[::10]
    gt = synthetic.load_ground_truth(drive)
    assert len(gt) == FRAMES and gt.meta['seed'] == 3 and gt.meta['frames'] == FRAMES
    assert gt.depth(0).shape == (375, 1242) and gt.depth(0).dtype == np.float32
    assert gt.moving_mask(0).dtype == bool
    with pytest.raises(IndexError):
        gt.depth(FRAMES)


def test_image_has_detail_that_4x_downscaling_destroys(drive: Path) -> None:
    image = kitti.KittiDrive(drive).image(1).astype(np.float32)
    small = cv2.resize(image, (310, 93), interpolation=cv2.INTER_AREA)
    back = cv2.resize(small, (1240, 372), interpolation=cv2.INTER_CUBIC)
    lost = np.sqrt(np.mean((image[:372, :1240] - back) ** 2))
    assert lost > 8.0, f'RMS lost by 4x down/up-scaling is only {lost:.1f}'
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 20_000


def test_lidar_points_land_on_gt_depth(drive: Path) -> None:
    kd = kitti.KittiDrive(drive)
    gt = synthetic.load_ground_truth(drive)
    K, T = kd.calib.K, kd.calib.T_cam2_velo
    for i in range(FRAMES):
        points = kd.scan(i)[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        points = points[points[:, 2] > 1.0]
        u = K[0, 0] * points[:, 0] / points[:, 2] + K[0, 2]
        v = K[1, 1] * points[:, 1] / points[:, 2] + K[1, 2]
        depth = gt.depth(i)
        height, width = depth.shape
        inside = (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
        u, v, z = u[inside], v[inside], points[inside, 2]
        assert z.size > 10_000
        smooth = _smooth_depth(depth)[np.round(v).astype(int), np.round(u).astype(int)]
        assert smooth.mean() > 0.85
        at = cv2.remap(depth, u.astype(np.float32)[None], v.astype(np.float32)[None],
                       cv2.INTER_LINEAR)[0]
        err = np.abs(z - at)[smooth]
        # Range noise sigma is 2 cm: the median |error| of N(0, 0.02) is 1.35 cm.
        assert np.median(err) < 0.02
        assert np.mean(err < 0.08 + 0.01 * z[smooth]) > 0.97


def _warp_psnr(drive: Path, t: int) -> tuple[float, float]:
    """Warp frame t-1 onto t with GT depth and poses; return (PSNR dB, fraction of pixels)."""
    kd = kitti.KittiDrive(drive)
    gt = synthetic.load_ground_truth(drive)
    K = kd.calib.K
    current = kd.image(t).astype(np.float32)
    previous = kd.image(t - 1).astype(np.float32)
    depth, depth_prev = gt.depth(t), gt.depth(t - 1)
    height, width = depth.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T
    points_t = rays * depth[..., None]
    T_prev_t = np.linalg.inv(gt.poses_cam2[t - 1]) @ gt.poses_cam2[t]
    points_prev = points_t @ T_prev_t[:3, :3].T + T_prev_t[:3, 3]
    z = points_prev[..., 2]
    safe = np.where(z > 0.1, z, 1.0)
    map_u = (K[0, 0] * points_prev[..., 0] / safe + K[0, 2]).astype(np.float32)
    map_v = (K[1, 1] * points_prev[..., 1] / safe + K[1, 2]).astype(np.float32)
    warped = cv2.remap(previous, map_u, map_v, cv2.INTER_LINEAR)
    seen_depth = cv2.remap(depth_prev, map_u, map_v, cv2.INTER_LINEAR)
    smooth_prev = cv2.remap(_smooth_depth(depth_prev).astype(np.uint8), map_u, map_v,
                            cv2.INTER_NEAREST) > 0
    moving_prev = cv2.remap(gt.moving_mask(t - 1).astype(np.uint8), map_u, map_v,
                            cv2.INTER_NEAREST) > 0
    valid = ((depth > 0) & (z > 0.1) & (map_u >= 0) & (map_u <= width - 1) & (map_v >= 0)
             & (map_v <= height - 1) & _smooth_depth(depth) & smooth_prev
             & (np.abs(seen_depth - z) < 0.01 * z) & ~gt.moving_mask(t) & ~moving_prev)
    mse = float(np.mean((warped[valid] - current[valid]) ** 2))
    return 10.0 * math.log10(255.0 ** 2 / mse), float(valid.mean())


@pytest.mark.parametrize('t', range(1, FRAMES))
def test_gt_warp_reproduces_next_frame(drive: Path, t: int, record_property) -> None:
    psnr, fraction = _warp_psnr(drive, t)
    record_property(f'warp_psnr_db_{t}', round(psnr, 2))
    assert fraction > 0.6
    assert psnr > 30.0, f'GT warp {t - 1}->{t}: PSNR {psnr:.2f} dB on {fraction:.0%} of pixels'


def test_gt_warp_with_wrong_pose_fails(drive: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The PSNR test can fail: 20 cm of extra forward motion ruins it.
    gt = synthetic.load_ground_truth(drive)
    poses = gt.poses_cam2.copy()
    poses[2, :3, 3] += poses[2, :3, 2] * 0.2
    wrong = synthetic.GroundTruth(gt.drive_dir, poses, gt.meta, gt.moving_boxes)
    monkeypatch.setattr(synthetic, 'load_ground_truth', lambda _: wrong)
    psnr, _ = _warp_psnr(drive, 2)
    assert psnr < 27.0


def test_oxts_poses_match_gt_poses(drive: Path) -> None:
    kd = kitti.KittiDrive(drive)
    gt = synthetic.load_ground_truth(drive)
    T_imu_cam2 = np.linalg.inv(kd.calib.T_cam2_imu)
    from_oxts = kd.oxts_poses() @ T_imu_cam2
    np.testing.assert_allclose(from_oxts, gt.poses_cam2, rtol=0, atol=1e-6)
    np.testing.assert_allclose(gt.poses_cam2[0], T_imu_cam2, rtol=0, atol=1e-12)
    steps = np.linalg.norm(np.diff(gt.poses_cam2[:, :3, 3], axis=0), axis=1)
    assert np.all((steps > 0.5) & (steps < 1.5))  # 5-15 m/s at 10 Hz


def test_oxts_fields_are_consistent(drive: Path) -> None:
    _, records = kitti.read_oxts_dir(drive / 'oxts_100hz')
    f = {name: _field(records, name) for name in kitti.OXTS_FIELDS}
    np.testing.assert_allclose(f['vf'], np.hypot(f['ve'], f['vn']), rtol=0, atol=1e-9)
    np.testing.assert_allclose(f['vl'], 0.0, atol=1e-12)
    heading = np.angle(np.exp(1j * (np.arctan2(f['vn'], f['ve']) - f['yaw'])))
    np.testing.assert_allclose(heading, 0.0, atol=1e-9)
    assert np.all((f['vf'] >= 5.0) & (f['vf'] <= 15.0))
    tilt = _tilt(f['roll'], f['pitch'])
    body_acc = np.stack([f['ax'], f['ay'], f['az']], axis=1)
    body_rate = np.stack([f['wx'], f['wy'], f['wz']], axis=1)
    np.testing.assert_allclose(np.einsum('nij,nj->ni', tilt, body_acc),
                               np.stack([f['af'], f['al'], f['au']], axis=1), atol=1e-9)
    np.testing.assert_allclose(np.einsum('nij,nj->ni', tilt, body_rate),
                               np.stack([f['wf'], f['wl'], f['wu']], axis=1), atol=1e-9)
    # Gravity is in the specific force: about 9.81 m/s^2 up in the level frame.
    assert abs(np.mean(f['au']) - synthetic.GRAVITY_MPS2) < 0.2
    assert np.all(np.abs(f['roll']) < math.radians(2)) and np.all(np.abs(f['pitch']) < 0.05)
    for name, code in (('navstat', 4), ('posmode', 5), ('velmode', 5), ('orimode', 0)):
        assert set(f[name]) == {code}
    # The measurements are noisy: consecutive 100 Hz samples are not smooth.
    assert np.std(np.diff(f['wx'])) > 1e-3


def test_integrating_100hz_imu_reproduces_gt_motion(drive: Path) -> None:
    kd = kitti.KittiDrive(drive)
    gt = synthetic.load_ground_truth(drive)
    stamps, records = kitti.read_oxts_dir(drive / 'oxts_100hz')
    dt = float(np.diff(stamps).mean()) * 1e-9
    f = {name: _field(records, name) for name in kitti.OXTS_FIELDS}
    gyro = np.stack([f['wx'], f['wy'], f['wz']], axis=1)
    accel = np.stack([f['ax'], f['ay'], f['az']], axis=1)
    # World = IMU frame of frame 0: gravity and the ENU velocity rotated into it.
    R_enu_world = euler_to_matrix(f['roll'][0], f['pitch'][0], f['yaw'][0])
    gravity = R_enu_world.T @ np.array([0.0, 0.0, -synthetic.GRAVITY_MPS2])
    velocity_enu = np.stack([f['ve'], f['vn'], f['vu']], axis=1)
    T_world_imu = gt.poses_cam2 @ kd.calib.T_cam2_imu
    for i in range(FRAMES - 1):
        R = T_world_imu[i, :3, :3].copy()
        p = T_world_imu[i, :3, 3].copy()
        v = R_enu_world.T @ velocity_enu[10 * i]
        for k in range(10 * i, 10 * i + 10):
            R_next = R @ _exp_so3(0.5 * (gyro[k] + gyro[k + 1]) * dt)
            a = 0.5 * (R @ accel[k] + R_next @ accel[k + 1]) + gravity
            p = p + v * dt + 0.5 * a * dt * dt
            v = v + a * dt
            R = R_next
        rot_err = _rotation_angle(T_world_imu[i + 1, :3, :3].T @ R)
        pos_err = np.linalg.norm(T_world_imu[i + 1, :3, 3] - p)
        assert rot_err < 1e-3, f'frame {i}->{i + 1}: rotation error {rot_err:.2e} rad'
        assert pos_err < 0.01, f'frame {i}->{i + 1}: position error {pos_err:.4f} m'


def test_trajectory_is_smooth_with_turns() -> None:
    cfg = synthetic.SynthConfig()
    traj = _Trajectory(np.random.default_rng(0), 9.9, cfg)
    drive = slice(int(traj.index(0.0)), int(traj.index(9.9)) + 1)
    assert traj.speed[drive].min() >= 5.0 and traj.speed[drive].max() <= 15.0
    assert np.abs(traj.yaw_rate[drive]).max() > 0.05
    assert np.abs(traj.roll[drive]).max() > math.radians(0.05)
    assert np.abs(traj.pitch[drive]).max() > math.radians(0.05)
    # Positions are the integral of the velocity (no jumps).
    step = np.hypot(np.diff(traj.x[drive]), np.diff(traj.y[drive]))
    np.testing.assert_allclose(step, traj.speed[drive][1:] * 1e-3, rtol=1e-3)


def test_moving_vehicles_are_flagged_and_lie_in_their_boxes(drive: Path) -> None:
    kd = kitti.KittiDrive(drive)
    gt = synthetic.load_ground_truth(drive)
    vehicles = gt.moving_boxes['vehicles']
    assert len(vehicles) == 2
    K_inv = np.linalg.inv(kd.calib.K)
    flagged = 0
    for i in range(FRAMES):
        mask = gt.moving_mask(i)
        flagged += int(mask.sum())
        if not mask.any():
            continue
        v, u = np.nonzero(mask)
        rays = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64) @ K_inv.T
        points = rays * gt.depth(i)[v, u, None]
        world = points @ gt.poses_cam2[i, :3, :3].T + gt.poses_cam2[i, :3, 3]
        inside = np.zeros(len(world), bool)
        for vehicle in vehicles:
            T = np.array(vehicle['T_world_vehicle'][i]).reshape(4, 4)
            local = (world - T[:3, 3]) @ T[:3, :3]
            length, width, height = vehicle['size_m']
            inside |= ((np.abs(local[:, 0]) < length / 2 + 0.05)
                       & (np.abs(local[:, 1]) < width / 2 + 0.05)
                       & (local[:, 2] > -0.05) & (local[:, 2] < height + 0.05))
        assert inside.all()
    assert flagged > 500
    for vehicle in vehicles:
        positions = np.array(vehicle['T_world_vehicle'])[:, [3, 7, 11]]
        assert np.all(np.linalg.norm(np.diff(positions, axis=0), axis=1) > 0.3)


@pytest.mark.slow
def test_same_seed_gives_identical_bytes_with_any_workers(tmp_path: Path) -> None:
    paths = [synthetic.generate_drive(tmp_path / name, frames=2, seed=5, moving=1,
                                      progress=False, config=SMALL, workers=workers)
             for name, workers in (('a', 1), ('b', 2))]
    files = sorted(p.relative_to(paths[0]) for p in paths[0].rglob('*') if p.is_file())
    assert len(files) > 20
    for rel in files:
        assert (paths[0] / rel).read_bytes() == (paths[1] / rel).read_bytes(), rel
    assert json.loads((paths[0] / 'ground_truth' / 'meta.json').read_text())['seed'] == 5
    assert kitti.KittiDrive(paths[0]).image(0).shape == (96, 320, 3)


def test_other_seed_gives_other_drive(drive: Path) -> None:
    cfg = synthetic.SynthConfig()
    duration = (FRAMES - 1) / cfg.frame_rate_hz
    same = _Trajectory(_streams(3)[0], duration, cfg)
    other = _Trajectory(_streams(4)[0], duration, cfg)
    poses = synthetic.load_ground_truth(drive).poses_cam2
    T_imu_cam2 = np.linalg.inv(kitti.kitti_2011_09_26_calibration().T_cam2_imu)
    for traj, close in ((same, True), (other, False)):
        T0 = traj.T_enu_imu(int(traj.index(0.0)))
        T3 = traj.T_enu_imu(int(traj.index(duration)))
        pose = np.linalg.inv(T0) @ T3 @ T_imu_cam2
        assert np.allclose(pose, poses[-1], atol=1e-9) == close


def test_refuses_to_overwrite_and_force_replaces(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / 'drive'
    out.mkdir()
    (out / 'keep.txt').write_text('x')
    with pytest.raises(DataError, match='not empty'):
        synthetic.generate_drive(out, frames=2, seed=0, progress=False, config=SMALL)
    assert cli.main(['synth', str(out), '--frames', '2', '--no-progress']) == 1
    assert 'not empty' in capsys.readouterr().err
    synthetic.generate_drive(out, frames=2, seed=0, progress=False, force=True, config=SMALL)
    assert not (out / 'keep.txt').exists()
    assert len(kitti.KittiDrive(out)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ['drive']


@pytest.mark.parametrize('kwargs, match', [
    ({'frames': 1}, 'frames'),
    ({'frames': 2, 'moving': -1}, 'moving'),
    ({'frames': 2, 'config': synthetic.SynthConfig(width=2000)}, 'image size'),
    ({'frames': 2, 'config': synthetic.SynthConfig(imu_rate_hz=25.0)}, 'multiple'),
])
def test_bad_arguments_raise(tmp_path: Path, kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        synthetic.generate_drive(tmp_path / 'x', seed=0, progress=False, **kwargs)
    assert not (tmp_path / 'x').exists()


def test_load_ground_truth_names_the_bad_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match='poses_cam2.txt'):
        synthetic.load_ground_truth(tmp_path)
    gt = tmp_path / 'ground_truth'
    gt.mkdir()
    (gt / 'poses_cam2.txt').write_text('1 2 3\n')
    with pytest.raises(DataError, match='12 values'):
        synthetic.load_ground_truth(tmp_path)


def test_culled_ray_casting_matches_brute_force() -> None:
    cfg = synthetic.SynthConfig(lidar_columns=720)
    streams = _streams(2)
    traj = _Trajectory(streams[0], 1.0, cfg)
    scene = _Scene(streams[1], traj, 2, 1.0)  # geometry only
    calib = kitti.kitti_2011_09_26_calibration()
    renderer = _Renderer(scene, calib, cfg)
    T_enu_imu = traj.T_enu_imu(int(traj.index(0.5)))
    prims = scene.prims_at(0.5)
    # The LiDAR sees all around (the azimuth seam is behind the car) ...
    T = T_enu_imu @ renderer.T_imu_velo
    near = prims.take(_cull(prims, T[:3, 3], cfg.lidar_range_m))
    corners = (near.corners() - T[:3, 3]) @ T[:3, :3]
    rects = _lidar_rects(corners, renderer.elevations, cfg.lidar_columns)
    dirs = renderer.lidar_dirs @ T[:3, :3].T
    # ... and a quarter-resolution camera sees ahead.
    K = calib.K.copy()
    K[:2] /= 4.0
    T_cam = T_enu_imu @ renderer.T_imu_cam2
    u, v = np.meshgrid(np.arange(310.0), np.arange(93.0))
    cam_dirs = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T @ T_cam[:3, :3].T
    near_cam = prims.take(_cull(prims, T_cam[:3, 3], cfg.camera_far_m))
    corners_cam = (near_cam.corners() - T_cam[:3, 3]) @ T_cam[:3, :3]
    cam_rects = _camera_rects(near_cam, corners_cam, K, 310, 93)
    for origin, d, sub, culled in ((T[:3, 3], dirs, near, rects),
                                   (T_cam[:3, 3], cam_dirs, near_cam, cam_rects)):
        planes = tuple(np.ascontiguousarray(d[..., k], dtype=np.float32) for k in range(3))
        shape = planes[0].shape
        brute = np.array([(p, 0, shape[0], 0, shape[1]) for p in range(len(sub))])
        results = []
        for rect_set in (culled, brute):
            hits = _ground(origin[2], planes[2], 4000.0)
            _cast_grid(planes, sub, sub.centre - origin, rect_set, hits)
            results.append(hits)
        area = [np.sum((r[:, 2] - r[:, 1]) * (r[:, 4] - r[:, 3])) for r in (culled, brute)]
        assert area[0] < 0.2 * area[1]  # the culling does cull
        np.testing.assert_array_equal(results[0].pid, results[1].pid)
        np.testing.assert_array_equal(results[0].t, results[1].t)
        assert (results[0].pid >= 0).mean() > 0.2
