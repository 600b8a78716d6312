"""The depth-driven flow front-end: ego-motion, registered sweeps, Eq. 1 flow, blocked warp.

:class:`FlowFrontEnd` composes :mod:`~sparse_enhance.core.imu`,
:mod:`~sparse_enhance.core.sweeps`, :mod:`~sparse_enhance.core.projection`,
:mod:`~sparse_enhance.core.flow` and :mod:`~sparse_enhance.core.warp`. Feed it IMU samples,
velocities or poses, and LiDAR sweeps as they arrive; ask it for the flows (and warped
frames) of frame t towards its temporal frames:

* ``centered`` mode: t-1 and t+1 (the paper; one frame of latency);
* ``causal`` mode: t-1 and t-2 (only the past).

Everything is configured by one :class:`FrontEndConfig`; the ROS node generates its
parameters from its fields (``metadata``: description, and range or choices).
"""

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
import logging
import time
from typing import Any, Callable, Collection, Sequence

import cv2
import numpy as np

from sparse_enhance.config import (BLOCK_RANGE, BLOCK_SPREADS, check_field, check_fields,
                                   DEFAULT_BLOCK_SIZE, field_meta, MODE_OFFSETS, MODES,
                                   SWEEPS_RANGE, VELOCITY_SOURCES)
from sparse_enhance.core.flow import (flow_confidence, gray_float, photometric_confidence,
                                      point_flow, sweep_confidence)
from sparse_enhance.core.geometry import invert_transform
from sparse_enhance.core.imu import (EGOMOTION_MODES, ImuIntegrator, INITIAL_VELOCITIES,
                                     VELOCITY_MODELS)
from sparse_enhance.core.odometry import (carried_velocities, LidarOdometry, OdometryConfig,
                                          OdometryStep)
from sparse_enhance.core.odometry_process import OdometryProcess, OdometryProcessError
from sparse_enhance.core.projection import project_rows, ProjectedPoints
from sparse_enhance.core.refine import (prepare_image, refine_egomotion, REFINE_MODES,
                                        RefineFit, RefineImage, select_points)
from sparse_enhance.core.sweeps import MergedSweeps, SweepBuffer
from sparse_enhance.core.warp import (BlockWinners, inverse_depths, warp_frame,
                                      winners_from_pixels)
from sparse_enhance.errors import EgoMotionError

_LOG = logging.getLogger(__name__)

FRONTEND_MODES = MODES
ROTATION_SOURCES = ('gyro', 'lidar')
CONFIDENCE_CUES = ('none', 'sweeps', 'photometric', 'both')


