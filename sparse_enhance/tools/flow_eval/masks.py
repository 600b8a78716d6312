"""The pixel masks every row is scored on, the same for every row.

``valid``, ``static``, ``road``, ``static_lit``, ``static_sunlit``, ``sunlit_ref``, ``points``
(defined in :mod:`sparse_enhance.tools.flow_eval`) come from the LiDAR, the pose source and the
clean frames only, never from an evaluated flow.
"""

import numpy as np

from sparse_enhance.tools.flow_eval.drive import Drive
from sparse_enhance.tools.flow_eval.reference import gt_flow, reference_flow

GROUND_BAND_M = (-2.3, -1.2)      # below the Velodyne (1.73 m above the road on KITTI)
GROUND_TOL_M = 0.2
SHADOW_RATIO = 0.75           # shadow: grey below this fraction of the static road's median
SHADOW_MARGIN_PX = 12.0       # exclusion radius around a shadow, pixels at full resolution

PairMasks = dict[str, np.ndarray]


def pair_masks(drive: Drive, reference: dict, pairs: list[tuple[int, int]]
               ) -> dict[tuple[int, int], PairMasks]:
    """Return the masks of every frame pair, from the reference configuration's flow validity.

    Args:
        drive: The drive.
        reference: ``{(t, k): (FlowResult, sparse depth)}`` of the reference configuration.
        pairs: The evaluated ``(t, k)`` pairs, each in ``reference``.

    Returns:
        ``{(t, k): {mask name: (H, W) bool}}``; synthetic drives add the ground-truth flow
        (``gt_flow`` (H, W, 2), ``gt_valid``), real drives the photometric reference flow
        (``ref_flow`` (H, W, 2)).
    """
    masks = {}
    lidar_masks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for t, k in pairs:
        result, sparse = reference[(t, k)]
        valid = np.asarray(result.valid)
        if drive.gt is not None:
            masks[(t, k)] = _synthetic_masks(drive, t, k, valid, sparse)
        else:
            if t not in lidar_masks:
                block = 3 if drive.scale < 0.5 else 7
                lidar_masks[t] = (ground_mask(drive.scans[t], drive.T_cam_velo, drive.K,
                                              drive.size, block), moving_mask(drive, t))
            masks[(t, k)] = _real_masks(drive, t, k, valid, *lidar_masks[t])
    return masks


def _synthetic_masks(drive: Drive, t: int, k: int, valid: np.ndarray, sparse: np.ndarray
                     ) -> PairMasks:
    static = ~_moving(drive, t)
    masks = {'valid': valid, 'static': valid & static}
    flow, has = gt_flow(drive.gt.depth(t), _true_pose(drive, t, k), drive.K, drive.scale)
    masks['points'] = (sparse > 0) & static & has
    masks['gt_flow'] = flow
    masks['gt_valid'] = has
    masks['static'] &= has
    return masks


def _real_masks(drive: Drive, t: int, k: int, valid: np.ndarray, ground: np.ndarray,
                moving: np.ndarray) -> PairMasks:
    import cv2
    road_valid = valid & ground
    static = road_valid & ~moving
    # The shadow threshold comes from the static road as the LiDAR and the pose see
    # it, before the reference flow's validity cuts it: no flow changes a threshold.
    road = ground & ~moving
    # Diagnostic: the static road outside shadows (moving vehicles cast moving ones):
    # grey level above 3/4 of the static road's median in the clean frame t.
    gray = drive.clean[t].astype(np.float32).mean(axis=-1)
    level = float(np.median(gray[road])) if road.any() else 0.0
    sunlit = valid & sunlit_mask(drive.clean[t], drive.clean[k], road, drive.scale)
    # The photometric reference flow (clean frames) where it is reliable.
    ref_flow, ref_ok = reference_flow(*(cv2.cvtColor(drive.clean[i], cv2.COLOR_RGB2GRAY)
                                        for i in (t, k)))
    return {'valid': valid, 'static': static, 'road': road_valid,
            'static_lit': static & (gray > SHADOW_RATIO * level), 'static_sunlit': sunlit,
            'ref_flow': ref_flow, 'sunlit_ref': sunlit & ref_ok}


def _moving(drive: Drive, t: int) -> np.ndarray:
    import cv2
    mask = drive.gt.moving_mask(t)
    width, height = drive.size
    if mask.shape != (height, width):
        # A pixel of the working resolution is moving if any of its full-res pixels is.
        mask = cv2.resize(mask.astype(np.uint8)[:height * 4, :width * 4], (width, height),
                          interpolation=cv2.INTER_AREA) > 0
    return mask


def _true_pose(drive: Drive, t: int, k: int) -> np.ndarray:
    from sparse_enhance.core.geometry import invert_transform
    poses = drive.gt.poses_cam2
    return invert_transform(poses[k]) @ poses[t]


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


def moving_mask(drive: Drive, t: int, *, span: int = 2, radius_m: float = 0.25,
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
