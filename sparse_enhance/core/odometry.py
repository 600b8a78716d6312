"""LiDAR odometry: the ego-velocity (and moving points) from the sweeps themselves.

The IMU gives rotation well but velocity poorly (the paper integrates the accelerometer from
a measured initial velocity). A robot without a velocity topic still has its LiDAR: each sweep
is registered against a local map of the previous sweeps with KISS-ICP's point-to-
point ICP (Vizzo et al., RA-L 2023; the C++ core of PyPI ``kiss-icp``, used through its
registration and voxel-map bindings, not its full pipeline, so that the moving points can be
found against earlier sweeps). The velocity of the IMU at each sweep stamp is
the slope of a least-squares line through the positions of the neighbouring sweeps (a short
smoothing window: one registration is a centimetre-level pose, a finite difference of two of
them is a noisy velocity), expressed in the IMU frame like a TwistStamped would be.

Moving points: after registration, a point of the sweep farther than ``moving_threshold_m``
(growing with range) from every point of an earlier sweep (a few sweeps back, seen from
nearby; both in the odometry frame) has moved (or was hidden before): it is reported per
input point so that the flow front-end can drop it from the merged sweeps. The map keeps every
point: the small robust kernel already discounts the movers, and a map without them lost
structure (a larger speed error on drive 0052).

Frames: ``T_odom_lidar`` maps LiDAR points into the odometry frame (the first sweep's LiDAR
frame); velocities are of the IMU origin, in the IMU frame at the stamp.
"""

from collections import deque
from dataclasses import dataclass, field, fields
import logging
import time
from typing import Callable

import numpy as np

from sparse_enhance.core.geometry import invert_transform, rotation_angle_deg, rotation_log
from sparse_enhance.errors import ConfigError, EgoMotionError

_LOG = logging.getLogger(__name__)

COARSE_KERNELS_M = (1.0, 0.3)
"""Kernels of the first registration of a track, before ``kernel_m`` (no prediction yet)."""


def _meta(description: str, low: float, high: float) -> dict:
    return {'description': description, 'range': (low, high)}


