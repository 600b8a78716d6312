"""LiDAR odometry: known motions of a synthetic scene give back their velocity and movers."""

import numpy as np
import pytest

from sparse_enhance.core.geometry import rotation_exp
from sparse_enhance.core.odometry import (carried_velocities, deskew, fit_velocity, LidarOdometry,
                                          OdometryConfig, OdometryStep, point_times)
from sparse_enhance.errors import ConfigError, EgoMotionError

MS = 1_000_000


def _scene(rng: np.random.Generator) -> np.ndarray:
    """Return a street: ground, two facades with recesses and poles, in the world frame."""
    ground = np.column_stack([rng.uniform(-30, 60, 6000), rng.uniform(-10, 10, 6000),
                              np.full(6000, -1.7)])
    walls = []
    for side in (-9.0, 9.0):
        x = rng.uniform(-30, 60, 5000)
        z = rng.uniform(-1.7, 6.0, 5000)
        # Recesses every 7 m break the facade's sliding symmetry along the street.
        y = side + np.where((x % 7.0) < 1.5, np.sign(side) * 0.8, 0.0)
        walls.append(np.column_stack([x, y, z]))
    poles = []
    for x0 in np.arange(-25, 60, 6.0):
        for y0 in (-6.0, 6.5):
            a = rng.uniform(0, 2 * np.pi, 150)
            poles.append(np.column_stack([x0 + 0.15 * np.cos(a), y0 + 0.15 * np.sin(a),
                                          rng.uniform(-1.7, 4.0, 150)]))
    return np.vstack([ground] + walls + poles)


def _box(centre: np.ndarray, rng: np.random.Generator, n: int = 1500) -> np.ndarray:
    """Points on the surface of a 4 x 2 x 1.5 m box (a car) around ``centre``."""
    half = np.array([2.0, 1.0, 0.75])
    points = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(0, 3, n)
    points[np.arange(n), axis] = np.sign(points[np.arange(n), axis])
    return centre + points * half


def _drive(speed_m_s: float, frames: int, *, mover_speed: float = 0.0,
           interval_ms: int = 100, seed: int = 0) -> list[tuple[int, np.ndarray, int]]:
    """Sweeps of a LiDAR moving along +x; optionally a car crossing the street (+y)."""
    rng = np.random.default_rng(seed)
    world = _scene(rng)
    sweeps = []
    for i in range(frames):
        t = i * interval_ms * 1e-3
        keep = rng.random(len(world)) < 0.85   # each sweep samples the scene anew
        points = world[keep] - np.array([speed_m_s * t, 0.0, 0.0])
        n_static = len(points)
        if mover_speed:
            car = _box(np.array([15.0 + speed_m_s * t, -4.0 + mover_speed * t, -0.9]), rng)
            points = np.vstack([points, car - np.array([speed_m_s * t, 0.0, 0.0])])
        sweeps.append((i * interval_ms * MS, points.astype(np.float32), n_static))
    return sweeps


def test_fit_velocity_is_the_slope_of_a_line():
    stamps = np.array([0, 100, 200, 300]) * MS
    positions = np.array([[1.0, 2.0, 3.0]]) + np.outer(stamps * 1e-9, [4.0, -1.0, 0.5])
    np.testing.assert_allclose(fit_velocity(stamps, positions), [4.0, -1.0, 0.5], atol=1e-9)


@pytest.mark.parametrize('speed', [2.0, 10.0])
def test_constant_speed_drive_gives_its_velocity(speed):
    odometry = LidarOdometry(OdometryConfig())
    velocities = {}
    for stamp, points, _ in _drive(speed, 8):
        step = odometry.register(stamp, points)
        assert step.status in ('ok', 'first')
        velocities.update(dict(step.velocities))
    # After the first few sweeps of the track (its first velocity comes from two sweeps).
    for stamp in sorted(velocities)[2:]:
        np.testing.assert_allclose(velocities[stamp], [speed, 0.0, 0.0], atol=0.03 * speed)


