"""Ego-motion between two stamps from an IMU stream (the paper's Sec. 3.1, Eq. 2 and 3).

Three modes, all fed through the same :class:`ImuIntegrator`:

``paper``
    The paper's Euler integration. Roll, pitch and yaw are each integrated from the gyro rate
    (zero-order hold per sample), the attitude is ``R = R_yaw @ R_pitch @ R_roll``; the
    accelerometer's specific force is rotated into the world frame, gravity is removed, and a
    velocity state is integrated (piecewise-constant acceleration, exact for a constant one).
    The velocity state starts at the first velocity measurement of each stream segment
    (``initial_velocity='measured'``) or at zero (``'zero'``); later velocity measurements are
    not used, so the error grows with time, exactly as in the paper. ``'latest'`` starts each
    query's integration afresh from the latest velocity measurement at or before its stamps
    (the accelerometer then only bridges the frame interval; the first measurements of a
    LiDAR-odometry track are its worst, and ``'measured'`` would keep their error forever).
``velocity``
    The same gyro attitude, translation from measured velocities (IMU frame, for example KITTI
    OXTS ``vf, vl, vu`` levelled back into the body frame, or a TwistStamped) integrated with
    the trapezoid rule.
``pose``
    A given pose source (``add_pose``: OXTS poses, ground truth), interpolated per stamp.

Stamps may arrive out of order and twice (the later arrival of a stamp replaces the earlier
one). A gap between consecutive samples longer than ``max_gap_ns`` splits the stream into
segments; a query that spans a gap, or that lies further than ``max_extrapolation_ns``
outside the data, raises :class:`EgoMotionError` instead of returning a wrong pose.

Frames: the IMU frame is the body frame of the samples (KITTI OXTS: x forward, y left, z up);
the world frame is z up (gravity ``-9.80665 m/s^2`` along world z).
"""

from dataclasses import dataclass
import logging
import math

import numpy as np

from sparse_enhance.core.geometry import (euler_to_matrix, invert_transform, matrix_to_euler,
                                          quaternion_to_matrix, rotation_exp, rotation_log)
from sparse_enhance.errors import ConfigError, EgoMotionError

_LOG = logging.getLogger(__name__)

GRAVITY_M_S2 = 9.80665
EGOMOTION_MODES = ('paper', 'velocity', 'pose')
INITIAL_VELOCITIES = ('latest', 'measured', 'zero')
VELOCITY_MODELS = ('measured', 'nonholonomic')


@dataclass(frozen=True)
class _Segment:
    """The integrated states of one gap-free run of samples (all arrays share index i)."""

    stamps_ns: np.ndarray      # (n,) int64
    angles: np.ndarray         # (n, 3) roll, pitch, yaw at each sample
    rates: np.ndarray          # (n, 3) gyro rate held from sample i to i + 1
    position: np.ndarray       # (n, 3) world position of the IMU
    velocity: np.ndarray       # (n, 3) world velocity at each sample
    accel: np.ndarray          # (n, 3) world acceleration held from i to i + 1 (paper mode)