@dataclass(frozen=True)
class OdometryConfig:
    """Settings of :class:`LidarOdometry` (validated on construction).

    Attributes:
        voxel_size_m: Map voxel (KISS-ICP's ``voxel_size``): the map keeps points
            ``voxel_size_m / 2`` apart (KISS-ICP's default); 0.7 m costs about two thirds of
            0.5 m's time on drive 0052 for a similar speed error.
        source_voxel_m: The registration uses one point per cell of this size (KISS-ICP:
            1.5 voxel_size_m = 0.75 m; larger cells cost proportionally less, and on drive
            0052 2.0 m gave about the speed error of 0.75 m at half the time; ``bench flow``
            times the default).
        min_range_m: Points nearer to the LiDAR are dropped (the vehicle itself), m.
        max_range_m: Points farther are dropped, m.
        kernel_m: Scale of the robust (Geman-McClure) kernel; correspondences are sought
            within three times this, m. Small: the registration trusts only close matches,
            so that slowly moving traffic cannot pull it (with KISS-ICP's adaptive kernel,
            about 0.5 m here, drive 0052's speeds came out several per cent short).
        moving_threshold_m: A point farther than this (plus ``moving_range_slope`` times its
            range) from an earlier sweep's points after registration counts as
            moving, m (above the map's point spacing).
        moving_range_slope: Growth of the moving threshold with range: the beams spread
            (HDL-64: 0.4 deg between rings, 7 mm per m), m per m.
        moving_lag: Moving points are found against the points of the sweep this many
            sweeps back (or the oldest of the track): slow traffic moves too little between
            two sweeps to tell (drive 0052: 0.2 m a sweep).
        moving_max_baseline_m: ... but never one whose origin is farther than this from the
            current one (the latest is used then): a long baseline shows much that the older
            sweep could not see, which would count as moving.
        window: Sweeps in the least-squares velocity fit (centred on the sweep once the
            newer sweeps are there; until then the ``window`` newest).
        max_interval_ns: Registered sweeps further apart than this start a new track (map
            cleared); 1 s: the front-end registers every 2nd sweep, and a node that is behind
            skips more.
        max_step_m: A registration that moves the pose more than this away from the
            constant-velocity prediction is rejected (the map is rebuilt), m.
        max_speed_m_s: Velocities above this are implausible and not emitted, m/s.
        min_points: Sweeps with fewer usable points are not registered.
        min_overlap: A registration that leaves fewer than this fraction of its points
            within ``3 kernel_m`` of the previous sweep's fails (the map is rebuilt): the
            sweep does not fit where the prediction put it, a jump the local ICP cannot find
            (a replay looping back, a relocated robot). Drive 0052: 0.73-0.92 of the points
            match in the registrations of its two parts, 0.13 after a loop's jump back.
        second_pass: Register again without the moving points (off: the robust kernel
            already discounts them; on drive 0052 it did not lower the speed error, for twice
            the registration time).
        deskew: Undo the motion during the sweep before registering it (:func:`deskew`),
            with the track's constant-velocity motion: for spinning LiDARs whose driver
            does not (KITTI raw; a synthetic drive's sweeps are instantaneous).
        sweep_period_ns: Duration of one revolution (deskew), ns.
    """

    voxel_size_m: float = field(default=0.7, metadata=_meta('map voxel (m)', 0.05, 5.0))
    source_voxel_m: float = field(default=2.0, metadata=_meta(
        'registration point spacing (m)', 0.05, 10.0))
    min_range_m: float = field(default=3.0, metadata=_meta('nearest point (m)', 0.0, 50.0))
    max_range_m: float = field(default=80.0, metadata=_meta('farthest point (m)', 1.0, 500.0))
    kernel_m: float = field(default=0.1, metadata=_meta('robust kernel (m)', 0.01, 5.0))
    moving_threshold_m: float = field(default=0.3, metadata=_meta(
        'moving-point residual (m)', 0.01, 10.0))
    moving_range_slope: float = field(default=0.01, metadata=_meta(
        'moving threshold growth with range (m per m: the beams spread)', 0.0, 1.0))
    moving_lag: int = field(default=4, metadata=_meta(
        'sweeps back that moving points are compared with', 1, 20))
    moving_max_baseline_m: float = field(default=1.0, metadata=_meta(
        'farthest sweep origin moving points are compared with (m)', 0.0, 100.0))
    window: int = field(default=5, metadata=_meta('velocity fit window (sweeps)', 2, 20))
    max_interval_ns: int = field(default=1_000_000_000, metadata=_meta(
        'longest sweep interval of a track (ns)', 1, 10_000_000_000))
    max_step_m: float = field(default=1.0, metadata=_meta(
        'largest correction of the prediction (m)', 0.01, 100.0))
    max_speed_m_s: float = field(default=70.0, metadata=_meta('fastest speed (m/s)', 0.1, 1e3))
    min_points: int = field(default=200, metadata=_meta('fewest points a sweep', 3, 1e6))
    min_overlap: float = field(default=0.5, metadata=_meta(
        'fewest points of a registration near the previous sweep (fraction)', 0.0, 1.0))
    second_pass: bool = field(default=False, metadata=_meta(
        'register again without the moving points', 0, 1))
    deskew: bool = field(default=False, metadata=_meta(
        'undo the motion during the sweep before registering it', 0, 1))
    sweep_period_ns: int = field(default=100_000_000, metadata=_meta(
        'LiDAR revolution (ns)', 1_000_000, 1_000_000_000))

    def __post_init__(self) -> None:
        for f in fields(self):
            low, high = f.metadata['range']
            value = getattr(self, f.name)
            if not low <= value <= high:
                raise ConfigError(f'odometry {f.name} must be in [{low}, {high}], got {value!r}')
        if self.min_range_m >= self.max_range_m:
            raise ConfigError('odometry min_range_m must be below max_range_m')