def test_velocity_is_of_the_imu_in_its_own_frame():
    # The IMU's x axis points along LiDAR +y: motion along LiDAR +x is along IMU -y.
    T_lidar_imu = np.eye(4)
    T_lidar_imu[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T_lidar_imu[:3, 3] = [0.5, 0.0, -0.3]
    odometry = LidarOdometry(T_lidar_imu=T_lidar_imu)
    last = None
    for stamp, points, _ in _drive(5.0, 6):
        last = odometry.register(stamp, points)
    np.testing.assert_allclose(dict(last.velocities)[last.stamp_ns], [0.0, -5.0, 0.0],
                               atol=0.15)


def test_a_crossing_car_is_flagged_moving_and_the_street_is_not():
    odometry = LidarOdometry()
    for stamp, points, n_static in _drive(5.0, 8, mover_speed=4.0):
        step = odometry.register(stamp, points)
    # The faces across its motion move 0.8 m between the sweeps compared (two back: within
    # the 1 m baseline); those along it slide over themselves and cannot tell.
    assert step.moving[n_static:].mean() > 0.15
    assert step.moving[:n_static].mean() < 0.03
    # The mover does not pull the registration.
    np.testing.assert_allclose(dict(step.velocities)[step.stamp_ns], [5.0, 0.0, 0.0],
                               atol=0.15)


def test_moving_flags_of_the_rows_asked_for_are_those_of_all_rows():
    everything, some = LidarOdometry(), LidarOdometry()
    for stamp, points, n_static in _drive(5.0, 8, mover_speed=4.0):
        # The points ahead and left (a camera's frustum, say), the car among them.
        rows = np.flatnonzero((points[:, 0] > 0) & (points[:, 1] > -6))
        full, part = everything.register(stamp, points), some.register(stamp, points, rows)
        np.testing.assert_array_equal(part.T_odom_lidar, full.T_odom_lidar)
        np.testing.assert_array_equal(part.moving[rows], full.moving[rows])
        assert not np.delete(part.moving, rows).any()
    assert full.moving[rows].any() and full.moving[n_static:].mean() > 0.15


def test_gap_in_stamps_starts_a_new_track_and_sparse_sweeps_fail_cleanly():
    odometry = LidarOdometry()
    sweeps = _drive(5.0, 3)
    for stamp, points, _ in sweeps:
        odometry.register(stamp, points)
    later = odometry.register(sweeps[-1][0] + 2_000 * MS, sweeps[0][1])
    assert later.status == 'first' and later.velocities == []
    assert odometry.counters['tracks'] == 2
    nan = np.full((5000, 3), np.nan, np.float32)
    step = odometry.register(later.stamp_ns + 100 * MS, nan)
    assert step.T_odom_lidar is None and 'usable points' in step.status
    assert step.moving.shape == (5000,) and not step.moving.any()
    assert odometry.counters['failed'] == 1


def test_a_sweep_that_jumped_fails_and_the_next_one_starts_a_new_track():
    odometry = LidarOdometry()
    sweeps = _drive(5.0, 8)
    for stamp, points, _ in sweeps:
        assert odometry.register(stamp, points).status in ('first', 'ok')
    # A replay looping back: the first sweep again, one period on (3.5 m behind the
    # prediction, out of the local ICP's reach).
    jumped = odometry.register(sweeps[-1][0] + 100 * MS, sweeps[0][1])
    assert jumped.T_odom_lidar is None and 'jumped' in jumped.status
    assert odometry.counters['failed'] == 1 and odometry.track_length == 0
    assert odometry.register(sweeps[-1][0] + 200 * MS, sweeps[1][1]).status == 'first'


def test_bad_config_is_refused():
    with pytest.raises(ConfigError, match='kernel_m'):
        OdometryConfig(kernel_m=0.0)
    with pytest.raises(ConfigError, match='min_range_m'):
        OdometryConfig(min_range_m=90.0, max_range_m=80.0)


def test_front_end_registers_every_second_sweep_once_its_track_runs():
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    K = np.array([[500.0, 0, 160], [0, 500.0, 48], [0, 0, 1]])
    T_cam_lidar = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])
    front = FlowFrontEnd(FrontEndConfig(egomotion='velocity', odometry_stride=2), K, (320, 96),
                         T_cam_lidar, np.eye(4))
    for ms in range(0, 1001, 10):
        front.add_imu(ms * MS, np.zeros(3), np.array([0.0, 0.0, 9.80665]))
    for stamp, points, _ in _drive(5.0, 8):
        front.add_sweep(stamp, points)
    # Sweeps 1-3 start the track; of sweeps 4-8 the even ones (4, 6, 8) are registered.
    assert front.odometry.counters['registered'] == 6
    assert front.velocity_status()['velocity_source'] == 'lidar'
    # A caller that is behind skips the registration of a sweep (a newer one waits) while
    # the last one registered is recent (sweep 8 at 700 ms; half the 0.25 s velocity gap).
    front.add_sweep(750 * MS, _drive(5.0, 1)[0][1], register=False)
    front.add_sweep(800 * MS, _drive(5.0, 1)[0][1], register=False)
    assert front.odometry.counters['registered'] == 6
    # /diagnostics counts both: 6 registered; skipped the stride's 5 and 7 and these two.
    status = front.velocity_status()
    assert (status['odometry_registered'], status['odometry_skipped']) == (6, 4)
    # Velocity mode covers every sweep's stamp (the velocity is held between registrations),
    # and the motion between the unregistered sweep 7 and sweep 6 is the car's 0.5 m.
    T = front.integrator.relative_pose(600 * MS, 700 * MS)
    np.testing.assert_allclose(np.linalg.norm(T[:3, 3]), 0.5, atol=0.03)