@dataclass(frozen=True)
class FrontEndConfig:
    """Every setting of the flow front-end (validated on construction).

    Attributes:
        num_sweeps: Sweeps merged per frame (paper: 5; 1 = "Ours-S").
        block_size: Blocked-warping block b, odd 1..15 (paper: 3 for SR, 7 for deblur and
            denoise).
        mode: ``'centered'`` (t-1, t+1) or ``'causal'`` (t-1, t-2).
        egomotion: ``'paper'``, ``'velocity'`` or ``'pose'`` (see core/imu.py).
        initial_velocity: Paper mode's initial velocity: ``'latest'`` (each frame pair from
            the latest velocity before it), ``'measured'`` (the first of the stream: the
            paper) or ``'zero'``.
        velocity_model: ``'measured'`` or ``'nonholonomic'`` (velocities reduced to the forward
            speed; real KITTI); see :class:`~sparse_enhance.core.imu.ImuIntegrator`.
        velocity_source: Where the velocities come from: ``'topic'`` (only
            :meth:`FlowFrontEnd.add_velocity`: a TwistStamped or Odometry), ``'lidar'``
            (only LiDAR odometry, :mod:`~sparse_enhance.core.odometry`; given velocities are
            ignored) or ``'auto'`` (LiDAR odometry until a given velocity arrives, then
            that; the odometry then stops).
        drop_moving: Leave the points LiDAR odometry finds moving out of the merged sweeps
            (their static-world flow is wrong), wherever the odometry runs.
        odometry_stride: LiDAR odometry registers every n-th sweep once its track has three
            (the velocity fit spans the registered ones; the sweeps between carry no
            moving-point flags). Default 1: every 2nd cost the synthetic drive (11.6 m/s)
            0.96 px of end-point error against 0.28 px (``flow-eval``); the node instead skips
            a registration when it is behind (``add_sweep(register=False)``), though never
            while the last sweep sent to the odometry is more than ``max_imu_gap_ns / 2``
            older (under load the registrations thin out; the LiDAR velocity never freezes).
        odometry_process: Register the sweeps in a child process
            (:class:`~sparse_enhance.core.odometry_process.OdometryProcess`: KISS-ICP keeps
            the interpreter lock while it registers), waited for on a thread, beside the
            frames' work, instead of inside :meth:`FlowFrontEnd.add_sweep`. A frame then takes the
            registrations of the sweeps up to the stamp its ego-motion starts from (paper
            mode with the latest velocity: frame t's own stamp centered, t-1 causal; every
            sweep it uses otherwise; all there are while the LiDAR velocities end more than
            ``max_imu_gap_ns`` before that stamp, as at the start of a stream), waiting for them
            if need be; the later sweeps' moving
            points and velocity refits reach the frames after it (a sweep is merged before its
            moving points are known). A registration still queued when the next sweep
            comes is dropped (counted as skipped): the thread never falls behind for good.
            Off: each sweep is registered on arrival, before any later frame (offline tools).
        velocity_carry: Carry the LiDAR odometry's velocities of the newest sweeps (the
            slope of a window that cannot be centred on them yet: the velocity up to two
            sweeps earlier) to their stamps with the accelerometer
            (:func:`~sparse_enhance.core.odometry.carried_velocities`). Off by default: it
            helps where the IMU runs at 100 Hz (synthetic drive seed 1003: online ego-motion
            error 2.3 % -> 0.5 % of distance) and on drive 0052's second part (kitti_raw_more),
            but not on its first (kitti_raw_sample, a 10 Hz IMU); ``flow-eval`` rows
            ``... carry`` (docs/results.md).
        rotation_source: The rotation of the ego-motion: ``'gyro'`` (the IMU's, or the
            poses' in pose mode) or ``'lidar'``: the LiDAR odometry's registered attitudes at
            the sweep stamps (registering every sweep whatever the velocity source), the gyro
            only from the nearest sweep to a stamp between them. On drive 0052, whose IMU
            runs at 10 Hz, the depth flow then agrees better with a photometric reference
            flow (``flow-eval``, ``d ref``); a stamp without a registered sweep of the track
            keeps the gyro's rotation.
        refine: Refine each frame pair's ego-motion photometrically before the warp
            (:mod:`~sparse_enhance.core.refine`): ``'none'``, ``'rotation'`` (a small
            rotation of camera k: the offset a coarse gyro leaves) or ``'rotation_scale'``
            (and the scale of the translation). Needs the images; a fit that does not lower
            the photometric cost (or exceeds its limits) keeps the given ego-motion.
        refine_points: Most textured merged points the refinement fits on.
        max_imu_gap_ns: Longest IMU/velocity/pose spacing accepted, ns.
        max_extrapolation_ns: How far a stamp may lie outside the IMU data, ns.
        confidence: Cues of the confidence map: ``'none'``, ``'sweeps'``, ``'photometric'``
            or ``'both'``.
        frustum_margin: Culling margin on arrival, as a fraction of the image width.
        min_depth_m: Points nearer than this to the camera are dropped, m.
        confidence_cell: Grid cell of the sweep-agreement cue, pixels.
        confidence_rel_tol: Relative depth tolerance of the sweep-agreement cue.
        confidence_abs_tol_m: Absolute depth tolerance of the sweep-agreement cue, m.
        photometric_scale: Averaging size of the photometric cue, pixels.
        photometric_sigma: Grey-level tolerance of the photometric cue (fraction of 255).
        sparse_depth: Also return the nearest-point depth image (b = 1) of frame t.
        dense_flow: Also return each temporal frame's dense (H, W, 2) flow
            (``FlowResult.flow``; off: None, where only the warps are read, as the Enhancer's
            networks read them: the warp samples its map without it).
        threads: Worker threads that gather and warp the temporal frames concurrently
            (1: in the calling thread; 2 measured no faster on the loaded 2-core machine).
    """

    num_sweeps: int = field(default=5, metadata=field_meta(
        'sweeps merged per frame', int_range=SWEEPS_RANGE))
    block_size: int = field(default=DEFAULT_BLOCK_SIZE['sr'], metadata=field_meta(
        'blocked-warping block size (odd)', int_range=BLOCK_RANGE))
    block_spread: str = field(default='depth', metadata=field_meta(
        "what a point's block copies: depth (each pixel its own Eq. 1) or flow (the paper's)",
        choices=BLOCK_SPREADS))
    mode: str = field(default='centered', metadata=field_meta(
        'temporal frames: centered (t-1, t+1), causal (t-1, t-2) or centered5 (t-1, t+1, t-2, '
        't+2)', choices=FRONTEND_MODES))
    egomotion: str = field(default='paper', metadata=field_meta(
        'ego-motion source', choices=EGOMOTION_MODES))
    initial_velocity: str = field(default='latest', metadata=field_meta(
        'paper mode initial velocity', choices=INITIAL_VELOCITIES))
    velocity_model: str = field(default='measured', metadata=field_meta(
        'velocity measurements: measured (as given) or nonholonomic (forward speed only; '
        'real KITTI)', choices=VELOCITY_MODELS))
    velocity_source: str = field(default='auto', metadata=field_meta(
        'velocities: auto (LiDAR odometry until a velocity topic speaks), topic or lidar',
        choices=VELOCITY_SOURCES))
    drop_moving: bool = field(default=True, metadata=field_meta(
        'leave moving points (LiDAR odometry) out of the merged sweeps'))
    odometry_stride: int = field(default=1, metadata=field_meta(
        'LiDAR odometry registers every n-th sweep', int_range=(1, 10, 1)))
    odometry_process: bool = field(default=False, metadata=field_meta(
        'register LiDAR sweeps in a process of their own (frames take the registrations up '
        'to the stamp their ego-motion starts from)'))
    velocity_carry: bool = field(default=False, metadata=field_meta(
        'carry LiDAR velocities of the newest sweeps to their stamps with the accelerometer'))
    rotation_source: str = field(default='gyro', metadata=field_meta(
        'rotation of the ego-motion: gyro or lidar (registered sweep attitudes)',
        choices=ROTATION_SOURCES))
    refine: str = field(default='none', metadata=field_meta(
        'photometric refinement of the ego-motion per frame pair', choices=REFINE_MODES))
    refine_points: int = field(default=1500, metadata=field_meta(
        'points of the photometric refinement', int_range=(100, 20000, 1)))
    max_imu_gap_ns: int = field(default=250_000_000, metadata=field_meta(
        'longest accepted IMU gap (ns)', int_range=(1, 10_000_000_000, 1)))
    max_extrapolation_ns: int = field(default=60_000_000, metadata=field_meta(
        'longest accepted extrapolation beyond the IMU data (ns)',
        int_range=(0, 1_000_000_000, 1)))
    confidence: str = field(default='both', metadata=field_meta(
        'confidence cues', choices=CONFIDENCE_CUES))
    frustum_margin: float = field(default=0.1, metadata=field_meta(
        'culling margin as a fraction of the image width', float_range=(0.0, 1.0)))
    min_depth_m: float = field(default=0.5, metadata=field_meta(
        'nearest accepted point depth (m)', float_range=(0.01, 10.0)))
    confidence_cell: int = field(default=8, metadata=field_meta(
        'sweep-agreement cell (px)', int_range=(1, 64, 1)))
    confidence_rel_tol: float = field(default=0.05, metadata=field_meta(
        'sweep-agreement relative depth tolerance', float_range=(0.0, 1.0)))
    confidence_abs_tol_m: float = field(default=0.2, metadata=field_meta(
        'sweep-agreement absolute depth tolerance (m)', float_range=(0.0, 10.0)))
    photometric_scale: int = field(default=4, metadata=field_meta(
        'photometric averaging size (px)', int_range=(1, 32, 1)))
    photometric_sigma: float = field(default=0.08, metadata=field_meta(
        'photometric grey tolerance (fraction of 255)', float_range=(0.001, 1.0)))
    sparse_depth: bool = field(default=True, metadata=field_meta(
        'also return the nearest-point depth image'))
    dense_flow: bool = field(default=True, metadata=field_meta(
        'also return the dense flow of each temporal frame'))
    threads: int = field(default=1, metadata=field_meta(
        'threads for the temporal frames (1: none)', int_range=(1, 8, 1)))

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def neighbour_offsets(self) -> tuple[int, ...]:
        """Frame offsets of the temporal frames, in slot order (config.MODE_OFFSETS)."""
        return MODE_OFFSETS[self.mode]


