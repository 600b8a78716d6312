"""Known-answer tests of the IMU ego-motion (sparse_enhance.core.imu)."""

import math

import numpy as np
import pytest

from sparse_enhance.core.geometry import (euler_to_matrix, invert_transform, matrix_to_euler,
                                          quaternion_to_matrix, rotation_angle_deg, rotation_exp,
                                          rotation_log)
from sparse_enhance.core.imu import GRAVITY_M_S2, ImuIntegrator
from sparse_enhance.errors import ConfigError, EgoMotionError

MS = 1_000_000
G = np.array([0.0, 0.0, GRAVITY_M_S2])


def _circle(rate_hz: float, seconds: float, speed: float, yaw_rate: float):
    """Return samples of a car on a circle at constant speed: stamps, gyro, accel, velocity."""
    n = int(round(seconds * rate_hz)) + 1
    stamps = (np.arange(n) * (1e9 / rate_hz)).astype(np.int64) + 5_000 * MS
    gyro = np.tile([0.0, 0.0, yaw_rate], (n, 1))
    accel = np.tile([0.0, yaw_rate * speed, GRAVITY_M_S2], (n, 1))   # centripetal + gravity
    velocity = np.tile([speed, 0.0, 0.0], (n, 1))
    return stamps, gyro, accel, velocity


def _circle_pose(t: float, speed: float, yaw_rate: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(0.0, 0.0, yaw_rate * t)
    T[:3, 3] = [speed / yaw_rate * math.sin(yaw_rate * t),
                speed / yaw_rate * (1 - math.cos(yaw_rate * t)), 0.0]
    return T


def _pose_error(T: np.ndarray, expected: np.ndarray) -> tuple[float, float]:
    delta = invert_transform(expected) @ T
    return rotation_angle_deg(delta[:3, :3]), float(np.linalg.norm(delta[:3, 3]))


def test_rotation_helpers_roundtrip():
    angles = np.array([0.1, -0.2, 2.5])
    R = euler_to_matrix(*angles)
    np.testing.assert_allclose(matrix_to_euler(R), angles, atol=1e-12)
    np.testing.assert_allclose(rotation_exp(rotation_log(R)), R, atol=1e-12)
    half = math.sqrt(0.5)
    np.testing.assert_allclose(quaternion_to_matrix([0.0, 0.0, half, half]),
                               euler_to_matrix(0.0, 0.0, math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(rotation_log(euler_to_matrix(0.0, 0.0, math.pi)),
                               [0.0, 0.0, math.pi], atol=1e-6)


@pytest.mark.parametrize('rate_hz', [10.0, 100.0, 400.0])
def test_constant_rate_gyro_gives_known_rotation(rate_hz):
    imu = ImuIntegrator('paper', initial_velocity='zero')
    stamps, gyro, _, _ = _circle(rate_hz, 1.0, 0.0, 0.3)
    for s, w in zip(stamps, gyro):
        imu.add_imu(int(s), w, G)
    T = imu.relative_pose(int(stamps[0]), int(stamps[-1]))
    # Points of the first IMU frame, seen from the last one: inverse of the yaw.
    np.testing.assert_allclose(T[:3, :3], euler_to_matrix(0.0, 0.0, -0.3), atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], 0.0, atol=1e-9)


def test_constant_acceleration_with_measured_initial_velocity():
    imu = ImuIntegrator('paper')   # initial_velocity='measured'
    imu.add_velocity(0, [2.0, 0.0, 0.0])
    for i in range(101):
        imu.add_imu(i * 10 * MS, np.zeros(3), [0.5, 0.0, GRAVITY_M_S2], [0.0, 0.0, 0.0, 1.0])
    T = imu.relative_pose(0, 1_000 * MS)
    # x(1 s) = v0 t + a t^2 / 2 = 2.25 m; the first frame's origin is 2.25 m behind.
    np.testing.assert_allclose(T[:3, 3], [-2.25, 0.0, 0.0], atol=1e-9)
    T_mid = imu.relative_pose(0, 505 * MS)
    np.testing.assert_allclose(T_mid[0, 3], -(2.0 * 0.505 + 0.25 * 0.505 ** 2), atol=1e-9)


@pytest.mark.parametrize('mode,rate_hz,tol_m', [('paper', 400.0, 0.02), ('paper', 100.0, 0.06),
                                                ('velocity', 100.0, 0.01),
                                                ('velocity', 10.0, 0.05)])
def test_circle_reproduces_known_pose(mode, rate_hz, tol_m):
    speed, yaw_rate = 10.0, 0.5
    stamps, gyro, accel, velocity = _circle(rate_hz, 2.0, speed, yaw_rate)
    imu = ImuIntegrator(mode)
    for s, w, a, v in zip(stamps, gyro, accel, velocity):
        imu.add_imu(int(s), w, a, [0.0, 0.0, 0.0, 1.0])   # level at the start
        imu.add_velocity(int(s), v)
    T = imu.relative_pose(int(stamps[-1]), int(stamps[0]))   # T_imu0_imuEnd
    rot_deg, trans_m = _pose_error(T, _circle_pose(2.0, speed, yaw_rate))
    assert rot_deg < 1e-6 and trans_m < tol_m


def test_pose_mode_interpolates():
    imu = ImuIntegrator('pose')
    T1 = np.eye(4)
    T1[:3, :3] = euler_to_matrix(0.0, 0.0, 0.2)
    T1[:3, 3] = [2.0, 0.0, 0.0]
    imu.add_pose(0, np.eye(4))
    imu.add_pose(100 * MS, T1)
    T = imu.relative_pose(50 * MS, 0)     # T_imu0_imu50 = pose at 50 ms
    np.testing.assert_allclose(T[:3, 3], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], euler_to_matrix(0.0, 0.0, 0.1), atol=1e-12)
    with pytest.raises(EgoMotionError, match='outside'):
        imu.relative_pose(0, 500 * MS)


def test_camera_pose_uses_extrinsics():
    T_cam_imu = np.array([[0.0, -1.0, 0.0, 0.1], [0.0, 0.0, -1.0, 0.2], [1.0, 0.0, 0.0, 0.3],
                          [0.0, 0.0, 0.0, 1.0]])
    imu = ImuIntegrator('pose', T_cam_imu=T_cam_imu)
    T1 = np.eye(4)
    T1[0, 3] = 1.0                        # one metre forward (IMU x)
    imu.add_pose(0, np.eye(4))
    imu.add_pose(100 * MS, T1)
    T = imu.relative_camera_pose(0, 100 * MS)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, -1.0], atol=1e-12)   # camera z forward


