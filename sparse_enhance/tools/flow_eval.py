"""``sparse-enhance flow-eval``: accuracy, coverage and speed of the depth flow (paper Table 4).

Protocol. For every evaluated frame t and temporal frame k in {t-1, t+1}: each row's flow
(ours: from depth and ego-motion; OpenCV DIS and Farneback: from the *degraded* frames, as a
user would run them) warps the clean frame k of the working resolution onto frame t
(bilinear, :func:`sparse_enhance.core.warp.backward_warp`); where a row has no flow the
unwarped frame k stands in. The PSNR against the clean frame t is pooled (one MSE) over all
pairs, on the same pixel masks for every row:

* ``valid``: pixels where the reference configuration of ours (5 sweeps, block 3) has a flow;
* ``static``: the static part of ``valid``. Synthetic drives: not on a moving vehicle (ground
  truth). Real drive: ``road`` minus the surroundings of moving vehicles. ``road``: pixels
  whose nearest point of the current sweep (7 x 7 blocks at full resolution, 3 x 3 at the
  SR resolution) lies on the road surface (a plane fitted to the points 1.2 to 2.3 m below
  the Velodyne, +-0.2 m). The road does not move, but the shadows of the (slow, dense)
  traffic on it do, so :func:`moving_mask` removes the pixels around and below vehicles the
  LiDAR sees moving (sweeps t-2 / t+2 registered with the OXTS pose). Both masks come from
  the LiDAR and the pose source only, independently of every flow evaluated; they cover
  the road, not all of the static scene. ``static_lit`` (diagnostic) further drops the
  shadowed pixels of ``static`` (grey below 3/4 of the static road's median): the shadows
  of the moving traffic move over the static road;
* ``static_sunlit`` (real drives; :func:`sunlit_mask`): the pixels of ``static`` that are
  sunlit in *both* frame t and frame k. A shadow pixel is one whose grey level (mean of
  R, G, B of the clean frame) is below 3/4 of the median grey of the static road in frame t
  (``road`` minus the moving surroundings, *before* the reference's ``valid`` cuts it); the
  shadow pixels of frame t and of frame k are united and dilated by 12 px at full
  resolution (3 px at the SR resolution), and ``static_sunlit`` is ``static`` minus that.
  Why: on drive 0052 the low sun makes the dense, slow traffic cast long shadows onto the
  road; :func:`moving_mask` covers only part of them, and they are 38% of ``static``. A
  moving shadow changes the road's brightness between t and k where no static-scene warp
  (ours or any other that is right about the road) can follow it, so on ``static`` the
  warp is penalised for the shadows' motion, not for its own errors. Excluding the
  surroundings of a shadow in either frame (t: where it is now; k: where it was or will
  be; the margin: penumbra and the shadow's motion) leaves the road pixels whose
  appearance only the camera's motion changes. The shadows come from the clean frames t
  and k and the LiDAR/pose masks only, never from a flow (an earlier version took the
  threshold's median over ``static``, i.e. after the reference's ``valid``, which on drive
  0052 at the SR resolution let moving shadow into three frame pairs), and the mask is the
  same for every row;
* synthetic drives also give the end-point error (EPE) against the ground-truth flow, on
  ``points`` (static pixels where the reference has a LiDAR point, b = 1) and on ``static``;
* real drives give each row's median ``|flow - reference flow|`` (``d ref``,
  ``epe_refdiff_sunlit_median``) on ``sunlit_ref``: the ``static_sunlit`` pixels where a
  careful photometric flow of the clean frames (:func:`reference_flow`: DIS to the finest
  scale with variational refinement) passes a forward-backward check. The road has no
  ground truth; this says how close the depth flow comes to what the images show there.

The working resolution is the degraded one: 1/4 for ``--degrade sr`` (ours then uses the
scaled intrinsics), full for the others. "Clean" is the frame before blur or noise at that
resolution. Confidence rows blend the warp with the unwarped frame by the confidence
(``c * warped + (1 - c) * unwarped``) on the same masks, and also give the PSNR of the
confident pixels (c >= 0.5) alone with the fraction they keep.
"""

import argparse
from dataclasses import dataclass, field, replace
import json
import math
from pathlib import Path
import time
from typing import Any, Callable, Sequence

import numpy as np

from sparse_enhance.config import TASKS
from sparse_enhance.metrics import psnr_from_mse

HELP = 'Evaluate the depth flow front-end: warp PSNR, EPE, coverage and time vs image flow.'