@dataclass(frozen=True)
class FlowResult:
    """The flow of frame t towards one temporal frame k (all on frame t's pixel grid).

    Attributes:
        stamp_ns: Stamp of frame k.
        flow: (H, W, 2) float32 (dx, dy): pixel p of frame t is seen at p + flow in frame k;
            0 where invalid. None where ``FrontEndConfig.dense_flow`` is off.
        valid: (H, W) bool: a point's block covers the pixel and its flow lands in frame k.
        confidence: (H, W) float32 in [0, 1], 0 where invalid (1 on valid pixels without
            cues).
        depth: (H, W) float32 depth in frame t of the point the flow comes from, m (0 where
            no point's block covers the pixel).
        T_camk_camt: (4, 4) float64 ego-motion used.
        warped: (H, W, C) frame k warped onto frame t (bilinear) where ``valid``; elsewhere
            frame k unwarped (the flow there is 0), so mask it with ``valid``. None when no
            image was given.
        sample_map: (H, W, 2) float32 sampling map of that warp, ``p + flow`` (``p`` where
            invalid), for the frames :meth:`FlowFrontEnd.process` was asked for it
            (``sample_maps``); else None. The caller's own array (a new one each call).

    ``warped`` may be a strided view (of an RGBA warp); ``np.ascontiguousarray`` it where a
    contiguous array is needed.
    """

    stamp_ns: int
    flow: 'np.ndarray | None'
    valid: np.ndarray
    confidence: np.ndarray
    depth: np.ndarray
    T_camk_camt: np.ndarray
    warped: 'np.ndarray | None' = None
    sample_map: 'np.ndarray | None' = None


@dataclass(frozen=True)
class FrameFlows:
    """Everything the front-end gives for one frame t.

    Attributes:
        stamp_ns: Stamp of frame t.
        results: One :class:`FlowResult` per temporal frame, in the order asked.
        sparse_depth: (H, W) float32 nearest merged-point depth per pixel (b = 1), m, 0 where
            empty; None if disabled.
        num_points: Merged points inside the image.
        sweeps_used: Stamps of the merged sweeps.
    """

    stamp_ns: int
    results: list[FlowResult]
    sparse_depth: 'np.ndarray | None'
    num_points: int
    sweeps_used: tuple[int, ...]


@dataclass
class _Projected:
    """Frame t's merged points in the image, their blocks and their flows to each frame k.

    The tables hold one row per point and an empty last row (the pixels no block covers);
    ``flows``, ``valids``, ``depth``, ``plains`` (the cue-free confidence, or None) and
    ``maps`` (the sampling maps asked for, or None) are the per-pixel outputs, one per k,
    that the gather writes.
    """

    points: ProjectedPoints
    winners: BlockWinners
    single: 'BlockWinners | None'
    flow_tables: np.ndarray
    valid_tables: np.ndarray
    depth_table: np.ndarray
    depth: np.ndarray
    flows: list['np.ndarray | None']
    valids: list[np.ndarray]
    plains: list['np.ndarray | None']
    maps: list['np.ndarray | None']

    @property
    def count(self) -> int:
        """Merged points inside the image."""
        return self.points.rows.shape[1]