def test_a_caller_that_stays_behind_still_registers_every_few_sweeps():
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    K = np.array([[500.0, 0, 160], [0, 500.0, 48], [0, 0, 1]])
    T_cam_lidar = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])
    front = FlowFrontEnd(FrontEndConfig(egomotion='velocity'), K, (320, 96), T_cam_lidar,
                         np.eye(4))
    for ms in range(0, 2001, 10):
        front.add_imu(ms * MS, np.zeros(3), np.array([0.0, 0.0, 9.80665]))
    drive = _drive(5.0, 16)
    for stamp, points, _ in drive[:4]:
        front.add_sweep(stamp, points)
    # From here the caller is always behind: a registration every 0.125 s at most, never
    # none (before, the LiDAR velocity froze at the last registration for good).
    for stamp, points, _ in drive[4:]:
        front.add_sweep(stamp, points, register=False)
    status = front.velocity_status()
    # Sweeps 0-3 registered; of 4-15 (100 ms apart) every second one is overdue.
    assert (status['odometry_registered'], status['odometry_skipped']) == (4 + 6, 6)
    # The velocity follows the drive to its end: the 5 m/s of the last sweeps.
    T = front.integrator.relative_pose(1300 * MS, 1400 * MS)
    np.testing.assert_allclose(np.linalg.norm(T[:3, 3]), 0.5, atol=0.03)
    # /diagnostics tells how much older than a frame the newest registered velocity is:
    # sweep 15 (1.5 s, registered) for a frame at 1.6 s.
    front.process(1600 * MS, None, [(1500 * MS, None)])
    assert front.velocity_status()['lidar_velocity_age_ms'] == pytest.approx(100.0)


def test_point_times_follow_the_clockwise_spin_from_behind():
    points = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, -10.0, 0.0],
                       [-10.0, 1e-6, 0.0], [-10.0, -1e-6, 0.0]])
    times = point_times(points, 0.1)
    # Forward at the stamp, left a quarter turn early, right a quarter late, behind +-half.
    np.testing.assert_allclose(times, [0.0, -0.025, 0.025, -0.05, 0.05], atol=1e-6)


def test_deskew_of_a_rotating_moving_sweep_gives_back_the_scene_at_the_stamp():
    rng = np.random.default_rng(4)
    rate = np.array([0.02, -0.01, 0.5])                          # rad/s, mostly yaw
    velocity = np.array([12.0, 0.5, 0.1])                        # m/s
    # The beam at time tau (from -50 to +50 ms) points at azimuth -2 pi tau / period in the
    # sensor frame of that time, which has moved by R(w tau), v tau since the stamp.
    tau = rng.uniform(-0.05, 0.05, 4000)
    azimuth = -2.0 * np.pi * tau / 0.1
    distance = rng.uniform(5.0, 40.0, 4000)
    measured = np.column_stack([distance * np.cos(azimuth), distance * np.sin(azimuth),
                                rng.uniform(-2.0, 3.0, 4000)])
    scene = np.stack([rotation_exp(rate * t) @ p + velocity * t
                      for p, t in zip(measured, tau)])           # LiDAR frame at the stamp
    assert np.abs(measured - scene).max() > 0.5                  # 12 m/s x 50 ms skews it
    np.testing.assert_allclose(point_times(measured, 0.1), tau, atol=1e-12)
    np.testing.assert_allclose(deskew(measured, tau, rate, velocity), scene, atol=1e-9)
    np.testing.assert_allclose(deskew(measured, tau, np.zeros(3), np.zeros(3)), measured)