DEGRADES = ('none',) + TASKS
REFERENCE = {'num_sweeps': 5, 'block_size': 3}
GROUND_BAND_M = (-2.3, -1.2)      # below the Velodyne (1.73 m above the road on KITTI)
GROUND_TOL_M = 0.2
SHADOW_RATIO = 0.75           # shadow: grey below this fraction of the static road's median
SHADOW_MARGIN_PX = 12.0       # exclusion radius around a shadow, pixels at full resolution


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the flow-eval arguments."""
    parser.add_argument('data', type=Path, help='KITTI drive folder (real or synthetic)')
    parser.add_argument('--degrade', choices=DEGRADES, default='none',
                        help='degradation of the input frames (default none)')
    parser.add_argument('--json', type=Path, help='write the figures to this JSON file')
    parser.add_argument('--figure', type=Path, help='write a Fig. 3-like PNG here')
    parser.add_argument('--egomotion', choices=('paper', 'velocity', 'pose'),
                        default='velocity',
                        help='ego-motion of the reference and of the sweep/block rows '
                             '(default velocity; every mode gets its own row anyway)')
    parser.add_argument('--frames', type=int, default=None,
                        help='evaluate at most this many frames t (default all usable)')
    parser.add_argument('--quick', action='store_true',
                        help='only the reference, confidence, DIS ultrafast and no-warp rows')


@dataclass
class _Accumulator:
    """Pooled squared errors and EPEs of one row on each mask."""

    sse: dict = field(default_factory=dict)
    count: dict = field(default_factory=dict)
    epe: dict = field(default_factory=dict)
    coverage: list = field(default_factory=list)
    times_ms: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def add_psnr(self, name: str, error: np.ndarray, mask: np.ndarray) -> None:
        self.sse[name] = self.sse.get(name, 0.0) + float(np.square(error[mask]).sum())
        self.count[name] = self.count.get(name, 0) + int(mask.sum()) * error.shape[-1]

    def psnr(self, name: str) -> 'float | None':
        if not self.count.get(name):
            return None
        mse = self.sse[name] / self.count[name]
        return psnr_from_mse(mse)

    def summary(self) -> dict:
        out: dict[str, Any] = {f'psnr_{m}': self.psnr(m) for m in self.sse}
        for name, values in self.epe.items():
            values = np.concatenate(values) if values else np.zeros(0)
            out[f'epe_{name}_median'] = float(np.median(values)) if values.size else None
            out[f'epe_{name}_mean'] = float(np.mean(values)) if values.size else None
        out['coverage'] = float(np.mean(self.coverage)) if self.coverage else None
        if self.times_ms:
            out['time_ms_median'] = float(np.median(self.times_ms))
            out['time_ms_p90'] = float(np.percentile(self.times_ms, 90))
        out.update(self.extra)
        return out


@dataclass
class _Drive:
    """Everything evaluated, loaded once."""

    path: Path
    synthetic: bool
    camera_ns: np.ndarray
    velo_ns: np.ndarray
    imu_ns: np.ndarray
    imu_records: list
    pose_ns: np.ndarray
    T_world_imu: np.ndarray
    K: np.ndarray
    size: tuple[int, int]
    T_cam_velo: np.ndarray
    T_cam_imu: np.ndarray
    scans: list
    inputs: list          # degraded frames (what a user has), working resolution
    clean: list           # clean frames at the working resolution
    scale: float
    gt: Any = None
    warnings: list = field(default_factory=list)
    velocity_model: str = 'measured'    # the drive's (KittiDrive.velocity_model)


def load_drive(path: Path, degrade: str) -> _Drive:
    """Load a drive and degrade its frames (deterministic seeds).

    Args:
        path: The drive folder.
        degrade: One of DEGRADES.

    Returns:
        The loaded drive.

    Raises:
        DataError: On a missing or malformed drive.
    """
    from sparse_enhance.data import degrade as deg
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(path)
    calib = drive.calib
    images = [drive.image(i) for i in range(drive.num_frames)]
    task = None if degrade == 'none' else degrade
    if task is None:
        inputs, clean, K = images, images, calib.K.copy()
    else:
        inputs = [deg.degrade(im, task, rng=np.random.default_rng(1000 + i))
                  for i, im in enumerate(images)]
        clean = inputs if task == 'sr' else images
        K = deg.degraded_intrinsics(calib.K, task)
    height, width = inputs[0].shape[:2]
    synthetic = (path / 'ground_truth').is_dir()
    gt = None
    if synthetic:
        from sparse_enhance.data.synthetic import load_ground_truth
        gt = load_ground_truth(path)
    imu_ns, records = drive.imu_stream()
    if gt is not None:
        pose_ns = drive.camera_stamps_ns
        T_world_imu = gt.poses_cam2 @ calib.T_cam2_imu
    else:
        pose_ns, T_world_imu = drive.oxts_stamps_ns, drive.oxts_poses()
    return _Drive(path=path, synthetic=synthetic, camera_ns=drive.camera_stamps_ns,
                  velo_ns=drive.velodyne_stamps_ns, imu_ns=np.asarray(imu_ns),
                  imu_records=list(records), pose_ns=np.asarray(pose_ns),
                  T_world_imu=T_world_imu, K=K, size=(width, height),
                  T_cam_velo=calib.T_cam2_velo, T_cam_imu=calib.T_cam2_imu,
                  scans=[drive.scan(i) for i in range(drive.num_frames)], inputs=inputs,
                  clean=clean, scale=width / images[0].shape[1], gt=gt,
                  warnings=list(drive.warnings), velocity_model=drive.velocity_model)


def feed_egomotion(target: Any, drive: _Drive) -> None:
    """Feed IMU samples (body gyro/accel, OXTS orientation), velocities and poses."""
    from sparse_enhance.data.kitti import feed_oxts
    feed_oxts(target, drive.imu_ns, drive.imu_records)
    for stamp, T in zip(drive.pose_ns, drive.T_world_imu):
        target.add_pose(int(stamp), T)


class _ImuOnly:
    """Passes IMU samples on and drops velocities (a robot without a velocity topic)."""

    def __init__(self, target: Any) -> None:
        self.add_imu = target.add_imu

    def add_velocity(self, stamp_ns: int, linear_m_s: np.ndarray) -> None:
        """Drop the velocity."""


def lidar_velocities(drive: _Drive, *, carry: bool = False
                     ) -> list[list[tuple[int, np.ndarray]]]:
    """Velocities of the IMU from LiDAR odometry over the drive's scans, as the node has them.

    Args:
        drive: The drive.
        carry: Carry the newest sweeps' estimates to their stamps with the accelerometer, as
            the front-end's ``FrontEndConfig.velocity_carry`` does.

    Returns:
        Per sweep, the ``(stamp_ns, v_imu (3,) m/s)`` estimates its registration gives (a
        later one of a stamp replaces it): what the node knows once that sweep is in.
    """
    from sparse_enhance.core.geometry import invert_transform
    from sparse_enhance.core.imu import ImuIntegrator
    from sparse_enhance.core.odometry import carried_velocities, LidarOdometry
    odometry = LidarOdometry(T_lidar_imu=invert_transform(drive.T_cam_velo) @ drive.T_cam_imu)
    carrier = None
    if carry:
        carrier = ImuIntegrator('paper', initial_velocity='zero')
        feed_egomotion(_ImuOnly(carrier), replace(drive, pose_ns=np.zeros(0), T_world_imu=[]))
    out = []
    for stamp, scan in zip(drive.velo_ns, drive.scans):
        step = odometry.register(int(stamp), scan)
        out.append(step.velocities if carrier is None
                   else carried_velocities(step, carrier.velocity_change))
    return out


def _pose_error(integrator: Any, ref: Any, a: int, b: int) -> 'tuple[float, float, float] | None':
    """Return (rotation deg, translation m, distance m) of one pair, None without ego-motion."""
    from sparse_enhance.core.geometry import invert_transform, rotation_angle_deg
    from sparse_enhance.errors import EgoMotionError
    try:
        T_est = integrator.relative_pose(a, b)
        T_ref = ref.relative_pose(a, b)
    except EgoMotionError:
        return None
    delta = invert_transform(T_ref) @ T_est
    return (rotation_angle_deg(delta[:3, :3]), float(np.linalg.norm(T_est[:3, 3] - T_ref[:3, 3])),
            float(np.linalg.norm(T_ref[:3, 3])))


def egomotion_errors(drive: _Drive, spans: Sequence[int] = (1, 5)) -> dict:
    """Relative-pose errors of each ego-motion mode against the pose source (OXTS or GT).

    Args:
        drive: The drive.
        spans: Frame distances of the evaluated pairs.

    Returns:
        ``{mode: {span: {rot_deg_median, rot_deg_max, trans_m_median, trans_m_max,
        trans_pct_median, distance_m_median, pairs}}}``.
    """
    from sparse_enhance.core.imu import ImuIntegrator
    other = _other_model(drive)
    modes = {'paper': {'mode': 'paper', 'initial_velocity': 'latest'},
             'paper_first_v0': {'mode': 'paper', 'initial_velocity': 'measured'},
             'paper_zero_v0': {'mode': 'paper', 'initial_velocity': 'zero'},
             'velocity': {'mode': 'velocity'},
             f'velocity_{other}': {'mode': 'velocity', 'velocity_model': other},
             'velocity_lidar': {'mode': 'velocity', 'lidar': True},
             'paper_lidar': {'mode': 'paper', 'initial_velocity': 'latest', 'lidar': True},
             'velocity_lidar_carry': {'mode': 'velocity', 'lidar': 'carry'},
             'paper_lidar_carry': {'mode': 'paper', 'initial_velocity': 'latest',
                                   'lidar': 'carry'}}
    from_lidar = {True: lidar_velocities(drive), 'carry': lidar_velocities(drive, carry=True)}
    stamps = drive.camera_ns
    ref = ImuIntegrator('pose')
    for stamp, T in zip(drive.pose_ns, drive.T_world_imu):
        ref.add_pose(int(stamp), T)
    out: dict[str, Any] = {}
    for name, kwargs in modes.items():
        mode = kwargs.pop('mode')
        lidar = kwargs.pop('lidar', False)
        integrator = ImuIntegrator(mode, **{'velocity_model': drive.velocity_model, **kwargs})
        no_poses = replace(drive, pose_ns=np.zeros(0), T_world_imu=[])
        errors: dict[int, list] = {span: [] for span in spans}
        if lidar:
            # Online, as the node: pair (i - span, i) once sweep i (frame i's) is registered.
            feed_egomotion(_ImuOnly(integrator), no_poses)
            for i, velocities in enumerate(from_lidar[lidar]):
                for stamp, velocity in velocities:
                    integrator.add_velocity(stamp, velocity)
                for span in spans:
                    if i - span >= 0 and i < len(stamps):
                        errors[span].append(_pose_error(integrator, ref, int(stamps[i - span]),
                                                        int(stamps[i])))
        else:
            feed_egomotion(integrator, no_poses)
            for span in spans:
                errors[span] = [_pose_error(integrator, ref, int(stamps[i]),
                                            int(stamps[i + span]))
                                for i in range(len(stamps) - span)]
        out[name] = {}
        for span in spans:
            kept = [e for e in errors[span] if e is not None]
            rot, trans, dist = (np.array([e[k] for e in kept]) for k in range(3))
            pct = 100.0 * trans / np.maximum(dist, 1e-6)
            out[name][str(span)] = {
                'pairs': int(len(rot)),
                'rot_deg_median': float(np.median(rot)) if len(rot) else None,
                'rot_deg_max': float(np.max(rot)) if len(rot) else None,
                'trans_m_median': float(np.median(trans)) if len(rot) else None,
                'trans_m_max': float(np.max(trans)) if len(rot) else None,
                'trans_pct_median': float(np.median(pct)) if len(rot) else None,
                'distance_m_median': float(np.median(dist)) if len(rot) else None}
    return out


def ground_mask(scan: np.ndarray, T_cam_velo: np.ndarray, K: np.ndarray,
                size: tuple[int, int], block: int) -> np.ndarray:
    """Pixels whose nearest LiDAR point (b x b blocks) lies on the fitted road plane.

    Args:
        scan: (N, 3+) points of the current sweep, Velodyne frame.
        T_cam_velo: (4, 4) camera <- Velodyne.
        K: (3, 3) intrinsics of the working resolution.
        size: (width, height).
        block: Block size of the nearest-point fill.

    Returns:
        (H, W) bool mask.
    """
    from sparse_enhance.core.projection import project_points
    from sparse_enhance.core.warp import block_winners
    xyz = np.asarray(scan[:, :3], np.float64)
    band = ((xyz[:, 2] > GROUND_BAND_M[0]) & (xyz[:, 2] < GROUND_BAND_M[1])
            & (xyz[:, 0] > 3.0) & (xyz[:, 0] < 40.0) & (np.abs(xyz[:, 1]) < 15.0))
    on_plane = band
    coeffs = np.array([0.0, 0.0, -1.73])
    for tolerance in (0.4, GROUND_TOL_M, GROUND_TOL_M):
        sel = xyz[on_plane]
        if len(sel) < 50:
            return np.zeros((size[1], size[0]), bool)
        A = np.column_stack([sel[:, 0], sel[:, 1], np.ones(len(sel))])
        coeffs = np.linalg.lstsq(A, sel[:, 2], rcond=None)[0]
        residual = np.abs(xyz[:, 0] * coeffs[0] + xyz[:, 1] * coeffs[1] + coeffs[2] - xyz[:, 2])
        on_plane = residual < tolerance
    cam = xyz @ T_cam_velo[:3, :3].T + T_cam_velo[:3, 3]
    uv, depth, index = project_points(cam, K, size, min_depth_m=0.5)
    winners = block_winners(uv, depth, block, size)
    return winners.gather(on_plane[index], empty=False)


def moving_mask(drive: '_Drive', t: int, *, span: int = 2, radius_m: float = 0.25,
                max_range_m: float = 50.0) -> np.ndarray:
    """Pixels near LiDAR-detected moving objects, with room below them for their shadows.

    A point of sweep t is moving when neither sweep t - span nor t + span, registered into
    sweep t with the pose source (OXTS or ground truth), has a point within ``radius_m``
    (a static point seen at t is almost always seen before or after; a moving one is not
    where it was). Its pixels are dilated by 2.5% of the width sideways and upwards, and by
    that plus 10% of the height downwards, to cover part of the shadow it casts on the road
    (8% sideways would cover the moving truck's shadow on drive 0052, but leaves < 0.01% of
    the image).

    Args:
        drive: The drive.
        t: Frame index.
        span: Frame distance of the compared sweeps.
        radius_m: Distance beyond which a point has moved.
        max_range_m: Points farther away are not judged (sparse sampling).

    Returns:
        (H, W) bool mask at the working resolution.
    """
    import cv2
    from scipy.spatial import cKDTree
    from sparse_enhance.core.geometry import invert_transform
    from sparse_enhance.core.imu import ImuIntegrator
    from sparse_enhance.core.projection import project_points
    from sparse_enhance.core.warp import block_winners
    width, height = drive.size
    poses = ImuIntegrator('pose')
    for stamp, T in zip(drive.pose_ns, drive.T_world_imu):
        poses.add_pose(int(stamp), T)
    T_velo_imu = invert_transform(drive.T_cam_velo) @ drive.T_cam_imu
    T_imu_velo = invert_transform(T_velo_imu)
    xyz = np.asarray(drive.scans[t][:, :3], np.float64)
    cam = xyz @ drive.T_cam_velo[:3, :3].T + drive.T_cam_velo[:3, 3]
    uv, depth, index = project_points(cam, drive.K, drive.size, min_depth_m=0.5)
    xyz = xyz[index]
    moved = depth < max_range_m
    for s in (t - span, t + span):
        if not 0 <= s < len(drive.scans):
            continue
        T = T_velo_imu @ poses.relative_pose(int(drive.velo_ns[s]),
                                             int(drive.velo_ns[t])) @ T_imu_velo
        other = np.asarray(drive.scans[s][:, :3], np.float64) @ T[:3, :3].T + T[:3, 3]
        other = other[np.linalg.norm(other, axis=1) < max_range_m + 5.0]
        distance, _ = cKDTree(other).query(xyz, distance_upper_bound=radius_m)
        moved &= ~np.isfinite(distance)
    winners = block_winners(uv, depth, 3, drive.size)
    mask = winners.gather(moved, empty=False).astype(np.uint8)
    side = max(int(0.025 * width), 1)
    down = max(int(0.10 * height), 1)
    kernel = np.ones((2 * side + 1 + down, 2 * side + 1), np.uint8)
    # Anchor near the top of the kernel: the dilation reaches further down than up.
    return cv2.dilate(mask, kernel, anchor=(side, side + down)) > 0


def sunlit_mask(clean_t: np.ndarray, clean_k: np.ndarray, region: np.ndarray, scale: float,
                *, ratio: float = SHADOW_RATIO, margin_px: float = SHADOW_MARGIN_PX
                ) -> np.ndarray:
    """Pixels of ``region`` that are sunlit in both frame t and frame k (no moving shadow).

    A pixel is in shadow in a frame when its grey level (mean of R, G, B) is below
    ``ratio`` times the median grey of ``region`` in frame t (one threshold for both frames,
    so a shadow that moves is dark in one frame and lit in the other). The shadow pixels of
    both frames, anywhere in the image, are united and dilated by a square of radius
    ``round(margin_px * scale)`` (at least 1) pixels; the mask is ``region`` minus that.

    Args:
        clean_t: (H, W, 3) uint8 RGB clean frame t, working resolution.
        clean_k: (H, W, 3) uint8 RGB clean temporal frame k, same shape.
        region: (H, W) bool pixels to keep the sunlit part of (the static road).
        scale: Working / full resolution (1 or 1/4); scales the margin.
        ratio: Shadow threshold as a fraction of the region's median grey in frame t.
        margin_px: Exclusion radius around a shadow pixel, pixels at full resolution.

    Returns:
        (H, W) bool mask, a subset of ``region`` (all False when ``region`` is empty).

    Raises:
        ValueError: On frames of different shapes or a region of another size.
    """
    import cv2
    if clean_t.shape != clean_k.shape or region.shape != clean_t.shape[:2]:
        raise ValueError(f'shapes differ: frame t {clean_t.shape}, frame k {clean_k.shape}, '
                         f'region {region.shape}')
    if not region.any():
        return np.zeros(region.shape, bool)
    gray_t = clean_t.astype(np.float32).mean(axis=-1)
    gray_k = clean_k.astype(np.float32).mean(axis=-1)
    threshold = ratio * float(np.median(gray_t[region]))
    shadow = (gray_t < threshold) | (gray_k < threshold)
    radius = max(1, int(round(margin_px * scale)))
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    near_shadow = cv2.dilate(shadow.astype(np.uint8), kernel) > 0
    return region & ~near_shadow


def gt_flow(depth_t: np.ndarray, T_camk_camt: np.ndarray, K: np.ndarray, scale: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth flow of every pixel with depth (static scene), at the working resolution.

    Args:
        depth_t: (H0, W0) float32 ground-truth depth at full resolution (0 = sky).
        T_camk_camt: (4, 4) true camera k <- camera t.
        K: (3, 3) intrinsics of the working resolution.
        scale: Working / full resolution (the depth is sampled at the nearest pixel).

    Returns:
        ``(flow, has_depth)``: (H, W, 2) float32 and (H, W) bool.
    """
    from sparse_enhance.core.flow import depth_flow
    height0, width0 = depth_t.shape
    width, height = int(round(width0 * scale)), int(round(height0 * scale))
    if scale != 1.0:
        width, height = int(width0 * scale), int(height0 * scale)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    u0 = np.clip(np.rint((u + 0.5) / scale - 0.5), 0, width0 - 1).astype(int)
    v0 = np.clip(np.rint((v + 0.5) / scale - 0.5), 0, height0 - 1).astype(int)
    z = depth_t[v0, u0].astype(np.float64)
    has = z > 0
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    flow, ok = depth_flow(np.stack([x, y, z], -1).reshape(-1, 3), T_camk_camt, K, None)
    return flow.reshape(height, width, 2), has & ok.reshape(height, width)