@dataclass(frozen=True)
class OdometryStep:
    """What one registered sweep gives.

    Attributes:
        stamp_ns: The sweep's stamp.
        T_odom_lidar: (4, 4) float64 pose of the LiDAR in the odometry frame (None when the
            sweep could not be registered).
        moving: (N,) bool per input point: moved since the previous sweep (all False on the
            first sweep of a track, or when registration failed).
        velocities: ``(stamp_ns, v_imu (3,) m/s)`` estimates to (re)feed the ego-motion; a
            stamp seen before replaces its earlier estimate.
        status: ``'ok'``, ``'first'`` (a new track starts here) or why it failed.
        fit_times_ns: Per velocity estimate, the time it is the velocity of (its fit
            window's mean stamp): the estimate of a stamp near the newest sweep, where the
            window cannot be centred on it, lags by the difference (carry it forward with the
            accelerometer, :meth:`~sparse_enhance.core.imu.ImuIntegrator.carry_velocity`).
    """

    stamp_ns: int
    T_odom_lidar: 'np.ndarray | None'
    moving: np.ndarray
    velocities: list[tuple[int, np.ndarray]]
    status: str
    fit_times_ns: list[int] = field(default_factory=list)


def _kiss():
    from kiss_icp.pybind import kiss_icp_pybind
    return kiss_icp_pybind


def _voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """Return one int64 key per point's voxel (21 bits per axis, wraps far away)."""
    cells = np.floor(points / voxel).astype(np.int64) & 0x1FFFFF
    return (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]


def point_times(points: np.ndarray, period_s: float) -> np.ndarray:
    """Return each point's time relative to the sweep stamp, from its azimuth.

    The HDL-64E of KITTI spins clockwise seen from above (azimuth decreasing), starting and
    ending behind the car; the sweep stamp is when it faces forward (+x, where the camera
    looks). A point at azimuth ``a = atan2(y, x)`` was measured ``-a / (2 pi)`` revolutions
    after the stamp: left (+y) half a period early, right half a period late, behind at
    +-period / 2.

    Args:
        points: (N, 3+) float points in the LiDAR frame, m.
        period_s: Revolution time, s.

    Returns:
        (N,) float64 times in [-period_s / 2, period_s / 2], s.
    """
    xyz = np.asarray(points)
    return -np.arctan2(xyz[:, 1], xyz[:, 0]).astype(np.float64) / (2.0 * np.pi) * period_s


def deskew(points: np.ndarray, times_s: np.ndarray, rotvec_rad_s: np.ndarray,
           velocity_m_s: np.ndarray) -> np.ndarray:
    """Move each point to where the sensor frame at the stamp sees it (constant twist).

    The sensor moves with a constant twist (angular rate ``w``, linear velocity ``v``, both
    in its own frame at the stamp): a point measured at time ``tau`` in the sensor frame of
    that time is ``R(w tau) p + v tau`` in the frame of the stamp (first order in the
    translation's coupling with the rotation, which is below a millimetre over a sweep).

    Args:
        points: (N, 3) float points in the LiDAR frame of their own times, m.
        times_s: (N,) float times relative to the stamp, s (:func:`point_times`).
        rotvec_rad_s: (3,) angular rate of the LiDAR in its frame, rad/s.
        velocity_m_s: (3,) velocity of the LiDAR origin in its frame at the stamp, m/s.

    Returns:
        (N, 3) float64 points in the LiDAR frame at the stamp, m.
    """
    p = np.asarray(points, np.float64)[:, :3]
    tau = np.asarray(times_s, np.float64)[:, None]
    w = np.asarray(rotvec_rad_s, np.float64)
    rate = float(np.linalg.norm(w))
    out = p + tau * np.asarray(velocity_m_s, np.float64)
    if rate > 0.0:
        k = w / rate
        angle = tau * rate
        cos, sin = np.cos(angle), np.sin(angle)
        # Rodrigues per point: p cos a + (k x p) sin a + k (k . p)(1 - cos a).
        out += p * (cos - 1.0) + np.cross(k, p) * sin + np.outer(p @ k, k) * (1.0 - cos)
    return out