def test_deskew_option_undoes_the_track_motion_and_registers_a_skewed_drive():
    # The synthetic street of these tests driven at 10 m/s by a spinning sensor: each point
    # is seen when the spin passes it (skewed by up to 0.5 m behind the car).
    speed = 10.0
    rng = np.random.default_rng(5)
    world = _scene(rng)
    odometry = LidarOdometry(OdometryConfig(deskew=True))
    velocities = {}
    for i in range(8):
        at_stamp = world[rng.random(len(world)) < 0.85] - np.array([speed * i * 0.1, 0.0, 0.0])
        skewed = at_stamp - np.outer(point_times(at_stamp, 0.1), [speed, 0.0, 0.0])
        if i >= 2:
            # The track's last motion (registered) undoes the skew to about a centimetre
            # (the times come from the skewed azimuths).
            error = np.linalg.norm(odometry._deskew(i * 100 * MS, skewed) - at_stamp, axis=1)
            skew = np.linalg.norm(skewed - at_stamp, axis=1)
            assert np.median(error) < 0.01 < np.median(skew)
        step = odometry.register(i * 100 * MS, skewed.astype(np.float32))
        velocities.update(dict(step.velocities))
    for stamp in sorted(velocities)[3:]:
        np.testing.assert_allclose(velocities[stamp], [speed, 0.0, 0.0], atol=0.03 * speed)


def test_fit_times_are_the_window_means_and_carrying_adds_the_velocity_change():
    odometry = LidarOdometry(OdometryConfig(window=5))
    steps = [odometry.register(stamp, points) for stamp, points, _ in _drive(5.0, 7)]
    last = steps[-1]
    stamps = [s for s, _ in last.velocities]
    # Sweeps 0..6: the newest three estimates; sweep 4 is centred ([2, 6]), 5 and 6 take the
    # five newest (mean stamp 400 ms).
    assert stamps == [400 * MS, 500 * MS, 600 * MS]
    assert last.fit_times_ns == [400 * MS, 400 * MS, 400 * MS]

    def change(a: int, b: int) -> np.ndarray:
        if b == 600 * MS:
            raise EgoMotionError('no IMU data there')
        return np.array([(b - a) * 1e-9, 0.0, 0.0])      # 1 m/s^2 forward

    carried = dict(carried_velocities(last, change))
    before = dict(last.velocities)
    np.testing.assert_allclose(carried[400 * MS], before[400 * MS])       # centred: kept
    np.testing.assert_allclose(carried[500 * MS], before[500 * MS] + [0.1, 0.0, 0.0])
    np.testing.assert_allclose(carried[600 * MS], before[600 * MS])       # no IMU: kept
    empty = OdometryStep(0, None, np.zeros(0, bool), [], 'failed')
    assert carried_velocities(empty, change) == []


def test_lidar_rotation_source_takes_the_registered_attitudes_not_the_gyro():
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    from sparse_enhance.core.geometry import rotation_angle_deg, rotation_exp
    K = np.array([[500.0, 0, 160], [0, 500.0, 48], [0, 0, 1]])
    T_cam_lidar = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])
    rng = np.random.default_rng(6)
    world = _scene(rng)
    yaw_rate, speed = 0.3, 5.0
    fronts = {source: FlowFrontEnd(FrontEndConfig(egomotion='velocity', rotation_source=source),
                                   K, (320, 96), T_cam_lidar, np.eye(4))
              for source in ('gyro', 'lidar')}
    for front in fronts.values():
        # A gyro that reads nothing while the car turns.
        for ms in range(0, 1001, 10):
            front.add_imu(ms * MS, np.zeros(3), np.array([0.0, 0.0, 9.80665]))
    for i in range(8):
        t = i * 0.1
        R = rotation_exp(np.array([0.0, 0.0, yaw_rate * t]))
        sweep = (world[rng.random(len(world)) < 0.85] - [speed * t, 0.0, 0.0]) @ R
        for front in fronts.values():
            front.add_sweep(i * 100 * MS, sweep.astype(np.float32))
    truth = yaw_rate * 0.1 * 180.0 / np.pi        # 1.72 deg between sweeps 5 and 6
    for source, expected in (('gyro', 0.0), ('lidar', truth)):
        T = fronts[source].camera_pose(500 * MS, 600 * MS)
        assert abs(rotation_angle_deg(T[:3, :3]) - expected) < 0.05 * truth, source
    # Between sweeps the nearest sweep's attitude is moved by the (here: silent) gyro.
    T = fronts['lidar'].camera_pose(500 * MS, 620 * MS)
    assert abs(rotation_angle_deg(T[:3, :3]) - truth) < 0.05 * truth
    assert fronts['lidar'].gyro_rotations == 0
    # Stamps with no registered sweep near them keep the gyro's rotation (counted).
    fronts['lidar'].integrator.add_velocity(900 * MS, np.array([speed, 0.0, 0.0]))
    T = fronts['lidar'].camera_pose(700 * MS, 900 * MS)
    assert rotation_angle_deg(T[:3, :3]) < 1e-6 and fronts['lidar'].gyro_rotations == 1