def _image_flow(method: str) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    import cv2
    if method.startswith('dis_'):
        preset = {'dis_ultrafast': cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
                  'dis_fast': cv2.DISOPTICAL_FLOW_PRESET_FAST,
                  'dis_medium': cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[method]
        dis = cv2.DISOpticalFlow_create(preset)
        return lambda gray_t, gray_k: dis.calc(gray_t, gray_k, None)
    return lambda gray_t, gray_k: cv2.calcOpticalFlowFarneback(
        gray_t, gray_k, None, 0.5, 3, 15, 3, 5, 1.2, 0)


def _targets(flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the (H, W) float32 x and y each pixel's flow points at."""
    height, width = flow.shape[:2]
    return (np.arange(width, dtype=np.float32)[None, :] + flow[..., 0],
            np.arange(height, dtype=np.float32)[:, None] + flow[..., 1])


def _in_bounds(flow: np.ndarray) -> np.ndarray:
    height, width = flow.shape[:2]
    x, y = _targets(flow)
    return (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)


REFERENCE_FB_TOL_PX = 0.5     # forward-backward disagreement above this: reference unreliable


def reference_flow(gray_t: np.ndarray, gray_k: np.ndarray, *,
                   fb_tol_px: float = REFERENCE_FB_TOL_PX) -> tuple[np.ndarray, np.ndarray]:
    """Return a careful photometric flow of t -> k and where it is reliable (fwd-bwd check).

    OpenCV DIS at the medium preset down to the finest scale (``FinestScale`` 0, patch
    stride 2, variational refinement on every scale), on the clean frames, both ways. A
    pixel is reliable when the backward flow at its forward match returns to it within
    ``fb_tol_px`` (``|f_tk(p) + f_kt(p + f_tk(p))|``, the backward flow sampled bilinearly)
    and the match lands inside frame k.

    Args:
        gray_t: (H, W) uint8 grey frame t.
        gray_k: (H, W) uint8 grey frame k.
        fb_tol_px: Largest forward-backward disagreement of a reliable pixel, pixels.

    Returns:
        ``(flow, reliable)``: (H, W, 2) float32 flow of t -> k and (H, W) bool.
    """
    import cv2
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    dis.setFinestScale(0)
    dis.setPatchStride(2)
    dis.setVariationalRefinementIterations(10)
    forward = dis.calc(gray_t, gray_k, None).astype(np.float32)
    backward = dis.calc(gray_k, gray_t, None).astype(np.float32)
    x, y = _targets(forward)
    back = cv2.remap(backward, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=(np.nan, np.nan))
    disagreement = np.linalg.norm(forward + back, axis=-1)
    reliable = _in_bounds(forward) & (disagreement < fb_tol_px)   # NaN compares False
    return forward, reliable


def flow_difference(flow: np.ndarray, valid: np.ndarray, reference: np.ndarray,
                    mask: np.ndarray) -> np.ndarray:
    """Return ``|flow - reference|`` (pixels) on the pixels of ``mask`` where ``valid``.

    Args:
        flow: (H, W, 2) float flow of a row.
        valid: (H, W) bool where the row has a flow.
        reference: (H, W, 2) float reference flow.
        mask: (H, W) bool pixels to compare on (the caller includes the reference's
            reliability).

    Returns:
        (n,) float64 end-point differences, one per compared pixel.
    """
    keep = np.asarray(mask, bool) & np.asarray(valid, bool)
    diff = np.asarray(flow, np.float64)[keep] - np.asarray(reference, np.float64)[keep]
    return np.linalg.norm(diff, axis=-1)


def _other_model(drive: _Drive) -> str:
    return 'measured' if drive.velocity_model == 'nonholonomic' else 'nonholonomic'


def _ours_rows(ego: str, quick: bool, other_model: str = 'measured') -> dict:
    """Row name -> FrontEndConfig keyword arguments (confidence rows are separate)."""
    rows = {'ours': {'egomotion': ego, **REFERENCE}}
    if quick:
        return rows
    for n in (1, 3, 7):
        rows[f'ours S{n}'] = {'egomotion': ego, 'num_sweeps': n, 'block_size': 3}
    for b in (1, 5, 7):
        rows[f'ours b{b}'] = {'egomotion': ego, 'num_sweeps': 5, 'block_size': b}
    for mode in ('paper', 'velocity', 'pose'):
        if mode != ego:
            rows[f'ours ego={mode}'] = {'egomotion': mode, **REFERENCE}
    rows['ours ego=paper v0=0'] = {'egomotion': 'paper', 'initial_velocity': 'zero',
                                   **REFERENCE}
    rows['ours ego=paper v0=first'] = {'egomotion': 'paper', 'initial_velocity': 'measured',
                                       **REFERENCE}
    # The other velocity model than the drive's (see KittiDrive.velocity_model).
    rows[f'ours v {other_model}'] = {'egomotion': ego, 'velocity_model': other_model,
                                     **REFERENCE}
    # Without a velocity topic: the velocity from LiDAR odometry (core/odometry.py).
    for mode in ('velocity', 'paper'):
        rows[f'ours ego={mode} v=lidar'] = {'egomotion': mode, 'velocity_source': 'lidar',
                                            **REFERENCE}
    # The rotation from the registered LiDAR attitudes instead of the gyro.
    rows['ours rot=lidar'] = {'egomotion': ego, 'rotation_source': 'lidar', **REFERENCE}
    for mode in ('velocity', 'paper'):
        rows[f'ours ego={mode} v=lidar rot=lidar'] = {
            'egomotion': mode, 'velocity_source': 'lidar', 'rotation_source': 'lidar',
            **REFERENCE}
    # ... carrying the newest sweeps' velocities to their stamps with the accelerometer.
    for mode in ('velocity', 'paper'):
        rows[f'ours ego={mode} v=lidar carry'] = {
            'egomotion': mode, 'velocity_source': 'lidar', 'velocity_carry': True,
            **REFERENCE}
    return rows


def _run_front_end(drive: _Drive, kwargs: dict, frames: list[int], confidence: str,
                   ) -> tuple[dict, list]:
    """Run one front-end configuration; return {(t, k): FlowResult} and per-frame times."""
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    from sparse_enhance.errors import EgoMotionError
    config = FrontEndConfig(confidence=confidence,
                            **{'velocity_model': drive.velocity_model, **kwargs})
    fe = FlowFrontEnd(config, drive.K, drive.size, drive.T_cam_velo, drive.T_cam_imu)
    feed_egomotion(fe, drive)
    results, times, fed = {}, [], 0
    for t in frames:
        while fed <= t + 1:
            fe.add_sweep(int(drive.velo_ns[fed]), drive.scans[fed])
            fed += 1
        neighbours = [(int(drive.camera_ns[t + d]), drive.inputs[t + d]) for d in (-1, 1)]
        start = time.perf_counter()
        try:
            out = fe.process(int(drive.camera_ns[t]), drive.inputs[t], neighbours)
        except EgoMotionError:
            continue
        times.append((time.perf_counter() - start) * 1e3)
        for d, result in zip((-1, 1), out.results):
            results[(t, t + d)] = (result, out.sparse_depth)
    return results, times


def evaluate(path: Path, *, degrade: str = 'none', egomotion: str = 'velocity',
             frames: 'int | None' = None, quick: bool = False,
             progress: Callable[[Any], Any] = lambda it: it) -> dict:
    """Run the whole evaluation (see the module docstring).

    Args:
        path: The drive folder.
        degrade: One of DEGRADES.
        egomotion: Ego-motion of the reference and sweep/block rows.
        frames: At most this many frames t.
        quick: Fewer rows.
        progress: Wraps the row iterator (tqdm in the CLI).

    Returns:
        The JSON-ready result dict.

    Raises:
        DataError: On a bad drive. ConfigError: On too few frames.
    """
    import cv2
    from sparse_enhance.core.warp import backward_warp
    from sparse_enhance.errors import ConfigError
    drive = load_drive(path, degrade)
    n = len(drive.camera_ns)
    first = 5    # the 7-sweep row has its 7 nearest sweeps from frame 5 on
    usable = list(range(min(first, max(n - 2, 1)), n - 1))
    if frames is not None:
        usable = usable[:frames]
    if not usable:
        raise ConfigError(f'{path}: {n} frames are too few to evaluate')
    pairs = [(t, t + d) for t in usable for d in (-1, 1)]
    accs: dict[str, _Accumulator] = {}
    masks: dict[tuple[int, int], dict[str, np.ndarray]] = {}

    # The reference defines the masks of every row.
    reference, ref_times = _run_front_end(drive, {'egomotion': egomotion, **REFERENCE},
                                          usable, 'none')
    pairs = [p for p in pairs if p in reference]
    ground = {}
    for t, k in pairs:
        result, sparse = reference[(t, k)]
        valid = np.asarray(result.valid)
        if drive.gt is not None:
            static = ~_moving(drive, t)
        else:
            if t not in ground:
                block = 3 if drive.scale < 0.5 else 7
                ground[t] = ground_mask(drive.scans[t], drive.T_cam_velo, drive.K,
                                        drive.size, block)
            static = ground[t]
        masks[(t, k)] = {'valid': valid, 'static': valid & static}
        if drive.gt is None:
            if ('moving', t) not in ground:
                ground[('moving', t)] = moving_mask(drive, t)
            masks[(t, k)]['road'] = masks[(t, k)]['static']
            masks[(t, k)]['static'] = masks[(t, k)]['static'] & ~ground[('moving', t)]
            # The shadow threshold comes from the static road as the LiDAR and the pose see
            # it, before the reference flow's validity cuts it: no flow changes a threshold.
            road = ground[t] & ~ground[('moving', t)]
            # Diagnostic: the static road outside shadows (moving vehicles cast moving ones):
            # grey level above 3/4 of the static road's median in the clean frame t.
            gray = drive.clean[t].astype(np.float32).mean(axis=-1)
            level = float(np.median(gray[road])) if road.any() else 0.0
            static = masks[(t, k)]['static']
            masks[(t, k)]['static_lit'] = static & (gray > SHADOW_RATIO * level)
            masks[(t, k)]['static_sunlit'] = valid & sunlit_mask(
                drive.clean[t], drive.clean[k], road, drive.scale)
            # The photometric reference flow (clean frames) where it is reliable.
            ref_flow, ref_ok = reference_flow(*(cv2.cvtColor(drive.clean[i], cv2.COLOR_RGB2GRAY)
                                                for i in (t, k)))
            masks[(t, k)]['ref_flow'] = ref_flow
            masks[(t, k)]['sunlit_ref'] = masks[(t, k)]['static_sunlit'] & ref_ok
        if drive.gt is not None:
            flow, has = gt_flow(drive.gt.depth(t), _true_pose(drive, t, k), drive.K,
                                drive.scale)
            masks[(t, k)]['points'] = (sparse > 0) & static & has
            masks[(t, k)]['gt_flow'] = flow
            masks[(t, k)]['gt_valid'] = has
            masks[(t, k)]['static'] &= has

    def score(name: str, flow: np.ndarray, valid: np.ndarray, t: int, k: int,
              confidence: 'np.ndarray | None' = None) -> None:
        acc = accs.setdefault(name, _Accumulator())
        clean_t = drive.clean[t].astype(np.float32)
        clean_k = drive.clean[k]
        warped, ok = backward_warp(clean_k, flow, valid)
        image = np.where(ok[..., None], warped, clean_k).astype(np.float32)
        if confidence is not None:
            c = confidence[..., None]
            image = c * image + (1.0 - c) * clean_k.astype(np.float32)
        error = image - clean_t
        m = masks[(t, k)]
        acc.add_psnr('valid', error, m['valid'])
        acc.add_psnr('static', error, m['static'])
        for extra in ('road', 'static_lit', 'static_sunlit'):
            if extra in m:
                acc.add_psnr(extra, error, m[extra])
        if confidence is not None:
            sure = confidence >= 0.5
            acc.add_psnr('valid_confident', error, m['valid'] & sure)
            acc.add_psnr('static_confident', error, m['static'] & sure)
            plain = (np.where(ok[..., None], warped, clean_k).astype(np.float32) - clean_t)
            acc.add_psnr('valid_confident_without', plain, m['valid'] & sure)
            acc.extra.setdefault('_kept', []).append(
                float((m['valid'] & sure).sum()) / max(int(m['valid'].sum()), 1))
        acc.coverage.append(float(np.mean(ok)))
        if 'ref_flow' in m:
            acc.epe.setdefault('refdiff_sunlit', []).append(
                flow_difference(flow, ok, m['ref_flow'], m['sunlit_ref']))
        if 'gt_flow' in m:
            epe = np.linalg.norm(flow - m['gt_flow'], axis=-1)
            for mask_name in ('points', 'static'):
                acc.epe.setdefault(mask_name, []).append(epe[m[mask_name] & ok])

    rows = _ours_rows(egomotion, quick, _other_model(drive))
    cached = {'ours': (reference, ref_times)}
    for name, kwargs in progress(list(rows.items())):
        results, times = cached.get(name) or _run_front_end(drive, kwargs, usable, 'none')
        for t, k in pairs:
            if (t, k) in results:
                result = results[(t, k)][0]
                score(name, np.asarray(result.flow), np.asarray(result.valid), t, k)
        accs[name].times_ms = times
    for cue in ('sweeps', 'photometric', 'both'):
        name = f'ours +conf={cue}'
        results, times = _run_front_end(drive, {'egomotion': egomotion, **REFERENCE}, usable,
                                        cue)
        for t, k in pairs:
            result = results[(t, k)][0]
            score(name, np.asarray(result.flow), np.asarray(result.valid), t, k,
                  np.asarray(result.confidence))
        accs[name].times_ms = times
    methods = ['dis_ultrafast'] if quick else ['dis_ultrafast', 'dis_fast', 'dis_medium',
                                               'farneback']
    gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in drive.inputs]
    for method in progress(methods):
        flow_fn = _image_flow(method)
        per_frame: dict[int, float] = {}
        for t, k in pairs:
            start = time.perf_counter()
            flow = flow_fn(gray[t], gray[k]).astype(np.float32)
            valid = _in_bounds(flow)
            backward_warp(drive.inputs[k], flow, valid)
            per_frame[t] = per_frame.get(t, 0.0) + (time.perf_counter() - start) * 1e3
            score(method, flow, valid, t, k)
        accs[method].times_ms = list(per_frame.values())
    for t, k in pairs:
        zero = np.zeros(drive.clean[t].shape[:2] + (2,), np.float32)
        score('no warp', zero, np.ones(zero.shape[:2], bool), t, k)
    if drive.gt is not None:
        # The ceiling of this protocol: even the true flow leaves occlusions, disocclusions
        # and bilinear resampling in the warp error.
        for t, k in pairs:
            score('ground-truth flow', masks[(t, k)]['gt_flow'], masks[(t, k)]['gt_valid'],
                  t, k)

    table = {}
    for name, acc in accs.items():
        summary = acc.summary()
        kept = summary.pop('_kept', None)
        if kept:
            summary['confident_fraction_of_valid'] = float(np.mean(kept))
        table[name] = summary
    mask_stats = {name: float(np.mean([masks[p][name].mean() for p in pairs]))
                  for name in ('valid', 'static', 'road', 'static_lit', 'static_sunlit',
                               'sunlit_ref', 'points')
                  if name in masks[pairs[0]]}
    return {'data': str(path), 'synthetic': drive.synthetic, 'degrade': degrade,
            'egomotion_reference': egomotion, 'velocity_model': drive.velocity_model,
            'size': list(drive.size),
            'frames_t': usable, 'pairs': len(pairs), 'imu_rate_hz': _rate(drive.imu_ns),
            'mask_fraction_of_image': mask_stats, 'rows': table,
            'egomotion_errors': egomotion_errors(drive), 'warnings': drive.warnings}


def _rate(stamps: np.ndarray) -> float:
    return float(1e9 / np.median(np.diff(stamps))) if len(stamps) > 1 else 0.0


def _moving(drive: _Drive, t: int) -> np.ndarray:
    import cv2
    mask = drive.gt.moving_mask(t)
    width, height = drive.size
    if mask.shape != (height, width):
        # A pixel of the working resolution is moving if any of its full-res pixels is.
        mask = cv2.resize(mask.astype(np.uint8)[:height * 4, :width * 4], (width, height),
                          interpolation=cv2.INTER_AREA) > 0
    return mask


def _true_pose(drive: _Drive, t: int, k: int) -> np.ndarray:
    from sparse_enhance.core.geometry import invert_transform
    poses = drive.gt.poses_cam2
    return invert_transform(poses[k]) @ poses[t]


def write_figure(path: Path, drive_path: Path, degrade: str, egomotion: str) -> None:
    """Write a Fig. 3-like PNG: (a) one sweep, (b) five sweeps, (c) b = 1 warp, (d) b = 5.

    Args:
        path: Output PNG.
        drive_path: The drive.
        degrade: Degradation (sets the resolution).
        egomotion: Ego-motion mode.
    """
    import cv2
    from sparse_enhance.core.warp import backward_warp
    drive = load_drive(drive_path, degrade)
    n = len(drive.camera_ns)
    t = min(max(n // 2, 5), n - 2)
    panels = []
    for sweeps, block, title in ((1, 1, '(a) one sweep projected'),
                                 (5, 1, '(b) five merged sweeps'),
                                 (5, 1, '(c) warped t+1, no blocks'),
                                 (5, 5, '(d) warped t+1, 5x5 blocks')):
        results, _ = _run_front_end(drive, {'egomotion': egomotion, 'num_sweeps': sweeps,
                                            'block_size': block}, [t], 'none')
        result, sparse = results[(t, t + 1)]
        image = drive.clean[t].copy()
        if title.startswith(('(a)', '(b)')):
            image[sparse > 0] = (255, 0, 0)
        else:
            image, _ = backward_warp(drive.clean[t + 1], np.asarray(result.flow),
                                     np.asarray(result.valid))
        panel = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        if panel.shape[1] < 600:
            panel = cv2.resize(panel, None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
        cv2.rectangle(panel, (0, 0), (460, 42), (0, 0, 0), -1)
        cv2.putText(panel, title, (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2)
        panels.append(panel)
    grid = np.vstack([np.hstack(panels[:2]), np.hstack(panels[2:])])
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), grid)


_LEGEND_REAL = (
    'masks (the same pixels for every row): valid = where ours (5 sweeps, b 3) has a flow;',
    '  road = valid on the LiDAR road plane; static = road minus the surroundings of',
    '  LiDAR-detected moving vehicles; lit = static minus the shadowed pixels of frame t;',
    f'  sunlit = static minus every pixel within {SHADOW_MARGIN_PX:.0f} px (full resolution) '
    'of a shadow in frame t or k',
    f'  (shadow: grey < {SHADOW_RATIO:.2f} x the median grey of static in t). Why: the '
    "traffic's shadows move over",
    '  the road and no static-scene warp can follow them; sunlit keeps the road pixels whose',
    '  appearance only the camera motion changes.',
    'd ref = median |flow - reference flow| (px) on sunlit where the reference (DIS medium to',
    f'  the finest scale, variational refinement, clean frames) passes a {REFERENCE_FB_TOL_PX} px '
    'forward-backward check.')


def format_table(result: dict) -> str:
    """Render the rows as a text table."""
    synthetic = result['synthetic']
    road = any('psnr_road' in row for row in result['rows'].values())
    width = max(24, *(len(name) for name in result['rows']))
    head = f'{"row":{width}s} {"PSNR valid":>10s} {"static":>8s} {"cover":>6s} {"ms/frame":>9s}'
    if road:
        head += f' {"road":>8s} {"lit":>8s} {"sunlit":>8s} {"d ref":>6s}'
    if synthetic:
        head += f' {"EPE pts":>8s} {"EPE stat":>8s}'
    lines = [head]
    for name, row in result['rows'].items():
        def fmt(value: 'float | None', spec: str = '10.2f') -> str:
            if value is None:
                return format('-', '>' + spec.split('.')[0] + 's')
            return format(value, spec)
        line = (f'{name:{width}s} {fmt(row.get("psnr_valid"))} '
                f'{fmt(row.get("psnr_static"), "8.2f")} {fmt(row.get("coverage"), "6.3f")} '
                f'{fmt(row.get("time_ms_median"), "9.2f")}')
        if road:
            line += (f' {fmt(row.get("psnr_road"), "8.2f")}'
                     f' {fmt(row.get("psnr_static_lit"), "8.2f")}'
                     f' {fmt(row.get("psnr_static_sunlit"), "8.2f")}'
                     f' {fmt(row.get("epe_refdiff_sunlit_median"), "6.3f")}')
        if synthetic:
            line += (f' {fmt(row.get("epe_points_median"), "8.3f")}'
                     f' {fmt(row.get("epe_static_median"), "8.3f")}')
        if 'psnr_valid_confident' in row:
            line += (f'  conf>=.5: {row["psnr_valid_confident"]:.2f} dB vs '
                     f'{row["psnr_valid_confident_without"]:.2f} without blend, keeps '
                     f'{row["confident_fraction_of_valid"]:.2f}')
        lines.append(line)
    if road:
        lines.extend(_LEGEND_REAL)
    lines.append(f'velocity model of the ours rows: {result["velocity_model"]} '
                 '(KittiDrive.velocity_model)')
    lines.append('ego-motion error vs ' + ('ground truth' if synthetic else 'OXTS pose')
                 + f' (IMU at {result["imu_rate_hz"]:.0f} Hz), per frame pair span:')
    for mode, spans in result['egomotion_errors'].items():
        for span, e in spans.items():
            if e['pairs']:
                lines.append(f'  {mode:22s} span {span}: rot {e["rot_deg_median"]:.3f} deg '
                             f'(max {e["rot_deg_max"]:.3f}), trans {e["trans_m_median"]:.3f} m '
                             f'(max {e["trans_m_max"]:.3f}) = {e["trans_pct_median"]:.1f}% of '
                             f'{e["distance_m_median"]:.2f} m')
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Run flow-eval from parsed arguments."""
    from tqdm import tqdm
    result = evaluate(args.data, degrade=args.degrade, egomotion=args.egomotion,
                      frames=args.frames, quick=args.quick,
                      progress=lambda it: tqdm(it, desc='flow-eval', leave=False))
    print(f'{result["data"]}: {result["pairs"]} frame pairs, degrade={result["degrade"]}, '
          f'{result["size"][0]}x{result["size"][1]}; masks (fraction of the image): '
          + ', '.join(f'{k} {v:.3f}' for k, v in result['mask_fraction_of_image'].items()))
    print(format_table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=_json_default) + '\n')
    if args.figure:
        write_figure(args.figure, args.data, args.degrade, args.egomotion)
    return 0


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, float) and math.isinf(value):
        return None
    raise TypeError(f'not JSON serialisable: {type(value)}')
