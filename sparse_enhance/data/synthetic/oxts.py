"""The simulated OXTS RT3003 of a synthetic drive: true state plus noisy IMU measurements."""

import math

import numpy as np

from sparse_enhance.data import kitti
from sparse_enhance.data.synthetic.trajectory import _tilt, _Trajectory

GRAVITY_MPS2 = 9.81
_ORIGIN_LAT_DEG = 49.011
_ORIGIN_LON_DEG = 8.4165
_ORIGIN_ALT_M = 112.0


def _enu_to_latlon(east: np.ndarray, north: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Invert the devkit's Mercator projection (scale cos(lat0)) around the fixed origin."""
    scale = math.cos(math.radians(_ORIGIN_LAT_DEG))
    er = kitti.EARTH_RADIUS_M
    mx0 = scale * er * math.radians(_ORIGIN_LON_DEG)
    my0 = scale * er * math.log(math.tan(math.pi * (90.0 + _ORIGIN_LAT_DEG) / 360.0))
    lon = np.degrees((mx0 + east) / (scale * er))
    lat = 360.0 / math.pi * np.arctan(np.exp((my0 + north) / (scale * er))) - 90.0
    return lat, lon


def _oxts_records(traj: _Trajectory, idx: np.ndarray, gyro: np.ndarray,
                  accel: np.ndarray, rng: np.random.Generator) -> list:
    """Build OXTS records at fine indices ``idx`` with measured (noisy) ``gyro``/``accel``."""
    lat, lon = _enu_to_latlon(traj.x[idx], traj.y[idx])
    lat[idx == traj.index(0.0)] = _ORIGIN_LAT_DEG
    roll, pitch, yaw = traj.roll[idx], traj.pitch[idx], traj.yaw[idx]
    ve = traj.speed[idx] * np.cos(yaw)
    vn = traj.speed[idx] * np.sin(yaw)
    tilt = _tilt(roll, pitch)
    acc_level = np.einsum('nij,nj->ni', tilt, accel)
    gyro_level = np.einsum('nij,nj->ni', tilt, gyro)
    records = []
    yaw_wrapped = np.angle(np.exp(1j * yaw))
    for k in range(idx.shape[0]):
        values = [lat[k], lon[k], _ORIGIN_ALT_M + traj.z[idx[k]], roll[k], pitch[k],
                  yaw_wrapped[k], vn[k], ve[k], traj.speed[idx[k]], 0.0, traj.vz[idx[k]],
                  *accel[k], *acc_level[k], *gyro[k], *gyro_level[k],
                  0.05 + 0.02 * rng.uniform(), 0.02 + 0.01 * rng.uniform(), 4, 9, 5, 5, 0]
        records.append(kitti.OxtsRecord.from_array(values))
    return records


def _imu_truth(traj: _Trajectory, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the true body angular rate (rad/s) and specific force (m/s^2, with gravity)."""
    acc_world = np.concatenate([traj.accel_xy[idx], traj.az[idx, None]], axis=1)
    acc_world[:, 2] += GRAVITY_MPS2
    f_body = np.einsum('nji,nj->ni', traj.R[idx], acc_world)
    return traj.omega_body[idx], f_body