def test_gap_is_reported_not_bridged():
    imu = ImuIntegrator('paper', initial_velocity='zero', max_gap_ns=150 * MS)
    for stamp in [0, 100, 200, 600, 700, 800]:
        imu.add_imu(stamp * MS, [0.0, 0.0, 0.1], G)
    assert imu.covers(0, 200 * MS) and imu.covers(600 * MS, 800 * MS)
    with pytest.raises(EgoMotionError, match='gap-free'):
        imu.relative_pose(100 * MS, 700 * MS)
    with pytest.raises(EgoMotionError, match='gap-free'):
        imu.relative_pose(800 * MS, 2_000 * MS)


def test_no_data_and_missing_initial_velocity_raise():
    with pytest.raises(EgoMotionError, match='no usable IMU'):
        ImuIntegrator('paper').relative_pose(0, 1)
    imu = ImuIntegrator('velocity')
    imu.add_imu(0, np.zeros(3), G)
    imu.add_imu(100 * MS, np.zeros(3), G)
    # IMU samples without any velocity: the message names the missing velocity.
    with pytest.raises(EgoMotionError, match='no velocity measurement yet'):
        imu.relative_pose(0, 100 * MS)
    imu.add_velocity(0, [1.0, 0.0, 0.0])
    imu.clear_velocities()
    assert imu.num_velocities == 0
    with pytest.raises(EgoMotionError, match='no velocity measurement yet'):
        imu.relative_pose(0, 100 * MS)
    with pytest.raises(EgoMotionError, match='no pose'):
        ImuIntegrator('pose').relative_pose(0, 1)


def test_out_of_order_and_duplicate_samples():
    rng = np.random.default_rng(0)
    stamps, gyro, accel, velocity = _circle(100.0, 1.0, 5.0, 0.4)
    gyro = gyro + rng.normal(0.0, 0.01, gyro.shape)
    ordered = ImuIntegrator('velocity')
    shuffled = ImuIntegrator('velocity')
    for s, w, a, v in zip(stamps, gyro, accel, velocity):
        ordered.add_imu(int(s), w, a)
        ordered.add_velocity(int(s), v)
    for i in rng.permutation(len(stamps)):
        shuffled.add_imu(int(stamps[i]), [9.0, 9.0, 9.0], accel[i])    # wrong, replaced below
        shuffled.add_velocity(int(stamps[i]), velocity[i])
    for i in rng.permutation(len(stamps)):
        shuffled.add_imu(int(stamps[i]), gyro[i], accel[i])            # duplicate stamp wins
    a, b = int(stamps[3]), int(stamps[-5])
    np.testing.assert_allclose(shuffled.relative_pose(a, b), ordered.relative_pose(a, b),
                               atol=1e-12)