def _paper_front(velocity_source: str = 'lidar', **config):
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    K = np.array([[500.0, 0, 160], [0, 500.0, 48], [0, 0, 1]])
    T_cam_lidar = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])
    front = FlowFrontEnd(FrontEndConfig(velocity_source=velocity_source, **config), K,
                         (320, 96), T_cam_lidar, np.eye(4))
    for ms in range(0, 1001, 10):
        front.add_imu(ms * MS, np.zeros(3), np.array([0.0, 0.0, 9.80665]))
    return front


def _wait_registered(front, count: int) -> None:
    import time
    deadline = time.monotonic() + 30.0
    while front.odometry.counters['registered'] < count and time.monotonic() < deadline:
        time.sleep(0.002)


def test_odometry_process_gives_frame_t_the_registrations_up_to_its_own_stamp():
    drive = _drive(5.0, 9, mover_speed=3.0, seed=4)
    threaded = _paper_front(odometry_process=True)
    for i, (stamp, points, _) in enumerate(drive):
        threaded.add_sweep(stamp, points)
        _wait_registered(threaded, i + 1)   # sweeps 100 ms apart: none waits for another
    flows = threaded.process(500 * MS, None, [(400 * MS, None), (600 * MS, None)])
    # Paper mode starts each pair from the latest velocity at or before its earlier stamp:
    # frame 5 took the registrations of sweeps 0-5; those of 6-8 (merged unflagged) wait.
    assert [s for s, _ in threaded._odometry_pending] == [600 * MS, 700 * MS, 800 * MS]
    # The same as registering sweeps 0-5 on arrival, 6-8 not at all (only buffered).
    reference = _paper_front()
    for stamp, points, _ in drive:
        if stamp <= 500 * MS:
            reference.add_sweep(stamp, points)
        else:
            reference.sweeps.add(stamp, points)
    expected = reference.process(500 * MS, None, [(400 * MS, None), (600 * MS, None)])
    assert flows.sweeps_used == expected.sweeps_used
    assert flows.num_points == expected.num_points
    for got, want in zip(flows.results, expected.results):
        np.testing.assert_array_equal(got.T_camk_camt, want.T_camk_camt)
        np.testing.assert_array_equal(got.flow, want.flow)
    # Pose to t+1 = 0.5 m of the 5 m/s drive (the car's points of 0-5 left out).
    np.testing.assert_allclose(np.linalg.norm(flows.results[1].T_camk_camt[:3, 3]), 0.5,
                               atol=0.03)
    # The rest, taken later: the car's points of sweep 7 leave the buffer's copy then.
    stored = {s: p.shape[1] for s, p in threaded.sweeps._sweeps}
    assert threaded.settle() == 3 and not threaded._odometry_pending
    assert threaded.odometry.counters['registered'] == 9
    assert threaded.sweeps._sweeps[-2][1].shape[1] < stored[700 * MS]
    threaded.close()
    threaded.add_sweep(900 * MS, drive[-1][1])         # closed: registered on arrival
    assert threaded.odometry.counters['registered'] == 10