class ImuIntegrator:
    """Relative IMU (or camera) poses between any two stamps covered by the stream.

    Args:
        mode: ``'paper'``, ``'velocity'`` or ``'pose'`` (see the module docstring).
        T_cam_imu: 4x4 float64 camera <- IMU extrinsics for :meth:`relative_camera_pose`;
            identity if None.
        max_gap_ns: Longest allowed spacing of consecutive samples (default 0.25 s, more than
            KITTI's 10 Hz sync OXTS with one dropped record).
        max_extrapolation_ns: How far a query stamp may lie outside the samples (default 60 ms;
            KITTI camera and OXTS stamps differ by a few ms).
        initial_velocity: Paper mode: ``'latest'`` (each query from the latest velocity
            measurement before it), ``'measured'`` (first velocity measurement of each
            segment; samples before it are unusable) or ``'zero'``.
        history_ns: Samples older than this behind the newest one are dropped (the paper-mode
            state at the new oldest sample is kept, so integration continues).
        velocity_model: ``'measured'`` (default): velocity measurements are used as given;
            ``'nonholonomic'``: a wheeled vehicle does not slide sideways, so each one is
            replaced by its speed along the IMU's x axis (forward), ``(sign(v_x) |v|, 0, 0)``
            (for a speed-only source such as wheel odometry, or a velocity whose direction
            is less trustworthy than its magnitude). Real KITTI: drive 0052's OXTS reports a
            steady 1.1 deg rightward slip (vl = -0.044 m/s at vf = 2.3 m/s) while the car
            drives straight down its lane (the camera's own motion, estimated from the
            images, shows no such slip); the slip shifts every depth flow sideways, and
            ``'nonholonomic'`` gains 0.6-0.85 dB of warp PSNR on the static road
            (``sparse-enhance flow-eval``: the ``ours v measured`` row). Synthetic drives
            have exact velocities, and there ``'measured'`` is exact (lever-arm and grade
            components make ``'nonholonomic'`` 0.5 % off).

    Raises:
        ConfigError: On an unknown mode or initial velocity, or a non-positive limit.
    """

    def __init__(self, mode: str = 'paper', *, T_cam_imu: 'np.ndarray | None' = None,
                 max_gap_ns: int = 250_000_000, max_extrapolation_ns: int = 60_000_000,
                 initial_velocity: str = 'measured', history_ns: int = 30_000_000_000,
                 velocity_model: str = 'measured') -> None:
        if mode not in EGOMOTION_MODES:
            raise ConfigError(f'egomotion mode must be one of {EGOMOTION_MODES}, got {mode!r}')
        if velocity_model not in VELOCITY_MODELS:
            raise ConfigError(f'velocity_model must be one of {VELOCITY_MODELS}, '
                              f'got {velocity_model!r}')
        self.velocity_model = velocity_model
        if initial_velocity not in INITIAL_VELOCITIES:
            raise ConfigError(f'initial_velocity must be one of {INITIAL_VELOCITIES}, '
                              f'got {initial_velocity!r}')
        if max_gap_ns <= 0 or max_extrapolation_ns < 0 or history_ns <= 0:
            raise ConfigError('max_gap_ns and history_ns must be > 0, max_extrapolation_ns >= 0')
        self.mode = mode
        self.T_cam_imu = np.eye(4) if T_cam_imu is None else np.asarray(T_cam_imu, np.float64)
        self._T_imu_cam = invert_transform(self.T_cam_imu)
        self.max_gap_ns = int(max_gap_ns)
        self.max_extrapolation_ns = int(max_extrapolation_ns)
        self.initial_velocity = initial_velocity
        self.history_ns = int(history_ns)
        # Raw samples keyed by stamp: a dict makes a duplicate stamp replace the old sample.
        self._imu: dict[int, np.ndarray] = {}      # stamp -> (gyro 3, accel 3, quat 4 or nan)
        self._vel: dict[int, np.ndarray] = {}      # stamp -> linear velocity (3,), IMU frame
        self._pose: dict[int, np.ndarray] = {}     # stamp -> T_world_imu (4, 4)
        self._anchor: 'tuple[int, np.ndarray, np.ndarray, np.ndarray] | None' = None
        self._segments: 'list[_Segment] | None' = None
        # (id(segment), stamp) -> (T_world_imu, its inverse); valid for the current segments
        # only (cleared when they are integrated anew). Frame t's sweeps and temporal frames
        # query the same stamps frame after frame.
        self._pose_memo: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ input
    def add_imu(self, stamp_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray,
                orientation_xyzw: 'np.ndarray | None' = None) -> None:
        """Add one IMU sample (IMU/body frame, as sensor_msgs/Imu).

        Args:
            stamp_ns: Sample time, int nanoseconds.
            gyro_rad_s: (3,) angular velocity, rad/s.
            accel_m_s2: (3,) specific force (gravity included, as accelerometers measure), m/s^2.
            orientation_xyzw: Optional (4,) attitude of the IMU in the z-up world frame; used
                for the initial attitude of a segment. Without it, paper mode levels roll
                and pitch from the first sample's accelerometer (less the kinematic
                acceleration dv/dt + w x v where velocities are measured), velocity mode
                starts level; yaw starts at 0.
        """
        quat = (np.full(4, np.nan) if orientation_xyzw is None
                else np.asarray(orientation_xyzw, np.float64).reshape(4))
        sample = np.concatenate([np.asarray(gyro_rad_s, np.float64).reshape(3),
                                 np.asarray(accel_m_s2, np.float64).reshape(3), quat])
        if not np.all(np.isfinite(sample[:6])):
            _LOG.warning('IMU sample at %d ns has non-finite values; dropped', stamp_ns)
            return
        self._add(self._imu, int(stamp_ns), sample)

    def add_velocity(self, stamp_ns: int, linear_m_s: np.ndarray) -> None:
        """Add one velocity measurement (IMU frame, m/s), e.g. from a TwistStamped.

        Args:
            stamp_ns: Measurement time, int nanoseconds.
            linear_m_s: (3,) linear velocity of the IMU in its own frame, m/s (reduced to
                its forward speed under the ``'nonholonomic'`` velocity model).
        """
        value = np.asarray(linear_m_s, np.float64).reshape(3)
        if not np.all(np.isfinite(value)):
            _LOG.warning('velocity at %d ns has non-finite values; dropped', stamp_ns)
            return
        if self.velocity_model == 'nonholonomic':
            value = np.array([math.copysign(float(np.linalg.norm(value)), value[0]), 0.0, 0.0])
        self._add(self._vel, int(stamp_ns), value)

    def clear_velocities(self) -> None:
        """Forget every velocity measurement (another velocity source takes over)."""
        self._vel.clear()
        self._segments = None

    @property
    def num_velocities(self) -> int:
        """Number of velocity measurements held."""
        return len(self._vel)

    def add_pose(self, stamp_ns: int, T_world_imu: np.ndarray) -> None:
        """Add one pose of the IMU (pose mode): OXTS pose or ground truth.

        Args:
            stamp_ns: Pose time, int nanoseconds.
            T_world_imu: (4, 4) float64 rigid transform world <- IMU.
        """
        self._add(self._pose, int(stamp_ns), np.asarray(T_world_imu, np.float64).reshape(4, 4))

    def _add(self, store: dict, stamp_ns: int, value: np.ndarray) -> None:
        if self._anchor is not None and stamp_ns <= self._anchor[0] and store is self._imu:
            _LOG.warning('IMU sample at %d ns is older than the kept history; dropped', stamp_ns)
            return
        if stamp_ns in store:
            _LOG.debug('duplicate stamp %d ns: the later sample replaces the earlier', stamp_ns)
        store[stamp_ns] = value
        self._segments = None
        self._trim(store)

    def _trim(self, store: dict) -> None:
        newest = max(store)
        limit = newest - self.history_ns
        # Trim in batches (10% hysteresis) so that adding a sample stays O(1) amortised.
        if min(store) >= limit - self.history_ns // 10:
            return
        if store is self._imu and self.mode == 'paper':
            self._keep_paper_state(limit)
        for stamp in [s for s in store if s < limit]:
            del store[stamp]
        self._segments = None

    def _keep_paper_state(self, limit: int) -> None:
        stamps = np.array(sorted(self._imu), dtype=np.int64)
        first = int(stamps[np.searchsorted(stamps, limit)])
        try:
            angles, position, velocity = self._state_at(first)
        except EgoMotionError:
            self._anchor = (first, None, None, None)
            return
        self._anchor = (first, angles, position, velocity)

    # ------------------------------------------------------------------ queries
    def relative_pose(self, stamp_a_ns: int, stamp_b_ns: int) -> np.ndarray:
        """Return ``T_imuB_imuA``: maps points in the IMU frame at stamp a into the one at b.

        Args:
            stamp_a_ns: First stamp, int ns.
            stamp_b_ns: Second stamp, int ns (may be before a).

        Returns:
            (4, 4) float64 rigid transform.

        Raises:
            EgoMotionError: No data, a gap longer than ``max_gap_ns`` between the stamps, a
                stamp outside the data by more than ``max_extrapolation_ns``, or (paper mode,
                ``initial_velocity='measured'``) no velocity measurement to start from.
        """
        a, b = int(stamp_a_ns), int(stamp_b_ns)
        if self.mode == 'pose':
            return invert_transform(self._pose_at(b)) @ self._pose_at(a)
        segment = self._segment_for(min(a, b), max(a, b))
        T_world_a = self._memo_pose(segment, a)[0]
        T_imub_world = self._memo_pose(segment, b)[1]
        if self.mode == 'paper' and self.initial_velocity == 'latest':
            # Restart the velocity state at the latest measurement s <= min(a, b): the
            # position from s on shifts by (v_measured(s) - v_state(s)) * (t - s).
            stamp, dv = self._velocity_correction(segment, min(a, b))
            T_world_a = T_world_a.copy()
            T_world_a[:3, 3] += dv * ((a - stamp) * 1e-9)
            T_world_b = self._memo_pose(segment, b)[0].copy()
            T_world_b[:3, 3] += dv * ((b - stamp) * 1e-9)
            T_imub_world = invert_transform(T_world_b)
        return T_imub_world @ T_world_a

    def _velocity_correction(self, seg: _Segment, stamp: int) -> tuple[int, np.ndarray]:
        """Return the latest velocity stamp <= stamp in the segment and its correction.

        The stamp is the segment's first measurement where none is earlier; the correction is
        the world-frame measured velocity there less the integrated velocity state.
        """
        stamps = np.array(sorted(self._vel), dtype=np.int64)
        inside = stamps[(stamps >= seg.stamps_ns[0] - self.max_extrapolation_ns)
                        & (stamps <= seg.stamps_ns[-1] + self.max_extrapolation_ns)]
        if len(inside) == 0:
            return int(seg.stamps_ns[0]), np.zeros(3)
        j = int(np.searchsorted(inside, stamp, side='right')) - 1
        s = int(inside[max(j, 0)])
        i, tau = self._locate(seg, s)
        angles, _, velocity = self._interp(seg, i, tau)
        measured = euler_to_matrix(angles[0], angles[1], angles[2]) @ self._vel[s]
        return s, measured - velocity

    def velocity_change(self, stamp_a_ns: int, stamp_b_ns: int) -> np.ndarray:
        """Return the accelerometer's velocity change from stamp a to b (paper mode only).

        The integrated velocity state (accelerometer less gravity, in the gyro's attitude)
        at b less that at a, in the IMU frame at b: add it to a velocity of time a expressed
        in the frame at b to carry that velocity to b. Independent of the integration's
        initial velocity (the change is linear in it).

        Args:
            stamp_a_ns: From, int ns.
            stamp_b_ns: To, int ns.

        Returns:
            (3,) float64 velocity change in the IMU frame at b, m/s.

        Raises:
            EgoMotionError: Not in paper mode, or the IMU data do not cover a and b.
        """
        if self.mode != 'paper':
            raise EgoMotionError(f'velocity_change needs paper mode, not {self.mode!r}')
        a, b = int(stamp_a_ns), int(stamp_b_ns)
        seg = self._segment_for(min(a, b), max(a, b))
        _, _, state_a = self._interp(seg, *self._locate(seg, a))
        angles_b, _, state_b = self._interp(seg, *self._locate(seg, b))
        R_b = euler_to_matrix(angles_b[0], angles_b[1], angles_b[2])
        return R_b.T @ (state_b - state_a)

    def relative_camera_pose(self, stamp_a_ns: int, stamp_b_ns: int) -> np.ndarray:
        """Return ``T_camB_camA = T_cam_imu @ T_imuB_imuA @ T_imu_cam`` (4, 4) float64.

        Raises:
            EgoMotionError: As :meth:`relative_pose`.
        """
        return self.T_cam_imu @ self.relative_pose(stamp_a_ns, stamp_b_ns) @ self._T_imu_cam

    def covers(self, stamp_a_ns: int, stamp_b_ns: int) -> bool:
        """Return whether :meth:`relative_pose` would succeed for these stamps."""
        try:
            self.relative_pose(stamp_a_ns, stamp_b_ns)
        except EgoMotionError:
            return False
        return True

    # ------------------------------------------------------------------ pose mode
    def _pose_at(self, stamp: int) -> np.ndarray:
        if not self._pose:
            raise EgoMotionError('pose mode: no pose received')
        stamps = np.array(sorted(self._pose), dtype=np.int64)
        i = int(np.searchsorted(stamps, stamp, side='right')) - 1
        if i < 0 or i >= len(stamps) - 1:
            edge = 0 if i < 0 else len(stamps) - 1
            if abs(stamp - int(stamps[edge])) > self.max_extrapolation_ns:
                raise EgoMotionError(f'pose mode: stamp {stamp} ns is outside the poses '
                                     f'[{stamps[0]}, {stamps[-1]}] ns')
            return self._pose[int(stamps[edge])]
        lo, hi = int(stamps[i]), int(stamps[i + 1])
        if hi - lo > self.max_gap_ns:
            raise EgoMotionError(f'pose mode: gap of {(hi - lo) / 1e9:.3f} s around {stamp} ns')
        T0, T1 = self._pose[lo], self._pose[hi]
        tau = (stamp - lo) / (hi - lo)
        out = np.eye(4)
        out[:3, :3] = T0[:3, :3] @ rotation_exp(tau * rotation_log(T0[:3, :3].T @ T1[:3, :3]))
        out[:3, 3] = (1.0 - tau) * T0[:3, 3] + tau * T1[:3, 3]
        return out

    # ------------------------------------------------------------------ integration
    def _segment_for(self, lo: int, hi: int) -> _Segment:
        if self._segments is None:
            self._pose_memo.clear()
            self._segments = self._integrate()
        if not self._segments:
            if self._imu and not self._vel:
                raise EgoMotionError(
                    f'{self.mode} mode: no velocity measurement yet ({len(self._imu)} IMU '
                    'samples): the IMU alone cannot give the velocity to start from (a '
                    'velocity or odometry topic, or LiDAR odometry, must give one)')
            raise EgoMotionError(f'{self.mode} mode: no usable IMU data '
                                 f'({len(self._imu)} samples, {len(self._vel)} velocities)')
        tol = self.max_extrapolation_ns
        for seg in self._segments:
            if seg.stamps_ns[0] - tol <= lo and hi <= seg.stamps_ns[-1] + tol:
                return seg
        spans = ', '.join(f'[{s.stamps_ns[0]}, {s.stamps_ns[-1]}]' for s in self._segments[-3:])
        raise EgoMotionError(f'{self.mode} mode: no gap-free IMU data covers [{lo}, {hi}] ns '
                             f'(covered: {spans})')

    def _state_at(self, stamp: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        seg = self._segment_for(stamp, stamp)
        i, tau = self._locate(seg, stamp)
        return self._interp(seg, i, tau)

    @staticmethod
    def _locate(seg: _Segment, stamp: int) -> tuple[int, float]:
        i = int(np.searchsorted(seg.stamps_ns, stamp, side='right')) - 1
        i = min(max(i, 0), len(seg.stamps_ns) - 1)
        return i, (stamp - int(seg.stamps_ns[i])) * 1e-9

    def _interp(self, seg: _Segment, i: int, tau: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        angles = seg.angles[i] + seg.rates[i] * tau
        if self.mode == 'paper':
            velocity = seg.velocity[i] + seg.accel[i] * tau
            position = seg.position[i] + seg.velocity[i] * tau + 0.5 * seg.accel[i] * tau ** 2
        else:
            # Velocity linear between samples (trapezoid rule), constant beyond the last one.
            if i + 1 < len(seg.stamps_ns) and tau >= 0.0:
                dt = (int(seg.stamps_ns[i + 1]) - int(seg.stamps_ns[i])) * 1e-9
                slope = (seg.velocity[i + 1] - seg.velocity[i]) / dt
            else:
                slope = np.zeros(3)
            velocity = seg.velocity[i] + slope * tau
            position = seg.position[i] + seg.velocity[i] * tau + 0.5 * slope * tau ** 2
        return angles, position, velocity

    def _memo_pose(self, seg: _Segment, stamp: int) -> tuple[np.ndarray, np.ndarray]:
        key = (id(seg), stamp)
        pair = self._pose_memo.get(key)
        if pair is None:
            if len(self._pose_memo) >= 256:
                self._pose_memo.clear()
            T = self._segment_pose(seg, stamp)
            pair = self._pose_memo[key] = (T, invert_transform(T))
        return pair

    def _segment_pose(self, seg: _Segment, stamp: int) -> np.ndarray:
        i, tau = self._locate(seg, stamp)
        angles, position, _ = self._interp(seg, i, tau)
        T = np.eye(4)
        T[:3, :3] = euler_to_matrix(angles[0], angles[1], angles[2])
        T[:3, 3] = position
        return T

    def _velocities_at(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity measurements interpolated at ``stamps`` and whether each is covered."""
        if not self._vel:
            return np.zeros((len(stamps), 3)), np.zeros(len(stamps), bool)
        vs = np.array(sorted(self._vel), dtype=np.int64)
        values = np.stack([self._vel[int(s)] for s in vs])
        j = np.clip(np.searchsorted(vs, stamps, side='right') - 1, 0, len(vs) - 1)
        j1 = np.minimum(j + 1, len(vs) - 1)
        span = (vs[j1] - vs[j]).astype(np.float64)
        w = np.where(span > 0, (stamps - vs[j]) / np.where(span > 0, span, 1.0), 0.0)
        w = np.clip(w, 0.0, 1.0)[:, None]
        out = (1.0 - w) * values[j] + w * values[j1]
        inside = (stamps >= vs[j]) & (stamps <= vs[j1]) & (span <= self.max_gap_ns)
        near_edge = (np.minimum(np.abs(stamps - vs[0]), np.abs(stamps - vs[-1]))
                     <= self.max_extrapolation_ns)
        return out, inside | near_edge

    def _integrate(self) -> list[_Segment]:
        if not self._imu:
            return []
        stamps = np.array(sorted(self._imu), dtype=np.int64)
        samples = np.stack([self._imu[int(s)] for s in stamps])
        breaks = np.flatnonzero(np.diff(stamps) > self.max_gap_ns) + 1
        segments = []
        for part in np.split(np.arange(len(stamps)), breaks):
            seg = self._integrate_segment(stamps[part], samples[part])
            if seg is not None:
                segments.append(seg)
        return segments

    def _initial_angles(self, stamps: np.ndarray, samples: np.ndarray) -> np.ndarray:
        if self._anchor is not None and self._anchor[0] == stamps[0] and \
                self._anchor[1] is not None:
            return self._anchor[1]
        quat = samples[0, 6:10]
        if np.all(np.isfinite(quat)):
            return matrix_to_euler(quaternion_to_matrix(quat))
        if self.mode != 'paper':
            # Gravity plays no part without the accelerometer: start level.
            return np.zeros(3)
        # The accelerometer reads gravity plus the kinematic acceleration; with velocity
        # measurements the latter is dv/dt + w x v (body frame) and is removed first, else
        # the level is off by atan(a / g) while accelerating (give an orientation to avoid it).
        gravity = samples[0, 3:6].copy()
        if len(stamps) > 1:
            velocity, covered = self._velocities_at(stamps[:2])
            if covered.all():
                dt = (int(stamps[1]) - int(stamps[0])) * 1e-9
                spin = np.cross(samples[0, 0:3], velocity[0])
                gravity -= (velocity[1] - velocity[0]) / dt + spin
        ax, ay, az = gravity
        return np.array([math.atan2(ay, az), math.atan2(-ax, math.hypot(ay, az)), 0.0])

    def _integrate_segment(self, stamps: np.ndarray, samples: np.ndarray
                           ) -> '_Segment | None':
        velocity_body, covered = self._velocities_at(stamps)
        anchored = (self._anchor is not None and self._anchor[0] == stamps[0]
                    and self._anchor[2] is not None)
        from_measured = self.initial_velocity in ('measured', 'latest')
        if self.mode == 'velocity' or (from_measured and not anchored):
            usable = np.flatnonzero(covered)
            if len(usable) == 0:
                return None
            if self.mode == 'velocity':
                # Velocity mode needs a velocity at every sample: cut at the first uncovered one.
                start = int(usable[0])
                stop = start + int(np.argmin(np.append(covered[start:], False)))
            else:
                start, stop = int(usable[0]), len(stamps)
            stamps, samples = stamps[start:stop], samples[start:stop]
            velocity_body = velocity_body[start:stop]
        t = (stamps - stamps[0]) * 1e-9
        dt = np.diff(t)
        rates = samples[:, 0:3]
        angles0 = self._initial_angles(stamps, samples)
        angles = angles0 + np.concatenate([np.zeros((1, 3)),
                                           np.cumsum(rates[:-1] * dt[:, None], axis=0)])
        R_world_imu = euler_to_matrix(angles[:, 0], angles[:, 1], angles[:, 2])
        anchored = anchored and self._anchor[0] == stamps[0]
        p0 = self._anchor[2] if anchored else np.zeros(3)
        if self.mode == 'paper':
            accel = np.einsum('nij,nj->ni', R_world_imu, samples[:, 3:6])
            accel[:, 2] -= GRAVITY_M_S2
            if anchored:
                v0 = self._anchor[3]
            elif from_measured:
                v0 = R_world_imu[0] @ velocity_body[0]
            else:
                v0 = np.zeros(3)
            dv = accel[:-1] * dt[:, None]
            velocity = v0 + np.concatenate([np.zeros((1, 3)), np.cumsum(dv, axis=0)])
            dp = velocity[:-1] * dt[:, None] + 0.5 * accel[:-1] * dt[:, None] ** 2
        else:
            accel = np.zeros_like(rates)
            velocity = np.einsum('nij,nj->ni', R_world_imu, velocity_body)
            dp = 0.5 * (velocity[:-1] + velocity[1:]) * dt[:, None]
        position = p0 + np.concatenate([np.zeros((1, 3)), np.cumsum(dp, axis=0)])
        return _Segment(stamps_ns=stamps, angles=angles, rates=rates, position=position,
                        velocity=velocity, accel=accel)