class FlowFrontEnd:
    """Depth-driven flow of frame t towards its temporal frames (the paper's front-end).

    Args:
        config: The :class:`FrontEndConfig`.
        K: (3, 3) float64 intrinsics of the images the flow is for (scale it for LR input).
        size: (width, height) of those images.
        T_cam_lidar: (4, 4) float64 camera <- LiDAR.
        T_cam_imu: (4, 4) float64 camera <- IMU (the frame of IMU samples and velocities).

    Raises:
        ConfigError: On an invalid configuration.
    """

    def __init__(self, config: FrontEndConfig, K: np.ndarray, size: tuple[int, int],
                 T_cam_lidar: np.ndarray, T_cam_imu: np.ndarray) -> None:
        self.config = config
        self.K = np.asarray(K, np.float64)
        self.size = (int(size[0]), int(size[1]))
        self.T_cam_lidar = np.asarray(T_cam_lidar, np.float64)
        self.integrator = ImuIntegrator(
            config.egomotion, T_cam_imu=T_cam_imu, max_gap_ns=config.max_imu_gap_ns,
            max_extrapolation_ns=config.max_extrapolation_ns,
            initial_velocity=config.initial_velocity, velocity_model=config.velocity_model)
        # The buffer keeps the sweeps of the temporal frames too (centered: one ahead).
        self.sweeps = SweepBuffer(self._buffer_capacity(config.num_sweeps), self.K, self.size,
                                  self.T_cam_lidar,
                                  margin_px=config.frustum_margin * self.size[0],
                                  min_depth_m=config.min_depth_m)
        self._num_sweeps = config.num_sweeps
        self._block = config.block_size
        self._sources: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._refine_images: dict[int, tuple[np.ndarray, RefineImage]] = {}
        #: The photometric refinement's fits of the last process() call (one per temporal
        #: frame; empty when refine is 'none' or there were no images).
        self.last_refinements: list[RefineFit] = []
        self._refine_counts = {'fits': 0, 'accepted': 0}
        self._refine_deg: deque[float] = deque(maxlen=50)   # accepted corrections
        self._pool = (ThreadPoolExecutor(config.threads, thread_name_prefix='flow')
                      if config.threads > 1 else None)
        self.odometry: 'LidarOdometry | None' = None
        if (config.velocity_source != 'topic' and config.egomotion != 'pose') or \
                config.rotation_source == 'lidar':
            T_lidar_imu = invert_transform(self.T_cam_lidar) @ np.asarray(T_cam_imu, np.float64)
            if config.odometry_process:
                try:
                    self.odometry = OdometryProcess(OdometryConfig(), T_lidar_imu=T_lidar_imu)
                except OdometryProcessError as exc:
                    _LOG.warning('%s: LiDAR odometry in this process (on a thread) instead',
                                 exc)
            if self.odometry is None:
                self.odometry = LidarOdometry(OdometryConfig(), T_lidar_imu=T_lidar_imu)
        # The accelerometer's velocity changes (velocity_carry): its own paper-mode
        # integration of the IMU, a few seconds of it.
        self._carrier = (ImuIntegrator('paper', initial_velocity='zero',
                                       max_gap_ns=config.max_imu_gap_ns,
                                       max_extrapolation_ns=config.max_extrapolation_ns,
                                       history_ns=3_000_000_000)
                         if self.odometry is not None and config.velocity_carry else None)
        # The velocity source in use: 'lidar' until a given velocity arrives in auto mode.
        self.velocity_in_use = ('topic' if self.odometry is None
                                or (config.velocity_source == 'topic'
                                    or config.egomotion == 'pose') else 'lidar')
        # rotation_source 'lidar': registered LiDAR poses by sweep stamp, with their track.
        self._lidar_poses: dict[int, tuple[int, np.ndarray]] = {}
        self.T_lidar_imu = invert_transform(self.T_cam_lidar) @ np.asarray(T_cam_imu, np.float64)
        self.gyro_rotations = 0    # lidar rotation_source: stamps that fell back to the gyro
        self.ignored_velocities = 0
        self._sweeps_seen = 0
        self._sweeps_unregistered = 0
        self._last_registered_ns: 'int | None' = None
        # The newest velocity a registration gave (not one held to a later sweep), and how
        # old it was at each of the last frames: the LiDAR velocity's staleness.
        self._registered_velocity_ns: 'int | None' = None
        self._velocity_ages_ms: deque = deque(maxlen=100)
        #: At the last processed frame, ms (None: the velocity does not come from LiDAR).
        self.velocity_age_ms: 'float | None' = None
        self._last_lidar_velocity: 'tuple[int, np.ndarray] | None' = None
        # odometry_process: the registrations in flight, (stamp, future or None), in order.
        self._odometry_pool = (ThreadPoolExecutor(1, thread_name_prefix='odometry')
                               if self.odometry is not None and config.odometry_process else None)
        self._odometry_pending: deque[tuple[int, 'Future | None']] = deque()
        self._odometry_ms: deque[tuple[float, float]] = deque(maxlen=50)  # wall, CPU
        #: Wall ms of the stages of the last process() call: odometry_wait (for the
        #: registrations it takes, odometry_process), egomotion, sweeps,
        #: projection_flow (projection, z-buffer and blocked fill, Eq. 1), remap (the
        #: per-pixel flows, depth and sampling maps, and the backward warps), confidence,
        #: refine (the photometric refinement, where configured).
        self.last_timings_ms: dict[str, float] = {}

    def _buffer_capacity(self, num_sweeps: int) -> int:
        return num_sweeps + (1 if self.config.mode == 'centered' else 0)

    # ------------------------------------------------------------------ inputs
    def add_imu(self, stamp_ns: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray,
                orientation_xyzw: 'np.ndarray | None' = None) -> None:
        """Add an IMU sample (IMU frame); see :meth:`ImuIntegrator.add_imu`."""
        self.integrator.add_imu(stamp_ns, gyro_rad_s, accel_m_s2, orientation_xyzw)
        if self._carrier is not None and self.velocity_in_use == 'lidar':
            self._carrier.add_imu(stamp_ns, gyro_rad_s, accel_m_s2, orientation_xyzw)

    def add_velocity(self, stamp_ns: int, linear_m_s: np.ndarray) -> None:
        """Add a given velocity (IMU frame, m/s); see :meth:`ImuIntegrator.add_velocity`.

        Under ``velocity_source='lidar'`` it is ignored (counted); under ``'auto'`` the first
        one replaces the LiDAR odometry's velocities for good.
        """
        if self.config.velocity_source == 'lidar':
            self.ignored_velocities += 1
            return
        if self.velocity_in_use == 'lidar':
            self.integrator.clear_velocities()
            self.velocity_in_use = 'topic'
            if isinstance(self.odometry, OdometryProcess) and \
                    self.config.rotation_source != 'lidar' and self._odometry_pool is not None:
                # The odometry stops here: its process ends once the registrations in
                # flight are done (its memory back; the counters stay readable).
                self._odometry_pool.submit(self.odometry.close)
        self.integrator.add_velocity(stamp_ns, linear_m_s)

    def add_pose(self, stamp_ns: int, T_world_imu: np.ndarray) -> None:
        """Add a pose of the IMU (pose mode); see :meth:`ImuIntegrator.add_pose`."""
        self.integrator.add_pose(stamp_ns, T_world_imu)

    def add_sweep(self, stamp_ns: int, points_lidar: np.ndarray, *,
                  register: bool = True) -> int:
        """Add a LiDAR sweep (N x 3+ float, LiDAR frame); returns the points kept.

        With LiDAR odometry the sweep is registered first (every ``odometry_stride``-th, and
        only if ``register`` or the last sweep sent to the odometry is more than
        ``max_imu_gap_ns / 2`` older): its velocities feed the ego-motion (while LiDAR is
        the velocity source) and its moving points are left out of the merged sweeps
        (``drop_moving``).
        """
        self._sweeps_seen += 1
        lidar = self.odometry is not None and self.velocity_in_use == 'lidar'
        rotation = self.config.rotation_source == 'lidar'
        # A caller that is behind skips registrations (register=False), but never so many
        # that the LiDAR velocity goes stale: once the last sweep sent to the odometry is
        # half the longest velocity gap old, this one is registered all the same.
        overdue = self._last_registered_ns is None or not (
            0 <= stamp_ns - self._last_registered_ns <= self.config.max_imu_gap_ns // 2)
        registers = (lidar or rotation) and (register or overdue) and (
            rotation or self.odometry.track_length + len(self._odometry_pending) < 3
            or self._sweeps_seen % self.config.odometry_stride == 0)
        if registers:
            self._last_registered_ns = int(stamp_ns)
        # Stored first: the odometry flags moving points only where the buffer keeps any
        # (the frustum), and they leave the stored copy once known.
        kept = self.sweeps.add(stamp_ns, points_lidar)
        rows = self.sweeps.source_rows(stamp_ns) if registers else None
        if self._odometry_pool is None:
            step = (self.odometry.register(stamp_ns, points_lidar, moving_rows=rows)
                    if registers else None)
            moving = self._apply_registration(
                int(stamp_ns), step, None if step is None else self.odometry.last_elapsed_ms)
            if moving is not None:
                kept -= self.sweeps.drop_points(stamp_ns, moving)
            return kept
        if lidar or rotation:
            future = None
            if registers:
                if self._odometry_pending and self._odometry_pending[-1][1] is not None:
                    # Not started yet (the thread is behind): this newer sweep replaces it.
                    self._odometry_pending[-1][1].cancel()
                future = self._odometry_pool.submit(self._register_job, int(stamp_ns),
                                                    points_lidar, rows)
            self._odometry_pending.append((int(stamp_ns), future))
        return kept

    def _register_job(self, stamp_ns: int, points_lidar: np.ndarray,
                      rows: 'np.ndarray | None') -> tuple[OdometryStep, tuple[float, float]]:
        """Register one sweep (the odometry thread's job); return it and its wall, CPU ms.

        Raises:
            OdometryProcessError: The odometry's process failed (this sweep is not
                registered; the next ones are, in this process).
        """
        odometry = self.odometry
        try:
            step = odometry.register(stamp_ns, points_lidar, moving_rows=rows)
        except OdometryProcessError as exc:
            self._odometry_failover(odometry, exc)
            raise
        return step, tuple(odometry.last_elapsed_ms)

    def _apply_registration(self, stamp_ns: int, step: 'OdometryStep | None',
                            elapsed: 'tuple[float, float] | None') -> 'np.ndarray | None':
        """Feed one sweep's registration (None: not registered; its wall, CPU ms) onward.

        Returns:
            The sweep's moving points to leave out (``drop_moving``), or None.
        """
        lidar = self.odometry is not None and self.velocity_in_use == 'lidar'
        if step is None:
            if lidar:
                self._sweeps_unregistered += 1
                if self._last_lidar_velocity is not None and \
                        stamp_ns > self._last_lidar_velocity[0]:
                    # A sweep between registrations: hold the latest velocity to its stamp,
                    # so velocity mode covers it (the next registrations' fits bracket it).
                    self.integrator.add_velocity(stamp_ns, self._last_lidar_velocity[1])
            return None
        self._odometry_ms.append(tuple(elapsed))
        if lidar:
            velocities = (step.velocities if self._carrier is None
                          else carried_velocities(step, self._carrier.velocity_change))
            for stamp, velocity in velocities:
                self.integrator.add_velocity(stamp, velocity)
                self._last_lidar_velocity = (stamp, velocity)
                if self._registered_velocity_ns is None or stamp > self._registered_velocity_ns:
                    self._registered_velocity_ns = int(stamp)
        if self.config.rotation_source == 'lidar' and step.T_odom_lidar is not None:
            self._lidar_poses[stamp_ns] = (self.odometry.counters['tracks'], step.T_odom_lidar)
            while len(self._lidar_poses) > 64:
                del self._lidar_poses[min(self._lidar_poses)]
        if self.config.drop_moving and step.moving.any():
            return step.moving
        return None

    def settle(self, until_ns: 'int | None' = None) -> int:
        """Take the registrations of the sweeps up to a stamp (odometry_process), waiting.

        Without ``odometry_process`` there is nothing to take (each sweep was registered on
        arrival). :meth:`process` calls it.

        Args:
            until_ns: The newest sweep stamp to take; None: every sweep added so far.

        Returns:
            The registrations taken (registered or not).
        """
        taken = 0
        while self._odometry_pending and (until_ns is None
                                          or self._odometry_pending[0][0] <= until_ns):
            stamp, future = self._odometry_pending.popleft()
            step, elapsed = None, None
            try:
                if future is not None and not future.cancelled():
                    step, elapsed = future.result()
            except OdometryProcessError:
                pass  # counted and warned by _odometry_failover
            moving = self._apply_registration(stamp, step, elapsed)
            if moving is not None:
                self.sweeps.drop_points(stamp, moving)
            taken += 1
        return taken

    def wait_for_odometry(self, timeout_s: 'float | None' = None) -> None:
        """Wait until the registrations handed to the odometry thread are done.

        They are not taken (:meth:`settle` takes them, :meth:`process` calls it): for callers
        that feed sweeps faster than real time (offline evaluation), so that no registration
        is dropped for a newer sweep. Without ``odometry_process`` there is nothing to wait
        for.
        """
        wait([f for _, f in self._odometry_pending if f is not None], timeout=timeout_s)

    def _odometry_failover(self, failed: 'OdometryProcess', exc: Exception) -> None:
        """Register in this process from here (a new track): the odometry's process failed.

        Called on the odometry thread; the worker sees the new odometry at once.
        """
        if self.odometry is not failed:
            return
        _LOG.warning('%s: LiDAR odometry in this process (on a thread) from here, a new '
                     'track', exc)
        odometry = self._in_process(failed)
        odometry.counters['failed'] += 1
        odometry.last_status = f'odometry process failed: {exc}'
        self.odometry = odometry

    def _in_process(self, remote: 'OdometryProcess') -> LidarOdometry:
        """Return a new in-process odometry (a new track) that carries on remote's counts."""
        odometry = LidarOdometry(remote.config, T_lidar_imu=self.T_lidar_imu)
        odometry.counters.update(remote.counters)
        return odometry

    def _settle_stamp(self, stamp_t_ns: int, neighbour_stamps: Sequence[int]) -> int:
        """Return the newest sweep whose registration frame t's ego-motion may need.

        Paper mode with the latest velocity integrates each pair of stamps from the latest
        velocity at or before the earlier of the two, and with the gyro's rotation that is
        all it takes from the registrations: the latest of those earlier stamps, over frame
        t's temporal frames and the stored sweeps. Otherwise every stamp involved.
        """
        stamps = list(neighbour_stamps) + [s for s in self.sweeps.stamps_ns if s != stamp_t_ns]
        cfg = self.config
        if cfg.egomotion == 'paper' and cfg.initial_velocity == 'latest' and \
                cfg.rotation_source == 'gyro':
            return max([min(stamp_t_ns, int(s)) for s in stamps], default=stamp_t_ns)
        return max([stamp_t_ns] + [int(s) for s in stamps])

    def close(self) -> None:
        """Stop the odometry thread and process (idempotent; queued registrations dropped).

        The front-end registers each sweep on arrival, in this process, from then on.
        """
        pool, self._odometry_pool = self._odometry_pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        while self._odometry_pending:
            stamp, future = self._odometry_pending.popleft()
            if future is not None and not future.cancelled():
                try:
                    future.result()
                except Exception:  # noqa: B902 - closing: the result is not used
                    pass
        if isinstance(self.odometry, OdometryProcess):
            self.odometry.close()
            self.odometry = self._in_process(self.odometry)

    def velocity_status(self) -> dict:
        """Return where the ego-motion's velocity comes from, for diagnostics.

        Returns:
            ``{'velocity_source': 'lidar' | 'topic', 'velocities': n held,
            'odometry': last registration status ('' without odometry),
            'odometry_failed': failed registrations, 'odometry_registered': sweeps
            registered, 'odometry_skipped': sweeps the odometry did not register while it
            gave the velocity (``register=False``: the caller was behind, or
            ``odometry_stride``), 'odometry_ms' / 'odometry_cpu_ms': median wall / CPU time of
            the last 50 registrations (in the odometry's process with ``odometry_process``),
            'lidar_velocity_age_ms': 90th percentile over the last 100 frames of how much
            older than frame t the newest registered LiDAR velocity was (0.0 before any; a
            velocity held to later sweeps does not count as new), 'ignored_velocities': n,
            'refine_fits' / 'refine_accepted': photometric refinements tried / taken,
            'refine_deg': median rotation correction of the last 50 taken, degrees}``.
        """
        odo = self.odometry
        return {'velocity_source': self.velocity_in_use,
                'velocities': self.integrator.num_velocities,
                'odometry': odo.last_status if odo is not None else '',
                'odometry_failed': odo.counters['failed'] if odo is not None else 0,
                'odometry_registered': odo.counters['registered'] if odo is not None else 0,
                'odometry_skipped': self._sweeps_unregistered,
                'odometry_ms': (float(np.median([w for w, _ in self._odometry_ms]))
                                if self._odometry_ms else 0.0),
                'odometry_cpu_ms': (float(np.median([c for _, c in self._odometry_ms]))
                                    if self._odometry_ms else 0.0),
                'lidar_velocity_age_ms': (float(np.percentile(self._velocity_ages_ms, 90))
                                          if self._velocity_ages_ms else 0.0),
                'ignored_velocities': self.ignored_velocities,
                'refine_fits': self._refine_counts['fits'],
                'refine_accepted': self._refine_counts['accepted'],
                'refine_deg': (float(np.median(self._refine_deg)) if self._refine_deg
                               else 0.0)}

    # ------------------------------------------------------------------ run-time settings
    @property
    def num_sweeps(self) -> int:
        """Sweeps merged per frame (changeable at run time)."""
        return self._num_sweeps

    @num_sweeps.setter
    def num_sweeps(self, value: int) -> None:
        check_field(FrontEndConfig, 'num_sweeps', value)
        self._num_sweeps = int(value)
        self.sweeps.resize(self._buffer_capacity(self._num_sweeps))

    @property
    def block_size(self) -> int:
        """Blocked-warping block size (changeable at run time)."""
        return self._block

    @block_size.setter
    def block_size(self, value: int) -> None:
        check_field(FrontEndConfig, 'block_size', value)
        self._block = int(value)

    # ------------------------------------------------------------------ outputs
    def camera_pose(self, stamp_from_ns: int, stamp_to_ns: int) -> np.ndarray:
        """Return ``T_camTo_camFrom`` (4x4) from the ego-motion.

        Raises:
            EgoMotionError: Where the ego-motion does not cover the stamps.
        """
        T = self.integrator.relative_camera_pose(stamp_from_ns, stamp_to_ns)
        if self.config.rotation_source == 'lidar':
            T = self._with_lidar_rotation(T, int(stamp_from_ns), int(stamp_to_ns))
        return T

    def _lidar_pose_at(self, stamp: int) -> 'tuple[int, np.ndarray] | None':
        """Return (track, T_odom_lidar) at a stamp, or None.

        The nearest registered sweep's pose, moved to the stamp by the ego-motion; None
        without a sweep within ``max_extrapolation_ns`` (or an ego-motion to move it by).
        """
        if not self._lidar_poses:
            return None
        nearest = min(self._lidar_poses, key=lambda s: abs(s - stamp))
        if abs(nearest - stamp) > self.config.max_extrapolation_ns:
            return None
        track, T = self._lidar_poses[nearest]
        if nearest != stamp:
            # T_lidar(s) <- lidar(stamp) from the IMU ego-motion.
            try:
                T = T @ self.T_lidar_imu @ self.integrator.relative_pose(stamp, nearest) \
                    @ invert_transform(self.T_lidar_imu)
            except EgoMotionError:
                return None
        return track, T

    def _with_lidar_rotation(self, T_camb_cama: np.ndarray, a: int, b: int) -> np.ndarray:
        """Replace the rotation of an ego-motion by the LiDAR odometry's (same track)."""
        pose_a, pose_b = self._lidar_pose_at(a), self._lidar_pose_at(b)
        if pose_a is None or pose_b is None or pose_a[0] != pose_b[0]:
            self.gyro_rotations += 1
            return T_camb_cama
        T_lidarb_lidara = invert_transform(pose_b[1]) @ pose_a[1]
        R = (self.T_cam_lidar[:3, :3] @ T_lidarb_lidara[:3, :3] @ self.T_cam_lidar[:3, :3].T)
        out = T_camb_cama.copy()
        out[:3, :3] = R
        return out

    def merged(self, stamp_t_ns: int) -> MergedSweeps:
        """Return the registered sweeps in camera frame t (the nearest ``num_sweeps``)."""
        return self.sweeps.merged(stamp_t_ns, self.camera_pose, self._num_sweeps)

    def process(self, stamp_t_ns: int, image_t: 'np.ndarray | None',
                neighbours: Sequence[tuple[int, 'np.ndarray | None']], *,
                sample_maps: Collection[int] = ()) -> FrameFlows:
        """Flows of frame t towards each temporal frame, and the warped temporal frames.

        The stages, in order: ego-motion, merged sweeps, projection with the blocks' winners
        and Eq. 1 per point, the per-pixel gather and backward warp per frame k, the
        confidence cues. Without images it gives the flows alone.

        Args:
            stamp_t_ns: Stamp of frame t.
            image_t: (H, W, 3) uint8 frame t (for the photometric cue), or None.
            neighbours: ``(stamp_ns, image)`` of each temporal frame k; an image of None
                skips its warp. Images are (H, W, 3) uint8 RGB (or any type cv2.remap takes).
            sample_maps: Indices into ``neighbours`` whose whole-image sampling map to
                return (``FlowResult.sample_map``; written by the warp's kernel, without the
                dense flow).

        Returns:
            The :class:`FrameFlows`.

        Raises:
            EgoMotionError: Where the ego-motion from t to a temporal frame is unknown.
            ValueError: A ``sample_maps`` index that is not a neighbour's.
        """
        if any(not 0 <= k < len(neighbours) for k in sample_maps):
            raise ValueError(f'sample_maps {tuple(sample_maps)} must index the '
                             f'{len(neighbours)} neighbours')
        clock = time.perf_counter
        t_start = clock()
        if self._odometry_pending:
            until = self._settle_stamp(int(stamp_t_ns), [s for s, _ in neighbours])
            self.settle(until)
            if self._odometry_pending and self.velocity_in_use == 'lidar' and (
                    self._last_lidar_velocity is None or
                    self._last_lidar_velocity[0] < until - self.config.max_imu_gap_ns):
                # No LiDAR velocity near frame t yet (a stream's first two sweeps give the
                # first one): take the later sweeps' registrations too.
                self.settle()
        t_settled = clock()
        self.velocity_age_ms = None
        if self.velocity_in_use == 'lidar' and self._registered_velocity_ns is not None:
            self.velocity_age_ms = max(int(stamp_t_ns) - self._registered_velocity_ns, 0) / 1e6
            self._velocity_ages_ms.append(self.velocity_age_ms)
        poses = [self.camera_pose(stamp_t_ns, stamp) for stamp, _ in neighbours]
        t_poses = clock()
        merged = self.merged(stamp_t_ns)
        t_merged = clock()
        projected = self._project_and_flow(merged, poses, self._cue_free(image_t, merged),
                                           sample_maps)
        t_flowed = clock()
        self._refine(stamp_t_ns, image_t, neighbours, poses, projected)
        t_projected = clock()
        warps = self._gather_and_warp(projected, neighbours, poses)
        t_warped = clock()
        results = self._results(stamp_t_ns, image_t, neighbours, poses, merged, projected, warps)
        t_confidence = clock()
        single, rows = projected.single, projected.points.rows
        sparse = single.gather(rows[2]) if single is not None else None
        self._trim_sources(stamp_t_ns, [s for s, _ in neighbours])
        t_end = clock()
        self.last_timings_ms = {
            'egomotion': (t_poses - t_settled) * 1e3, 'sweeps': (t_merged - t_poses) * 1e3,
            'projection_flow': (t_flowed - t_merged + t_end - t_confidence) * 1e3,
            'remap': (t_warped - t_projected) * 1e3,
            'confidence': (t_confidence - t_warped) * 1e3}
        if self._odometry_pool is not None:
            self.last_timings_ms['odometry_wait'] = (t_settled - t_start) * 1e3
        if self.config.refine != 'none':
            self.last_timings_ms['refine'] = (t_projected - t_flowed) * 1e3
        return FrameFlows(int(stamp_t_ns), results, sparse, projected.count, merged.stamps_ns)

    def _cue_free(self, image_t: 'np.ndarray | None', merged: MergedSweeps) -> bool:
        """Return whether the confidence is the validity alone (no cue can be computed)."""
        cfg = self.config
        return cfg.confidence == 'none' or (
            image_t is None and (cfg.confidence == 'photometric' or len(merged.stamps_ns) < 2))

    def _project_and_flow(self, merged: MergedSweeps, poses: list[np.ndarray],
                          cue_free: bool, sample_maps: Collection[int] = ()) -> '_Projected':
        """Project the merged points, pick each block's winner, and flow each point to each k.

        The per-pixel outputs are allocated here and written by :meth:`_gather_and_warp`.
        """
        cfg = self.config
        width, height = self.size
        points = project_rows(merged.points_cam, merged.sweep_id, self.K, self.size,
                              min_depth_m=cfg.min_depth_m)
        count = points.rows.shape[1]
        winners, single = winners_from_pixels(points.col, points.row, points.rows[2],
                                              self._block, self.size,
                                              single=cfg.sparse_depth)
        n_k = len(poses)
        # Per point: the flow to each k and its validity, with one extra empty row (the
        # pixels no block covers).
        flow_tables = np.zeros((n_k, count + 1, 2), np.float32)
        valid_tables = np.zeros((n_k, count + 1), np.bool_)
        for k, T in enumerate(poses):
            valid_tables[k, :count] = point_flow(points.rows, T, self.K, self.size,
                                                 cfg.min_depth_m, flow_tables[k, :count])
        depth_table = np.zeros(count + 1, np.float32)
        depth_table[:count] = points.rows[2]
        # The first temporal frame's kernel writes the depth.
        depth = (np.empty((height, width), np.float32) if n_k
                 else winners.gather(points.rows[2]))
        # The cue-free confidence is the validity as float32, written with it.
        return _Projected(
            points, winners, single, flow_tables, valid_tables, depth_table, depth,
            flows=[np.empty((height, width, 2), np.float32) if cfg.dense_flow else None
                   for _ in range(n_k)],
            valids=[np.empty((height, width), np.bool_) for _ in range(n_k)],
            plains=[np.empty((height, width), np.float32) if cue_free else None
                    for _ in range(n_k)],
            maps=[np.empty((height, width, 2), np.float32) if k in sample_maps else None
                  for k in range(n_k)])

    def _refine(self, stamp_t_ns: int, image_t: 'np.ndarray | None',
                neighbours: Sequence[tuple[int, 'np.ndarray | None']],
                poses: list[np.ndarray], projected: '_Projected') -> None:
        """Refine each k's ego-motion photometrically; redo its Eq. 1 flow where it took.

        ``poses`` and the projected flow tables are updated in place.
        """
        self.last_refinements = []
        cfg = self.config
        if cfg.refine == 'none' or image_t is None:
            return
        rows, count = projected.points.rows, projected.count
        prepared_t = self._refine_image(stamp_t_ns, image_t)
        # One selection of textured points for every k (each fit takes its valid ones).
        candidates = select_points(rows, None, prepared_t, cfg.refine_points)
        for k, (stamp_k, image_k) in enumerate(neighbours):
            if image_k is None:
                continue
            fit = refine_egomotion(prepared_t, self._refine_image(stamp_k, image_k), rows,
                                   projected.valid_tables[k, :count], poses[k], self.K,
                                   self.size, with_scale=cfg.refine == 'rotation_scale',
                                   max_points=cfg.refine_points, candidates=candidates)
            self.last_refinements.append(fit)
            self._refine_counts['fits'] += 1
            if fit.accepted:
                self._refine_counts['accepted'] += 1
                self._refine_deg.append(float(np.degrees(np.linalg.norm(fit.omega_rad))))
                poses[k] = fit.T_camk_camt
                projected.valid_tables[k, :count] = point_flow(
                    rows, fit.T_camk_camt, self.K, self.size, cfg.min_depth_m,
                    projected.flow_tables[k, :count])

    def _refine_image(self, stamp_ns: int, image: np.ndarray) -> RefineImage:
        """Return the image as the refinement samples it, cached per stamp."""
        return _cached(self._refine_images, stamp_ns, image, prepare_image)

    def _gather_and_warp(self, projected: '_Projected',
                         neighbours: Sequence[tuple[int, 'np.ndarray | None']],
                         poses: list[np.ndarray]) -> list['np.ndarray | None']:
        """Write each k's per-pixel flow, validity (and depth) and warp its image (if any).

        ``block_spread`` ``'depth'``: each pixel's Eq. 1 with ``poses[k]`` (the refined
        ego-motion, where the refinement took).
        """
        K_inv = np.linalg.inv(self.K)
        depth_spread = self.config.block_spread == 'depth'
        # 1 / depth per point once for every k.
        rho_table = inverse_depths(projected.depth_table) if depth_spread else None

        def gather_and_warp(k: int) -> 'np.ndarray | None':
            stamp_k, image_k = neighbours[k]
            source = self._source(stamp_k, image_k) if image_k is not None else None
            eq1 = None
            if depth_spread:
                T = np.asarray(poses[k], np.float64)
                eq1 = (self.K @ T[:3, :3] @ K_inv, self.K @ T[:3, 3], self.config.min_depth_m)
            return warp_frame(projected.winners, projected.flow_tables[k],
                              projected.valid_tables[k], source, projected.flows[k],
                              projected.valids[k], depth_table=projected.depth_table,
                              depth=projected.depth if k == 0 else None,
                              valid_float=projected.plains[k], sample_out=projected.maps[k],
                              pixel_eq1=eq1, rho_table=rho_table)

        # The kernels release the GIL: the temporal frames overlap.
        if self._pool is not None and len(neighbours) > 1:
            return list(self._pool.map(gather_and_warp, range(len(neighbours))))
        return [gather_and_warp(k) for k in range(len(neighbours))]

    def _results(self, stamp_t_ns: int, image_t: 'np.ndarray | None',
                 neighbours: Sequence[tuple[int, 'np.ndarray | None']], poses: list[np.ndarray],
                 merged: MergedSweeps, projected: '_Projected',
                 warps: list['np.ndarray | None']) -> list[FlowResult]:
        """Return each frame k's :class:`FlowResult`, its confidence from the cues configured."""
        cfg = self.config
        geometric = self._sweep_cue(merged, projected.points)
        gray_t = None
        if image_t is not None and cfg.confidence in ('photometric', 'both'):
            source_t = self._source(stamp_t_ns, image_t)
            # Frame t's grey once for every k: uint8 frames take photometric_confidence's
            # uint8 path (the same values), other types its float one.
            gray_t = cv2.cvtColor(source_t, cv2.COLOR_RGB2GRAY) \
                if source_t.dtype == np.uint8 and source_t.ndim == 3 else gray_float(source_t)
        results = []
        for k, ((stamp_k, image_k), T) in enumerate(zip(neighbours, poses)):
            valid, warped_source = projected.valids[k], warps[k]
            warped = warped_source
            if warped_source is not None and warped_source.shape[-1:] == (4,) and \
                    np.ndim(image_k) == 3 and image_k.shape[2] == 3:
                # A contiguous RGB copy (OpenCV reads RGBA several times faster than numpy's
                # strided copy of a view, which every consumer would pay).
                warped = cv2.cvtColor(warped_source, cv2.COLOR_RGBA2RGB)
            photometric = None
            if warped_source is not None and gray_t is not None:
                photometric = photometric_confidence(gray_t, warped_source, valid,
                                                     scale=cfg.photometric_scale,
                                                     sigma=cfg.photometric_sigma)
            if geometric is None and photometric is None:
                plain = projected.plains[k]
                confidence = plain if plain is not None else valid.astype(np.float32)
            else:
                # The photometric cue is already 0 where invalid: no second mask pass.
                confidence = flow_confidence(geometric=geometric, photometric=photometric,
                                             valid=valid if photometric is None else None)
            results.append(FlowResult(int(stamp_k), projected.flows[k], valid, confidence,
                                      projected.depth, T, warped, projected.maps[k]))
        return results

    def _sweep_cue(self, merged: MergedSweeps, points: ProjectedPoints) -> 'np.ndarray | None':
        """Return the sweep-agreement cue of frame t (None: off, or a single sweep)."""
        cfg = self.config
        if cfg.confidence not in ('sweeps', 'both') or len(merged.stamps_ns) <= 1:
            return None
        return sweep_confidence(points.rows[3:5].T, points.rows[2], points.sweep_id,
                                merged.reference, self.size, cell=cfg.confidence_cell,
                                rel_tol=cfg.confidence_rel_tol,
                                abs_tol_m=cfg.confidence_abs_tol_m)

    def _source(self, stamp_ns: int, image: np.ndarray) -> np.ndarray:
        """Return the image as cv2.remap warps it fastest (RGB -> RGBA: 2x), cached."""
        return _cached(self._sources, stamp_ns, image, _remap_source)

    def _trim_sources(self, stamp_t_ns: int, neighbour_stamps: list[int]) -> None:
        keep = 2 * (len(neighbour_stamps) + 1)
        for cache in (self._sources, self._refine_images):
            if len(cache) > keep:
                for stamp in sorted(cache, key=lambda s: abs(s - stamp_t_ns))[keep:]:
                    del cache[stamp]


def _remap_source(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        return cv2.cvtColor(image, cv2.COLOR_RGB2RGBA)
    return image


def _cached(cache: dict, stamp_ns: int, image: np.ndarray, make: 'Callable') -> Any:
    """Return ``make(image)`` from a per-stamp cache (recomputed when the image changes)."""
    key = int(stamp_ns)
    cached = cache.get(key)
    if cached is not None and cached[0] is image:
        return cached[1]
    made = make(image)
    cache[key] = (image, made)
    return made


__all__ = ['CONFIDENCE_CUES', 'EgoMotionError', 'FlowFrontEnd', 'FlowResult', 'FrameFlows',
           'FrontEndConfig', 'FRONTEND_MODES']
