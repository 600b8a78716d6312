"""The ego vehicle's drive: a smooth planar path with body jitter, on a 1 kHz grid.

Frames: ``enu`` is the scene's local east-north-up frame (origin: the ground point below the IMU
at the first frame); the body (``imu``) frame is x forward, y left, z up.
"""

import math

import numpy as np

from sparse_enhance.core.geometry import euler_to_matrix
from sparse_enhance.data.synthetic.config import SynthConfig

_IMU_HEIGHT_M = 0.93  # KITTI's OXTS above the road; the Velodyne sits 0.80 m higher (1.73 m).
_PRE_S = 8.0  # The street starts this long (at drive speed) behind the first frame.
_POST_S = 20.0  # ... and ends this long after the last one.
_FINE_DT_S = 1e-3


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _tilt(roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Return (..., 3, 3) ``Ry(pitch) @ Rx(roll)``: body -> level (yaw-only) frame."""
    zero = np.zeros_like(roll)
    return euler_to_matrix(roll, pitch, zero)


# ---------------------------------------------------------------------------------------------
# Trajectory.

class _Trajectory:
    """Smooth planar drive with turns and pitch/roll/height jitter, on a 1 kHz grid.

    Everything is analytic except heading and position, which are integrated on the fine grid
    (trapezoid) so that velocity, angular rate and acceleration are their exact derivatives up
    to O(dt^2).
    """

    def __init__(self, rng: np.random.Generator, duration_s: float, cfg: SynthConfig) -> None:
        low, high = cfg.speed_range_mps
        self.t0 = -_PRE_S
        n = int(round((duration_s + _PRE_S + _POST_S) / _FINE_DT_S)) + 1
        t = self.t0 + np.arange(n) * _FINE_DT_S
        self.t = t
        mid = rng.uniform(low + 0.4 * (high - low), high - 0.4 * (high - low))
        room = min(mid - low, high - mid) * 0.92
        a1 = room * rng.uniform(0.55, 0.8)
        a2 = room - a1
        w1 = 2 * math.pi / rng.uniform(14.0, 24.0)
        w2 = 2 * math.pi / rng.uniform(4.0, 7.0)
        p1, p2 = rng.uniform(0, 2 * math.pi, 2)
        v = mid + a1 * np.sin(w1 * t + p1) + a2 * np.sin(w2 * t + p2)
        dv = a1 * w1 * np.cos(w1 * t + p1) + a2 * w2 * np.cos(w2 * t + p2)
        ddv = -a1 * w1 ** 2 * np.sin(w1 * t + p1) - a2 * w2 ** 2 * np.sin(w2 * t + p2)

        # Curvature: Gaussian bumps (turns), the first soon after the start so that even a
        # short drive turns; amplitude keeps the lateral acceleration below ~3 m/s^2.
        kappa = np.zeros(n)
        centre = rng.uniform(1.5, 4.0)
        while centre < t[-1] + 5:
            width = rng.uniform(1.2, 2.5)
            speed = float(np.interp(centre, t, v))
            amp = rng.choice([-1.0, 1.0]) * min(1.0 / rng.uniform(30.0, 70.0), 3.0 / speed ** 2)
            bump = amp * np.exp(-0.5 * ((t - centre) / width) ** 2)
            kappa += bump
            centre += rng.uniform(6.0, 12.0)
        self.speed = v
        self.yaw_rate = v * kappa
        heading0 = rng.uniform(-math.pi, math.pi)
        i0 = int(round(-self.t0 / _FINE_DT_S))
        yaw = _cumtrapz(self.yaw_rate, _FINE_DT_S)
        yaw += heading0 - yaw[i0]
        x = _cumtrapz(v * np.cos(yaw), _FINE_DT_S)
        y = _cumtrapz(v * np.sin(yaw), _FINE_DT_S)
        self.yaw = yaw
        self.x = x - x[i0]
        self.y = y - y[i0]
        self.accel_xy = np.stack([dv * np.cos(yaw) - v * self.yaw_rate * np.sin(yaw),
                                  dv * np.sin(yaw) + v * self.yaw_rate * np.cos(yaw)], axis=1)

        # Body jitter: road roughness (sinusoids) plus pitch from braking/accelerating.
        def jitter(amp: float, periods: tuple[float, float]) -> tuple[np.ndarray, ...]:
            val = np.zeros(n)
            d1 = np.zeros(n)
            d2 = np.zeros(n)
            for _ in range(3):
                a = amp * rng.uniform(0.3, 1.0) / 3
                w = 2 * math.pi / rng.uniform(*periods)
                p = rng.uniform(0, 2 * math.pi)
                val += a * np.sin(w * t + p)
                d1 += a * w * np.cos(w * t + p)
                d2 -= a * w * w * np.sin(w * t + p)
            return val, d1, d2

        roll, droll, _ = jitter(math.radians(0.6), (0.4, 2.5))
        pitch, dpitch, _ = jitter(math.radians(0.5), (0.4, 2.5))
        squat = 0.004  # rad of pitch per m/s^2 (nose dips when braking: positive pitch).
        pitch = pitch - squat * dv
        dpitch = dpitch - squat * ddv
        z, dz, ddz = jitter(0.012, (0.3, 1.5))
        self.roll, self.pitch = roll, pitch
        self.z = _IMU_HEIGHT_M + z
        self.vz, self.az = dz, ddz
        # Body angular rate of ZYX Euler angles.
        cr, sr = np.cos(roll), np.sin(roll)
        cp, sp = np.cos(pitch), np.sin(pitch)
        self.omega_body = np.stack([
            droll - self.yaw_rate * sp,
            dpitch * cr + self.yaw_rate * sr * cp,
            self.yaw_rate * cr * cp - dpitch * sr], axis=1)
        self.R = euler_to_matrix(roll, pitch, yaw)

    def index(self, time_s: 'np.ndarray | float') -> np.ndarray:
        """Return fine-grid indices of times (s since the first frame; multiples of 1 ms)."""
        return np.round((np.asarray(time_s) - self.t0) / _FINE_DT_S).astype(np.int64)

    def T_enu_imu(self, idx: int) -> np.ndarray:
        """Return the 4x4 pose of the IMU in the ENU scene frame at fine index ``idx``."""
        T = np.eye(4)
        T[:3, :3] = self.R[idx]
        T[:3, 3] = (self.x[idx], self.y[idx], self.z[idx])
        return T

    def path(self, ds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the driven path resampled every ``ds`` m: (s (M,), xy (M, 2), heading (M,))."""
        steps = np.hypot(np.diff(self.x), np.diff(self.y))
        s_fine = np.concatenate([[0.0], np.cumsum(steps)])
        s_fine -= s_fine[self.index(0.0)]
        s = np.arange(s_fine[0], s_fine[-1], ds)
        xy = np.stack([np.interp(s, s_fine, self.x), np.interp(s, s_fine, self.y)], axis=1)
        return s, xy, np.interp(s, s_fine, self.yaw)


def _cumtrapz(values: np.ndarray, dt: float) -> np.ndarray:
    out = np.zeros_like(values)
    out[1:] = np.cumsum(0.5 * (values[1:] + values[:-1]) * dt)
    return out