def carried_velocities(step: OdometryStep, velocity_change: Callable[[int, int], np.ndarray]
                       ) -> list[tuple[int, np.ndarray]]:
    """Return a step's velocity estimates, each carried from its fit time to its stamp.

    An estimate near the newest sweep is the velocity of its window's mean time
    (``step.fit_times_ns``), up to two sweeps earlier than its stamp: under acceleration it
    lags. ``velocity_change(a, b)`` (the accelerometer's, e.g.
    :meth:`~sparse_enhance.core.imu.ImuIntegrator.velocity_change` of a paper-mode
    integrator fed the IMU) carries it forward; where that raises
    :class:`~sparse_enhance.errors.EgoMotionError` (no IMU data there) the estimate is kept.

    Args:
        step: The :class:`OdometryStep`.
        velocity_change: ``(stamp_a_ns, stamp_b_ns) -> (3,)`` velocity change from a to b in
            the IMU frame at b, m/s.

    Returns:
        ``[(stamp_ns, v_imu (3,) m/s)]`` like ``step.velocities``.
    """
    out = []
    for (stamp, velocity), fit_time in zip(step.velocities, step.fit_times_ns):
        if fit_time != stamp:
            try:
                velocity = velocity + velocity_change(fit_time, stamp)
            except EgoMotionError:
                pass
        out.append((stamp, velocity))
    return out