def test_history_is_trimmed_and_paper_state_carried():
    imu = ImuIntegrator('paper', history_ns=1_000 * MS)
    imu.add_velocity(0, [1.0, 0.0, 0.0])
    for i in range(301):
        imu.add_imu(i * 10 * MS, np.zeros(3), G)
    # 3 s of constant 1 m/s: the velocity state survives dropping the first samples.
    T = imu.relative_pose(2_900 * MS, 3_000 * MS)
    np.testing.assert_allclose(T[:3, 3], [-0.1, 0.0, 0.0], atol=1e-9)
    with pytest.raises(EgoMotionError):
        imu.relative_pose(0, 100 * MS)


def test_bad_configuration_raises():
    with pytest.raises(ConfigError, match='egomotion mode'):
        ImuIntegrator('magic')
    with pytest.raises(ConfigError, match='initial_velocity'):
        ImuIntegrator('paper', initial_velocity='guess')


def test_paper_mode_levels_from_accelerometer_less_measured_acceleration():
    # Braking at 1 m/s^2 without an orientation: the measured velocities give dv/dt, so the
    # initial attitude stays level and the deceleration is not mistaken for a pitch.
    imu = ImuIntegrator('paper')
    for i in range(101):
        stamp = i * 10 * MS
        imu.add_imu(stamp, np.zeros(3), [-1.0, 0.0, GRAVITY_M_S2])
        imu.add_velocity(stamp, [3.0 - 0.01 * i, 0.0, 0.0])
    T = imu.relative_pose(0, 1_000 * MS)
    np.testing.assert_allclose(T[:3, 3], [-2.5, 0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize('model, lateral_m', [('nonholonomic', 0.0), ('measured', 0.05)])
def test_velocity_model_drops_the_sideslip_of_a_wheeled_vehicle(model, lateral_m):
    # 1 s straight ahead at 2.5 m/s, the velocity sensor reporting 2 % sideways slip
    # (KITTI's OXTS on drive 0052: 1.1 deg) and a little vertical motion.
    imu = ImuIntegrator('velocity', velocity_model=model)
    for i in range(11):
        stamp = i * 100 * MS
        imu.add_imu(stamp, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        imu.add_velocity(stamp, np.array([2.5, 0.05, 0.01]))
    T = imu.relative_pose(0, 1000 * MS)    # T_imu1_imu0: the start as seen from the end
    speed = float(np.linalg.norm([2.5, 0.05, 0.01]))
    expected = [-speed, 0.0, 0.0] if model == 'nonholonomic' else [-2.5, -0.05, -0.01]
    np.testing.assert_allclose(T[:3, 3], expected, atol=1e-9)
    assert abs(T[1, 3]) == pytest.approx(lateral_m, abs=1e-9)


def test_velocity_model_keeps_reversing_and_rejects_unknown_models():
    imu = ImuIntegrator('velocity', velocity_model='nonholonomic')
    for i in range(3):
        imu.add_imu(i * 100 * MS, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        imu.add_velocity(i * 100 * MS, np.array([-1.0, 0.2, 0.0]))
    T = imu.relative_pose(0, 200 * MS)
    assert T[0, 3] == pytest.approx(0.2 * float(np.hypot(1.0, 0.2)))
    with pytest.raises(ConfigError, match='velocity_model'):
        ImuIntegrator('velocity', velocity_model='sideways')


def test_euler_quaternion_matches_the_rotation_matrix():
    from sparse_enhance.core.geometry import euler_to_quaternion_xyzw
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform([-3.0, -1.5, -3.1], [3.0, 1.5, 3.1], (50, 3)):
        q = euler_to_quaternion_xyzw(roll, pitch, yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(quaternion_to_matrix(q), euler_to_matrix(roll, pitch, yaw),
                                   atol=1e-12)


def test_velocity_change_is_the_integrated_acceleration_in_the_frame_at_b():
    imu = ImuIntegrator('paper', initial_velocity='zero')
    yaw_rate = 0.2
    for i in range(101):
        # Level, accelerating 0.5 m/s^2 along its own x while it turns (no centripetal term:
        # it starts at rest, and the check is over 0.2 s).
        imu.add_imu(i * 10 * MS, [0.0, 0.0, yaw_rate], [0.5, 0.0, GRAVITY_M_S2],
                    [0.0, 0.0, 0.0, 1.0])
    dv = imu.velocity_change(300 * MS, 500 * MS)
    # 0.1 m/s gained, along the IMU x of the times in between: in the frame at b it points
    # slightly to -y (the vehicle turned left by 0.02 rad on average since then).
    np.testing.assert_allclose(np.linalg.norm(dv), 0.1, rtol=1e-3)
    np.testing.assert_allclose(dv[1] / dv[0], -math.tan(0.5 * yaw_rate * 0.2), atol=2e-3)
    np.testing.assert_allclose(imu.velocity_change(500 * MS, 500 * MS), 0.0, atol=1e-12)
    with pytest.raises(EgoMotionError, match='paper mode'):
        ImuIntegrator('velocity').velocity_change(0, MS)