def test_with_odometry_process_the_first_frame_of_a_stream_takes_the_next_sweep_too():
    front = _paper_front(odometry_process=True)
    drive = _drive(5.0, 2)
    for stamp, points, _ in drive:
        front.add_sweep(stamp, points)
    # Sweep 0 alone gives no velocity: frame 0 waits for sweep 1's registration as well.
    flows = front.process(0, None, [(100 * MS, None)])
    assert not front._odometry_pending
    np.testing.assert_allclose(np.linalg.norm(flows.results[0].T_camk_camt[:3, 3]), 0.5,
                               atol=0.05)
    front.close()


def test_odometry_process_drops_a_queued_registration_when_a_newer_sweep_comes():
    import threading
    front = _paper_front(odometry_process=True)
    release, register = threading.Event(), front.odometry.register

    def slow_register(stamp, points, moving_rows=None):
        release.wait(10.0)
        return register(stamp, points, moving_rows)
    front.odometry.register = slow_register
    drive = _drive(5.0, 3)
    for stamp, points, _ in drive:      # 0 runs (held), 1 waits, 2 replaces it
        front.add_sweep(stamp, points)
    release.set()
    assert front.settle() == 3
    assert front.odometry.counters['registered'] == 2
    assert front.velocity_status()['odometry_skipped'] == 1
    front.close()


def test_odometry_process_gives_what_registering_here_gives():
    from sparse_enhance.core.odometry_process import OdometryProcess, OdometryProcessError
    T_lidar_imu = np.eye(4)
    T_lidar_imu[:3, 3] = [0.8, -0.3, 0.9]
    here = LidarOdometry(T_lidar_imu=T_lidar_imu)
    child = OdometryProcess(T_lidar_imu=T_lidar_imu)
    try:
        for stamp, points, _ in _drive(4.0, 6, mover_speed=3.0, seed=2):
            want, got = here.register(stamp, points), child.register(stamp, points)
            assert (got.stamp_ns, got.status) == (want.stamp_ns, want.status)
            np.testing.assert_array_equal(got.T_odom_lidar, want.T_odom_lidar)
            np.testing.assert_array_equal(got.moving, want.moving)
            assert [s for s, _ in got.velocities] == [s for s, _ in want.velocities]
            for (_, a), (_, b) in zip(got.velocities, want.velocities):
                np.testing.assert_array_equal(a, b)
        assert child.counters == here.counters and child.last_status == here.last_status
        assert child.track_length == here.track_length == 6
        wall_ms, cpu_ms = child.last_elapsed_ms
        assert wall_ms > 0 and cpu_ms > 0
        child.reset()
        assert child.track_length == 0
    finally:
        child.close()
    child.close()                                   # idempotent
    assert child._child.poll() is not None          # the child has ended
    with pytest.raises(OdometryProcessError, match='closed'):
        child.register(0, _drive(4.0, 1)[0][1])


def test_a_dead_odometry_process_fails_over_to_odometry_in_this_process():
    import os
    import signal
    front = _paper_front(odometry_process=True)
    drive = _drive(5.0, 6)
    for i, (stamp, points, _) in enumerate(drive[:3]):
        front.add_sweep(stamp, points)
        _wait_registered(front, i + 1)
    os.kill(front.odometry.pid, signal.SIGKILL)
    front.odometry._child.wait()
    front.add_sweep(*drive[3][:2])
    front.settle()
    status = front.velocity_status()
    # The first sweep after the kill failed (counted, named); the next ones are registered
    # in this process, on a new track.
    assert status['odometry_failed'] == 1 and 'odometry process failed' in status['odometry']
    assert isinstance(front.odometry, LidarOdometry)
    for i, (stamp, points, _) in enumerate(drive[4:]):
        front.add_sweep(stamp, points)
        _wait_registered(front, 4 + i)
    front.settle()
    assert front.odometry.counters == {'registered': 5, 'failed': 1, 'tracks': 2}
    front.close()


def test_the_odometry_process_ends_once_a_velocity_topic_speaks():
    front = _paper_front('auto', odometry_process=True)
    drive = _drive(5.0, 3)
    front.add_sweep(*drive[0][:2])
    child = front.odometry._child
    front.add_velocity(50 * MS, np.array([5.0, 0.0, 0.0]))
    assert child.wait(timeout=30) == 0
    for stamp, points, _ in drive[1:]:
        front.add_sweep(stamp, points)          # no registration: the topic gives velocity
    front.settle()
    assert front.velocity_status()['odometry_registered'] == 1
    front.close()