def fit_velocity(stamps_ns: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Return the slope of the least-squares line through positions over time.

    Args:
        stamps_ns: (n,) int stamps, n >= 2, not all equal.
        positions: (n, 3) float64 positions, m.

    Returns:
        (3,) float64 velocity, m/s.
    """
    t = (np.asarray(stamps_ns, np.int64) - int(stamps_ns[0])) * 1e-9
    t = t - t.mean()
    p = np.asarray(positions, np.float64)
    return (t[:, None] * (p - p.mean(axis=0))).sum(axis=0) / float((t * t).sum())


class LidarOdometry:
    """Registers LiDAR sweeps one after the other; gives the IMU velocity and moving points.

    Args:
        config: The :class:`OdometryConfig`.
        T_lidar_imu: (4, 4) float64 LiDAR <- IMU extrinsics (velocities are of the IMU).

    Raises:
        ConfigError: On an invalid config.
    """

    def __init__(self, config: 'OdometryConfig | None' = None, *,
                 T_lidar_imu: 'np.ndarray | None' = None) -> None:
        self.config = config or OdometryConfig()
        self.T_lidar_imu = (np.eye(4) if T_lidar_imu is None
                            else np.asarray(T_lidar_imu, np.float64))
        self._kp = _kiss()
        self._registration = self._kp._Registration(
            max_num_iterations=100, convergence_criterion=1e-4, max_num_threads=1)
        self._map = None
        self._poses: deque = deque(maxlen=max(self.config.window + 1, 3))
        self._trees: deque = deque(maxlen=self.config.moving_lag)
        self.counters = {'registered': 0, 'failed': 0, 'tracks': 0}
        self.last_status = ''
        #: Wall and CPU (this thread's) ms of the last :meth:`register` call.
        self.last_elapsed_ms = (0.0, 0.0)

    @property
    def track_length(self) -> int:
        """Registered sweeps of the current track (0 before the first, after a reset)."""
        return len(self._poses)

    def reset(self) -> None:
        """Forget the map and the track (the next sweep starts a new one)."""
        self._map = None
        self._poses.clear()
        self._trees.clear()

    # ------------------------------------------------------------------ registration
    def _new_map(self):
        return self._kp._VoxelHashMap(voxel_size=self.config.voxel_size_m,
                                      max_distance=self.config.max_range_m,
                                      max_points_per_voxel=20)

    def _downsample(self, points: np.ndarray, voxel: float) -> np.ndarray:
        return np.asarray(self._kp._voxel_down_sample(self._kp._Vector3dVector(points), voxel))

    def _align(self, source: np.ndarray, guess: np.ndarray, sigma: 'float | None' = None
               ) -> np.ndarray:
        sigma = self.config.kernel_m if sigma is None else sigma
        return np.asarray(self._registration._align_points_to_map(
            points=self._kp._Vector3dVector(source), voxel_map=self._map, initial_guess=guess,
            max_correspondance_distance=3.0 * sigma, kernel=sigma))

    def _residuals(self, points_odom: np.ndarray, range_m: np.ndarray, origin: np.ndarray
                   ) -> np.ndarray:
        """Return the distance to an earlier sweep over the moving threshold at that range."""
        if not self._trees:
            return np.zeros(len(points_odom))
        threshold = self.config.moving_threshold_m + self.config.moving_range_slope * range_m
        # The oldest kept sweep seen from within moving_max_baseline_m of here: a longer
        # baseline shows too much that the older sweep could not see.
        tree = self._trees[-1][1]
        for older, candidate in self._trees:
            if np.linalg.norm(older - origin) <= self.config.moving_max_baseline_m:
                tree = candidate
                break
        dist, _ = tree.query(points_odom, distance_upper_bound=4.0 * threshold.max())
        return dist / threshold

    def _deskew(self, stamp_ns: int, points: np.ndarray) -> np.ndarray:
        """Deskew a sweep with the track's last motion (constant velocity, LiDAR frame)."""
        (s0, T0), (s1, T1) = self._poses[-2], self._poses[-1]
        delta = invert_transform(T0) @ T1      # LiDAR at s0 <- LiDAR at s1
        dt = max(s1 - s0, 1) * 1e-9
        # The twist of the last interval, held: in the frame at the stamp as in that at s1.
        rate = rotation_log(delta[:3, :3]) / dt
        velocity = delta[:3, :3].T @ delta[:3, 3] / dt
        return deskew(points, point_times(points, self.config.sweep_period_ns * 1e-9), rate,
                      velocity)

    def _prediction(self, stamp_ns: int) -> np.ndarray:
        if len(self._poses) < 2:
            return self._poses[-1][1].copy()
        (s0, T0), (s1, T1) = self._poses[-2], self._poses[-1]
        delta = invert_transform(T0) @ T1
        scale = (stamp_ns - s1) / max(s1 - s0, 1)
        if abs(scale - 1.0) < 0.05:
            return T1 @ delta
        # Not evenly spaced: scale the translation only (rotations here are small).
        step = delta.copy()
        step[:3, 3] *= scale
        return T1 @ step

    def register(self, stamp_ns: int, points_lidar: np.ndarray,
                 moving_rows: 'np.ndarray | None' = None) -> OdometryStep:
        """Register one sweep and return the pose, moving points and velocity estimates.

        Its wall and CPU time go to ``last_elapsed_ms``.

        Args:
            stamp_ns: Sweep stamp, int ns (sweeps must come in stamp order; an older or much
                later stamp starts a new track).
            points_lidar: (N, 3+) float points in the LiDAR frame, m (extra columns ignored).
            moving_rows: The rows of the points whose moving flags are wanted (the camera's
                frustum: the flow uses no other; the registration and the map use every
                point); None: all. Flags of the rows asked for are those of ``None``.

        Returns:
            The :class:`OdometryStep` (``moving`` False outside ``moving_rows``).
        """
        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            return self._register(stamp_ns, points_lidar, moving_rows)
        finally:
            self.last_elapsed_ms = ((time.perf_counter() - wall) * 1e3,
                                    (time.thread_time() - cpu) * 1e3)

    def _register(self, stamp_ns: int, points_lidar: np.ndarray,
                  moving_rows: 'np.ndarray | None') -> OdometryStep:
        from scipy.spatial import cKDTree
        stamp_ns = int(stamp_ns)
        xyz = np.asarray(points_lidar)[:, :3].astype(np.float64)
        n = len(xyz)
        moving = np.zeros(n, bool)
        # A non-finite point's range is inf or NaN, which both comparisons reject.
        rng = np.linalg.norm(xyz, axis=1)
        usable = (rng > self.config.min_range_m) & (rng < self.config.max_range_m)
        if int(usable.sum()) < self.config.min_points:
            return self._fail(stamp_ns, moving, f'{int(usable.sum())} usable points '
                              f'(< {self.config.min_points})')
        if self._poses and not 0 < stamp_ns - self._poses[-1][0] <= self.config.max_interval_ns:
            gap = (stamp_ns - self._poses[-1][0]) / 1e9
            _LOG.debug('sweep %d ns: %.3f s after the last one: new odometry track', stamp_ns, gap)
            self.reset()
        voxel = self.config.voxel_size_m
        points = xyz[usable]
        if self.config.deskew and len(self._poses) >= 2:
            points = self._deskew(stamp_ns, points)
        frame = self._downsample(points, 0.5 * voxel)
        source = self._downsample(frame, self.config.source_voxel_m)
        status = 'ok'
        if self._map is None:
            self._map = self._new_map()
            T = np.eye(4) if not self._poses else self._poses[-1][1]
            self.counters['tracks'] += 1
            status = 'first'
            frame_odom = frame @ T[:3, :3].T + T[:3, 3]
        else:
            guess = self._prediction(stamp_ns)
            if len(self._poses) < 2:
                # No velocity to predict from yet: coarse kernels find the motion first (a
                # fine one only sees correspondences within 3 kernel_m of the start).
                for sigma in COARSE_KERNELS_M:
                    if sigma > self.config.kernel_m:
                        guess = self._align(source, guess, sigma)
            T = self._align(source, guess)
            if not np.all(np.isfinite(T)) or \
                    np.linalg.norm(T[:3, 3] - guess[:3, 3]) > self.config.max_step_m or \
                    rotation_angle_deg(guess[:3, :3].T @ T[:3, :3]) > 10.0:
                self.reset()
                return self._fail(stamp_ns, moving, 'registration diverged from the '
                                  'constant-velocity prediction (map rebuilt)')
            overlap = self._overlap(source, T)
            if overlap < self.config.min_overlap:
                self.reset()
                return self._fail(stamp_ns, moving, f'registration matched {100 * overlap:.0f} %'
                                  ' of the points to the previous sweep (the sweep jumped; map '
                                  'rebuilt)')
            if self.config.second_pass:
                keep = self._residuals(source @ T[:3, :3].T + T[:3, 3],
                                       np.linalg.norm(source, axis=1), T[:3, 3]) < 1.0
                if not keep.all() and keep.sum() >= max(self.config.min_points // 4, 10):
                    T = self._align(source[keep], T)
            frame_odom = frame @ T[:3, :3].T + T[:3, 3]
            self._flag_moving(moving, usable, points, frame, frame_odom, T, moving_rows)
        self._map._update(self._kp._Vector3dVector(frame), T)
        # Later sweeps are compared with all of this one's points: leaving its moving points
        # out would let every false detection grow into more, sweep after sweep.
        self._trees.append((T[:3, 3].copy(), cKDTree(frame_odom)))
        self._poses.append((stamp_ns, T))
        self.counters['registered'] += 1
        self.last_status = status
        velocities, fit_times = self._velocities()
        return OdometryStep(stamp_ns, T, moving, velocities, status, fit_times)

    def _overlap(self, source: np.ndarray, T: np.ndarray) -> float:
        """Fraction of the registered points within 3 kernel_m of the previous sweep's."""
        if not self._trees or not len(source):
            return 1.0
        reach = 3.0 * self.config.kernel_m
        dist, _ = self._trees[-1][1].query(source @ T[:3, :3].T + T[:3, 3],
                                           distance_upper_bound=reach)
        return float(np.mean(dist < reach))

    def _flag_moving(self, moving: np.ndarray, usable: np.ndarray, points: np.ndarray,
                     frame: np.ndarray, frame_odom: np.ndarray, T: np.ndarray,
                     moving_rows: 'np.ndarray | None') -> None:
        """Set ``moving`` of the input points in a cell of a frame point that moved.

        A frame point (one per ``voxel_size_m / 2`` cell) has moved when it is farther than
        the threshold from an earlier sweep; every usable input point of its cell is flagged.
        With ``moving_rows`` only the cells holding those rows' points are looked at: the
        same flags there, for a fraction of the queries.
        """
        cell = 0.5 * self.config.voxel_size_m
        rows = np.flatnonzero(usable)
        raw = points
        if moving_rows is not None:
            wanted = np.asarray(moving_rows, np.int64)
            wanted = wanted[(wanted >= 0) & (wanted < len(usable))]
            if len(wanted) > 1 and not bool(np.all(wanted[1:] > wanted[:-1])):
                wanted = np.unique(wanted)  # (the sweep buffer's rows come sorted)
            wanted = wanted[usable[wanted]]
            raw = points[np.searchsorted(rows, wanted)]
            rows = wanted
        if not len(rows):
            return
        raw_keys = _voxel_keys(raw, cell)
        frame_keys = _voxel_keys(frame, cell)
        tested = slice(None) if moving_rows is None else np.isin(frame_keys, raw_keys)
        residual = self._residuals(frame_odom[tested], np.linalg.norm(frame[tested], axis=1),
                                   T[:3, 3])
        moving_keys = frame_keys[tested][residual >= 1.0]
        if len(moving_keys):
            moving[rows] = np.isin(raw_keys, moving_keys)

    def _fail(self, stamp_ns: int, moving: np.ndarray, reason: str) -> OdometryStep:
        self.counters['failed'] += 1
        self.last_status = reason
        return OdometryStep(stamp_ns, None, moving, [], reason)

    # ------------------------------------------------------------------ velocity
    def _velocities(self) -> tuple[list[tuple[int, np.ndarray]], list[int]]:
        """Velocity estimates at the newest sweeps, each from the most centred window there is.

        The slope of a least-squares line is the velocity at the window's mean time (exact
        under a constant acceleration): sweep j takes the window ``[j - h, j + h]``
        (``h = window // 2``); near the newest sweep, where the sweeps after j are missing, it
        takes the ``window`` newest ones (biased by the acceleration times the offset of their
        centre; replaced as later sweeps arrive, once j is ``h`` sweeps back).

        Returns:
            ``([(stamp_ns, v_imu (3,))], [fit time ns])``: the estimates, and per estimate the
            mean stamp of its window (the time the slope is the velocity of).
        """
        poses = list(self._poses)
        n = len(poses)
        if n < 2:
            return [], []
        stamps = np.array([s for s, _ in poses], np.int64)
        T_odom_imu = [T @ self.T_lidar_imu for _, T in poses]
        positions = np.stack([T[:3, 3] for T in T_odom_imu])
        half = self.config.window // 2
        out, fit_times = [], []
        for j in range(max(0, n - 1 - half), n):
            hi = min(n, j + half + 1)
            lo = max(0, min(j - half, hi - self.config.window))
            velocity_odom = fit_velocity(stamps[lo:hi], positions[lo:hi])
            centre = int(stamps[lo] + np.round(np.mean(stamps[lo:hi] - stamps[lo])))
            velocity_imu = T_odom_imu[j][:3, :3].T @ velocity_odom
            if float(np.linalg.norm(velocity_imu)) > self.config.max_speed_m_s:
                _LOG.debug('odometry velocity %.1f m/s at %d ns is implausible; dropped',
                           float(np.linalg.norm(velocity_imu)), stamps[j])
                continue
            out.append((int(stamps[j]), velocity_imu))
            fit_times.append(centre)
        return out, fit_times
