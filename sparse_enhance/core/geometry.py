"""Rotations and rigid transforms: the one definition of each convention the package uses.

Euler angles are roll, pitch, yaw with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the paper's
``R_yaw R_pitch R_roll``, KITTI's OXTS and devkit convention); quaternions are (x, y, z, w)
as in ROS messages; ``T_b_a`` (4x4) maps points in frame a into frame b.
"""

import math

import numpy as np


def euler_to_matrix(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Return ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the paper's ``R_yaw R_pitch R_roll``).

    Args:
        roll: (...) float64 angles about x, radians.
        pitch: (...) float64 angles about y, radians.
        yaw: (...) float64 angles about z, radians.

    Returns:
        (..., 3, 3) float64 rotation matrices.
    """
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rows = [
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        np.stack([-sp, cp * sr, cp * cr], axis=-1)]
    return np.stack(rows, axis=-2)


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """Invert :func:`euler_to_matrix` (pitch in [-pi/2, pi/2]).

    Args:
        R: (..., 3, 3) rotation matrices.

    Returns:
        (..., 3) float64 ``(roll, pitch, yaw)`` in radians.
    """
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_to_quaternion_xyzw(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Return the unit quaternion (x, y, z, w) of ``Rz(yaw) Ry(pitch) Rx(roll)``.

    Args:
        roll: rad.
        pitch: rad.
        yaw: rad.

    Returns:
        (4,) float64, the rotation :func:`euler_to_matrix` gives (w >= 0 up to sign).
    """
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def quaternion_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Convert unit quaternions (x, y, z, w), as in sensor_msgs/Imu, to rotation matrices.

    Args:
        q_xyzw: (..., 4) quaternions; they are normalised first.

    Returns:
        (..., 3, 3) float64 rotation matrices.
    """
    q = np.asarray(q_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)]
    return np.stack(rows, axis=-2)


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Return the rotation vector (axis * angle, radians) of a 3x3 rotation matrix.

    Args:
        R: (3, 3) rotation matrix.

    Returns:
        (3,) float64 rotation vector.
    """
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return axis / 2.0
    if math.pi - angle < 1e-6:
        # Near 180 degrees the skew part vanishes; take the axis from the symmetric part.
        values, vectors = np.linalg.eigh((R + R.T) / 2.0)
        return vectors[:, np.argmax(values)] * angle
    return axis * (angle / (2.0 * math.sin(angle)))


def rotation_exp(rotvec: np.ndarray) -> np.ndarray:
    """Return the 3x3 rotation matrix of a rotation vector (Rodrigues' formula).

    Args:
        rotvec: (3,) axis * angle, radians.

    Returns:
        (3, 3) float64 rotation matrix.
    """
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    k = np.array([[0.0, -rotvec[2], rotvec[1]], [rotvec[2], 0.0, -rotvec[0]],
                  [-rotvec[1], rotvec[0], 0.0]])
    if angle < 1e-12:
        return np.eye(3) + k
    k /= angle
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Invert a rigid 4x4 transform (``T_b_a`` from ``T_a_b``).

    Args:
        T: (..., 4, 4) rigid transforms.

    Returns:
        (..., 4, 4) float64 inverses.
    """
    R = T[..., :3, :3]
    out = np.zeros(T.shape, dtype=np.float64)
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3] = -np.einsum('...ji,...j->...i', R, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def rotation_angle_deg(R: np.ndarray) -> float:
    """Return the angle of a 3x3 rotation matrix in degrees (for error reports)."""
    return math.degrees(float(np.linalg.norm(rotation_log(R))))


def quaternion_xyzw_from_matrix(R: np.ndarray) -> np.ndarray:
    """Convert a 3x3 rotation matrix to a unit quaternion (x, y, z, w) with w >= 0.

    Args:
        R: 3x3 rotation matrix (orthonormalised first, so slightly noisy input is fine).

    Returns:
        (4,) float64 quaternion.
    """
    u, _, vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    R = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    # Shepperd's method: branch on the largest of w, x, y, z for numerical stability.
    trace = np.trace(R)
    diag = np.diag(R)
    k = int(np.argmax([trace, *diag]))
    if k == 0:
        w = 0.5 * math.sqrt(max(1.0 + trace, 0.0))
        s = 0.25 / w
        q = [(R[2, 1] - R[1, 2]) * s, (R[0, 2] - R[2, 0]) * s, (R[1, 0] - R[0, 1]) * s, w]
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        v = 0.5 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 0.0))
        s = 0.25 / v
        q = [0.0, 0.0, 0.0, (R[m, j] - R[j, m]) * s]
        q[i] = v
        q[j] = (R[j, i] + R[i, j]) * s
        q[m] = (R[m, i] + R[i, m]) * s
    quat = np.asarray(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat
