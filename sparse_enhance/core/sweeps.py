"""A ring buffer of LiDAR sweeps, culled once on arrival and merged into a camera frame.

The paper's multi-sweep registration (Sec. 3.2): the last N sweeps are moved into the camera
frame of the current image with the ego-motion and concatenated ("Ours-M"; N = 1 is
"Ours-S"). Each sweep is moved into its own camera frame and culled to the camera frustum
(plus a margin for ego-motion) once, when it arrives (one numba pass, bit for bit what
``projection.transform_rows`` and ``projection.cull_to_frustum`` give); merging then costs one
rigid transform per stored sweep.
"""

from collections import deque
from dataclasses import dataclass
import logging
from typing import Callable

import numba
import numpy as np

from sparse_enhance.core.projection import transform_rows
from sparse_enhance.errors import ConfigError, EgoMotionError

_LOG = logging.getLogger(__name__)

PoseFn = Callable[[int, int], np.ndarray]
"""``pose_fn(stamp_from_ns, stamp_to_ns) -> T_camTo_camFrom`` (4x4), may raise EgoMotionError."""


@dataclass(frozen=True)
class MergedSweeps:
    """Registered sweeps in one camera frame.

    Attributes:
        points_cam: (3, M) float32 points (rows x, y, z) in the camera frame at
            ``stamp_ns``, m; ``points_cam.T`` is the usual (M, 3).
        sweep_id: (M,) int16 position in ``stamps_ns`` of the sweep each point comes from.
        stamps_ns: Stamps of the merged sweeps, oldest first.
        reference: Position in ``stamps_ns`` of the sweep nearest to ``stamp_ns``.
        stamp_ns: The camera stamp the points are expressed at.
    """

    points_cam: np.ndarray
    sweep_id: np.ndarray
    stamps_ns: tuple[int, ...]
    reference: int
    stamp_ns: int


class SweepBuffer:
    """Ring buffer of the last ``capacity`` sweeps, stored culled in their camera frame.

    Args:
        capacity: Number of sweeps kept (N >= 1); change it with :meth:`resize`.
        K: (3, 3) float64 camera intrinsics.
        size: (width, height) of the camera image.
        T_cam_lidar: (4, 4) float64 camera <- LiDAR extrinsics.
        margin_px: Culling margin around the image, pixels (ego-motion brings points from
            just outside the frustum into view).
        min_depth_m: Points nearer than this to the camera are culled.

    Raises:
        ConfigError: On a capacity below 1.
    """

    def __init__(self, capacity: int, K: np.ndarray, size: tuple[int, int],
                 T_cam_lidar: np.ndarray, *, margin_px: float = 0.0,
                 min_depth_m: float = 0.5) -> None:
        self.K = np.asarray(K, np.float64)
        self.size = (int(size[0]), int(size[1]))
        self.T_cam_lidar = np.asarray(T_cam_lidar, np.float64)
        self.margin_px = float(margin_px)
        self.min_depth_m = float(min_depth_m)
        self._sweeps: deque = deque()
        # Per stored sweep, the row of each stored point in the sweep as given (drop_points).
        self._source_rows: deque = deque()
        self._capacity = 0
        self.resize(capacity)

    @property
    def capacity(self) -> int:
        """The number of sweeps kept."""
        return self._capacity

    def __len__(self) -> int:
        return len(self._sweeps)

    @property
    def stamps_ns(self) -> tuple[int, ...]:
        """Stamps of the stored sweeps, in arrival order."""
        return tuple(stamp for stamp, _ in self._sweeps)

    def resize(self, capacity: int) -> None:
        """Change the number of sweeps kept; shrinking drops the oldest ones.

        Raises:
            ConfigError: On a capacity below 1.
        """
        if int(capacity) < 1:
            raise ConfigError(f'the sweep buffer needs a capacity >= 1, got {capacity}')
        self._capacity = int(capacity)
        while len(self._sweeps) > self._capacity:
            self._sweeps.popleft()
            self._source_rows.popleft()

    def clear(self) -> None:
        """Drop every stored sweep."""
        self._sweeps.clear()
        self._source_rows.clear()

    def add(self, stamp_ns: int, points_lidar: np.ndarray,
            moving: 'np.ndarray | None' = None) -> int:
        """Store one sweep: move it into the camera frame and cull it to the frustum.

        Args:
            stamp_ns: Sweep stamp (the time the LiDAR faced the camera's view), int ns.
            points_lidar: (N, 3+) float points in the LiDAR frame, m (extra columns, e.g.
                reflectance, are ignored).
            moving: Optional (N,) bool: points that move (LiDAR odometry); they are left out
                (a static-world flow is wrong on them, and registered into another frame's
                time they would sit where the object no longer is).

        Returns:
            The number of points kept.
        """
        points_cam, kept = self._into_camera(np.asarray(points_lidar))
        # Stored as (3, N) rows: every later transform is nine row-wise multiply-adds.
        self._sweeps.append((int(stamp_ns), points_cam))
        self._source_rows.append(kept)
        if len(self._sweeps) > self._capacity:
            self._sweeps.popleft()
            self._source_rows.popleft()
        if moving is not None:
            self._drop(len(self._sweeps) - 1, np.asarray(moving, bool))
        return self._sweeps[-1][1].shape[1]

    def _into_camera(self, points_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return a sweep's (3, M) float32 camera-frame points in the frustum and their rows.

        One numba pass over the points: :func:`~sparse_enhance.core.projection.transform_rows`
        (float32) and :func:`~sparse_enhance.core.projection.cull_to_frustum` (float64) with
        the same operations in the same order, so the same points and values, bit for bit.
        """
        if points_lidar.ndim != 2 or points_lidar.shape[1] < 3:
            raise ValueError(f'a sweep is (N, 3+) points, got shape {points_lidar.shape}')
        T = self.T_cam_lidar
        out = np.empty((3, len(points_lidar)), np.float32)
        rows = np.empty(len(points_lidar), np.int32)
        width, height = self.size
        count = _sweep_kernel(points_lidar, T[:3, :3].astype(np.float32),
                              T[:3, 3].astype(np.float32), self.K, float(width),
                              float(height), self.margin_px, np.float32(self.min_depth_m),
                              out, rows)
        return np.ascontiguousarray(out[:, :count]), rows[:count].copy()

    def source_rows(self, stamp_ns: int) -> 'np.ndarray | None':
        """Return the rows of the stored points of the newest sweep of a stamp.

        Rows in the sweep as given to :meth:`add`, ascending; None when no sweep of that
        stamp is stored.
        """
        for (stamp, _), rows in zip(reversed(self._sweeps), reversed(self._source_rows)):
            if stamp == int(stamp_ns):
                return rows
        return None

    def drop_points(self, stamp_ns: int, moving: np.ndarray) -> int:
        """Leave points of a stored sweep out after the fact (its moving points, found later).

        Args:
            stamp_ns: The sweep's stamp (every stored sweep of that stamp).
            moving: (N,) bool over the points of the sweep as given to :meth:`add`.

        Returns:
            The number of points dropped (0 when no sweep of that stamp is stored).
        """
        moving = np.asarray(moving, bool)
        return sum(self._drop(i, moving) for i, (stamp, _) in enumerate(self._sweeps)
                   if stamp == int(stamp_ns))

    def _drop(self, i: int, moving: np.ndarray) -> int:
        """Leave the moving points out of stored sweep i; return how many went."""
        stamp, points = self._sweeps[i]
        rows = self._source_rows[i]
        if len(rows) and int(rows[-1]) >= len(moving):
            raise ValueError(f'moving has {len(moving)} entries, the sweep at {stamp} ns '
                             f'had at least {int(rows[-1]) + 1} points')
        keep = ~moving[rows]
        self._sweeps[i] = (stamp, np.ascontiguousarray(points[:, keep]))
        self._source_rows[i] = rows[keep]
        return int(len(rows) - keep.sum())

    def merged(self, stamp_ns: int, pose_fn: PoseFn, count: 'int | None' = None
               ) -> MergedSweeps:
        """Merge the stored sweeps nearest in time to ``stamp_ns`` into camera frame there.

        Args:
            stamp_ns: The camera stamp to register into, int ns.
            pose_fn: ``pose_fn(sweep_stamp_ns, stamp_ns) -> T_cam@stamp_cam@sweep`` (4x4).
            count: Use at most this many sweeps (nearest in time first); all if None.

        Returns:
            The :class:`MergedSweeps`; sweeps without ego-motion (EgoMotionError) are left
            out, so it may hold fewer sweeps, or none (then ``points_cam`` is empty).
        """
        stamp_ns = int(stamp_ns)
        chosen = sorted(self._sweeps, key=lambda s: (abs(s[0] - stamp_ns), -s[0]))
        chosen = sorted(chosen[:count if count is not None else len(chosen)])
        poses, parts, stamps = [], [], []
        for stamp, points in chosen:
            if stamp == stamp_ns:
                poses.append(None)
            else:
                try:
                    poses.append(pose_fn(stamp, stamp_ns))
                except EgoMotionError as exc:
                    _LOG.debug('sweep at %d ns left out: %s', stamp, exc)
                    continue
            parts.append(points)
            stamps.append(stamp)
        if not parts:
            return MergedSweeps(np.zeros((3, 0), np.float32), np.zeros(0, np.int16), (), -1,
                                stamp_ns)
        counts = [p.shape[1] for p in parts]
        out = np.empty((3, sum(counts)), np.float32)
        start = 0
        for T, points, n in zip(poses, parts, counts):
            if T is None:
                out[:, start:start + n] = points
            else:
                transform_rows(T, points, out[:, start:start + n])
            start += n
        sweep_id = np.repeat(np.arange(len(parts), dtype=np.int16), counts)
        reference = int(np.argmin([abs(s - stamp_ns) for s in stamps]))
        return MergedSweeps(out, sweep_id, tuple(stamps), reference, stamp_ns)


@numba.njit(cache=True, nogil=True)
def _sweep_kernel(points, R, t, K, width, height, margin, min_depth, out,
                  rows):  # pragma: no cover (compiled)
    # transform_rows: ((x R0 + t) + y R1) + z R2 per row, float32; cull_to_frustum: z >
    # min_depth in float32, u and v in float64 from the float32 coordinates.
    u_lo, u_hi = -0.5 - margin, width - 0.5 + margin
    v_lo, v_hi = -0.5 - margin, height - 0.5 + margin
    n = 0
    for i in range(points.shape[0]):
        x, y, z = np.float32(points[i, 0]), np.float32(points[i, 1]), np.float32(points[i, 2])
        px = ((x * R[0, 0] + t[0]) + y * R[0, 1]) + z * R[0, 2]
        py = ((x * R[1, 0] + t[1]) + y * R[1, 1]) + z * R[1, 2]
        pz = ((x * R[2, 0] + t[2]) + y * R[2, 1]) + z * R[2, 2]
        if not pz > min_depth:
            continue
        zs = np.float64(pz)
        u = (K[0, 0] * np.float64(px) + K[0, 1] * np.float64(py)) / zs + K[0, 2]
        v = K[1, 1] * np.float64(py) / zs + K[1, 2]
        if u >= u_lo and u < u_hi and v >= v_lo and v < v_hi:
            out[0, n], out[1, n], out[2, n] = px, py, pz
            rows[n] = i
            n += 1
    return n
