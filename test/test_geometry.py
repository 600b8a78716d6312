"""Rotations and transforms (core/geometry.py): known answers and round trips."""

import math

import numpy as np

from sparse_enhance.core.geometry import (euler_to_matrix, euler_to_quaternion_xyzw,
                                          invert_transform, matrix_to_euler,
                                          quaternion_to_matrix, quaternion_xyzw_from_matrix,
                                          rotation_angle_deg, rotation_exp, rotation_log)


def test_yaw_of_90_degrees_turns_x_into_y():
    np.testing.assert_allclose(euler_to_matrix(0.0, 0.0, math.pi / 2) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-12)


def test_euler_quaternion_matrix_round_trips():
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform(-1.2, 1.2, (20, 3)):
        R = euler_to_matrix(roll, pitch, yaw)
        np.testing.assert_allclose(matrix_to_euler(R), [roll, pitch, yaw], atol=1e-12)
        q = euler_to_quaternion_xyzw(roll, pitch, yaw)
        np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)
        q_back = quaternion_xyzw_from_matrix(R)
        np.testing.assert_allclose(q_back, q if q[3] >= 0 else -q, atol=1e-12)
        np.testing.assert_allclose(rotation_exp(rotation_log(R)), R, atol=1e-12)


def test_inverse_transform_and_angle():
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(0.1, -0.2, 0.3)
    T[:3, 3] = [1.0, -2.0, 0.5]
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)
    assert abs(rotation_angle_deg(rotation_exp([0.0, 0.0, math.radians(30)])) - 30.0) < 1e-9
