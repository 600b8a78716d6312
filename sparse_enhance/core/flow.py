"""Flow from depth and ego-motion (the paper's Eq. 1) and a per-pixel flow confidence.

Eq. 1: for a point P in camera frame t, ``p_t = K P`` and ``p_k = K T_camk_camt P`` (both
dehomogenised); its flow is ``p_k - p_t``. No pixel content takes part.

Eq. 1 assumes a static scene; moving objects get wrong flows. Two cues flag them:

* :func:`sweep_confidence` (geometry): registered sweeps that disagree in depth with the
  sweep nearest to frame t, on a coarse grid. A moving object leaves its older points where
  it was; a static surface registers onto itself.
* :func:`photometric_confidence` (image): the warped frame k against frame t at a coarse
  scale, where noise, blur and low resolution matter little.

:func:`point_flow` is the runtime's Eq. 1 (a numba kernel on the rows the front-end projects);
:func:`depth_flow` is its plain reference.
"""

import cv2
import numba
import numpy as np

from sparse_enhance.core.area import area_means, masked_gray_means


def depth_flow(points_cam_t: np.ndarray, T_camk_camt: np.ndarray, K: np.ndarray,
               size: 'tuple[int, int] | None' = None, *, min_depth_m: float = 0.1
               ) -> tuple[np.ndarray, np.ndarray]:
    """Per-point flow from frame t to frame k (Eq. 1).

    Args:
        points_cam_t: (M, 3) float points in camera frame t (in front of camera t), m.
        T_camk_camt: (4, 4) float64 camera k <- camera t (the ego-motion).
        K: (3, 3) float64 intrinsics.
        size: (width, height); if given, points whose image in frame k falls outside it are
            marked invalid.
        min_depth_m: Points nearer than this to camera k are marked invalid.

    Returns:
        ``(flow, valid)``: (M, 2) float32 flow (dx, dy) in pixels, (M,) bool validity (in
        front of cameras t and k, and inside frame k if ``size`` is given). Invalid flows
        are 0.
    """
    P = np.asarray(points_cam_t)
    R = T_camk_camt[:3, :3].astype(P.dtype)
    t = T_camk_camt[:3, 3].astype(P.dtype)
    Q = P @ R.T + t
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    zt = P[:, 2]
    zk = Q[:, 2]
    valid = (zk > min_depth_m) & (zt > 0)
    zk_safe = np.where(valid, zk, 1.0)
    zt_safe = np.where(valid, zt, 1.0)
    flow = np.empty((len(P), 2), np.float32)
    # p_k - p_t with the principal point cancelled: fewer operations, same value.
    flow[:, 0] = fx * (Q[:, 0] / zk_safe - P[:, 0] / zt_safe)
    flow[:, 1] = fy * (Q[:, 1] / zk_safe - P[:, 1] / zt_safe)
    if size is not None:
        width, height = size
        uk = fx * Q[:, 0] / zk_safe + cx
        vk = fy * Q[:, 1] / zk_safe + cy
        valid &= (uk >= -0.5) & (uk < width - 0.5) & (vk >= -0.5) & (vk < height - 0.5)
    flow[~valid] = 0.0
    return flow, valid


def point_flow(rows: np.ndarray, T_camk_camt: np.ndarray, K: np.ndarray,
               size: tuple[int, int], min_depth_m: float, out: np.ndarray) -> np.ndarray:
    """Eq. 1 for points whose projection (u, v) in frame t is known (fast, float32).

    The plain reference is :func:`depth_flow`; this computes the same flow in float32,
    ``q = R P + t`` row by row, ``u_k = (q_x * (1 / max(q_z, min_depth_m))) * fx + cx`` and
    the flow ``u_k - u``, likewise for v.

    Args:
        rows: (5, M) float32 rows x, y, z (camera frame t, m) and u, v (pixel coordinates in
            frame t), e.g. :attr:`~sparse_enhance.core.projection.ProjectedPoints.rows`.
        T_camk_camt: (4, 4) float64 camera k <- camera t.
        K: (3, 3) float64 intrinsics.
        size: (width, height) of frame k.
        min_depth_m: Points nearer than this to camera k are invalid.
        out: (M, 2) C-contiguous float32 receiving the flow (dx, dy), 0 where invalid.

    Returns:
        (M,) bool validity: in front of camera k and inside its image.
    """
    R = np.ascontiguousarray(T_camk_camt[:3, :3], np.float32)
    t = np.ascontiguousarray(T_camk_camt[:3, 3], np.float32)
    width, height = size
    valid = np.empty(rows.shape[1], np.bool_)
    f32 = np.float32
    _point_flow_kernel(rows, R, t, f32(K[0, 0]), f32(K[1, 1]), f32(K[0, 2]), f32(K[1, 2]),
                       f32(min_depth_m), f32(width - 0.5), f32(height - 0.5), out, valid)
    return valid


@numba.njit(cache=True, nogil=True)
def _point_flow_kernel(rows, R, t, fx, fy, cx, cy, min_z, u_end, v_end, out,
                       valid):  # pragma: no cover (compiled)
    zero, one, half = np.float32(0.0), np.float32(1.0), np.float32(0.5)
    for i in range(rows.shape[1]):
        x, y, z = rows[0, i], rows[1, i], rows[2, i]
        qz = x * R[2, 0] + y * R[2, 1] + z * R[2, 2] + t[2]
        ok = qz > min_z
        # Invalid points get a finite stand-in depth (their flow is zeroed below); NaN stays.
        if qz < min_z:
            qz = min_z
        inv_z = one / qz
        uk = (x * R[0, 0] + y * R[0, 1] + z * R[0, 2] + t[0]) * inv_z * fx + cx
        vk = (x * R[1, 0] + y * R[1, 1] + z * R[1, 2] + t[1]) * inv_z * fy + cy
        ok = ok and uk >= -half and uk < u_end and vk >= -half and vk < v_end
        # Multiply by the mask, then + 0 turns -0.0 into 0.0 (as the reference's zeros).
        keep = one if ok else zero
        out[i, 0] = (uk - rows[3, i]) * keep + zero
        out[i, 1] = (vk - rows[4, i]) * keep + zero
        valid[i] = ok


def sweep_confidence(uv: np.ndarray, depth: np.ndarray, sweep_id: np.ndarray,
                     reference_sweep: int, size: tuple[int, int], *, cell: int = 8,
                     rel_tol: float = 0.05, abs_tol_m: float = 0.2) -> np.ndarray:
    """Confidence from the agreement of registered sweeps, per coarse cell.

    In each ``cell x cell`` cell the nearest depth of every sweep is compared with the one of
    the reference sweep (the sweep nearest to frame t). With ``r`` the largest disagreement
    divided by ``abs_tol_m + rel_tol * depth``, the cell's confidence is ``clip(2 - r, 0, 1)``:
    1 up to the tolerance, 0 at twice it. Cells the reference sweep does not see keep 1.

    Args:
        uv: (M, 2) float pixel coordinates in frame t of the merged points.
        depth: (M,) float depth in frame t, m.
        sweep_id: (M,) int sweep number of each point (small non-negative ints).
        reference_sweep: The sweep id to compare the others with.
        size: (width, height).
        cell: Cell size in pixels.
        rel_tol: Relative depth tolerance.
        abs_tol_m: Absolute depth tolerance, m.

    Returns:
        (H, W) float32 confidence in [0, 1].
    """
    width, height = size
    cw, ch = -(-width // cell), -(-height // cell)
    if len(depth) == 0:
        return np.ones((height, width), np.float32)
    cells = (np.floor(uv[:, 1] + 0.5).astype(np.int64) // cell).clip(0, ch - 1) * cw \
        + (np.floor(uv[:, 0] + 0.5).astype(np.int64) // cell).clip(0, cw - 1)
    # The reference sweep may have no point in view (a cloud of NaNs): it sees no cell then.
    sweeps = max(int(sweep_id.max()), int(reference_sweep)) + 1
    nearest = np.full(sweeps * cw * ch, np.inf, np.float32)
    np.minimum.at(nearest, sweep_id.astype(np.int64) * (cw * ch) + cells,
                  depth.astype(np.float32))
    nearest = nearest.reshape(sweeps, ch, cw)
    seen = np.isfinite(nearest)
    nearest[~seen] = 0.0
    reference = nearest[reference_sweep]
    both = seen & seen[reference_sweep]
    tolerance = abs_tol_m + rel_tol * reference
    ratio = (np.abs(nearest - reference) * both / tolerance).max(axis=0)
    confidence = np.clip(2.0 - ratio, 0.0, 1.0).astype(np.float32)
    return cv2.resize(confidence, (cw * cell, ch * cell),
                      interpolation=cv2.INTER_NEAREST)[:height, :width]


def photometric_confidence(image_t: np.ndarray, warped_k: np.ndarray, mask: np.ndarray, *,
                           scale: int = 4, sigma: float = 0.08,
                           masked: bool = True) -> np.ndarray:
    """Confidence from the photometric agreement of frame t and warped frame k, coarsely.

    Both frames are averaged over ``scale x scale`` pixels (``INTER_AREA``; invalid pixels
    are left out of the average), their grey levels compared and the absolute difference
    smoothed over 3x3 coarse pixels: ``confidence = exp(-(diff / sigma)^2)``.

    Args:
        image_t: (H, W, 3) or (H, W) uint8 frame t (as degraded as the input is; RGBA also
            taken), its uint8 grey (``cv2.COLOR_RGB2GRAY``) or its :func:`gray_float` (either
            computed once for several temporal frames).
        warped_k: Same shape, frame k warped onto frame t (RGBA also taken).
        mask: (H, W) bool validity of the warp (a 0/1 uint8 image also taken).
        scale: Averaging size in pixels.
        sigma: Tolerated difference in grey level, as a fraction of 255.
        masked: Zero the confidence where ``mask`` is False; without it those pixels hold
            arbitrary values (one full-resolution pass less for a caller that copies only
            the masked pixels).

    Returns:
        (H, W) float32 confidence in [0, 1] (0 where ``mask`` is False if ``masked``).
    """
    height, width = mask.shape
    # bool -> uint8 through a contiguous copy: the mask is often a strided view, and numpy's
    # strided bool -> float cast is several times slower.
    weight_u8 = np.ascontiguousarray(mask, np.uint8 if mask.dtype == np.uint8 else np.bool_
                                     ).view(np.uint8)
    small = (max(width // scale, 1), max(height // scale, 1))
    # The cell means of the weight and of both weighted grey images (core.area: what one
    # INTER_AREA resize of the three planes gives, without building them).
    if image_t.dtype == warped_k.dtype == np.uint8 and warped_k.ndim == 3:
        gray_t = image_t if image_t.ndim == 2 else cv2.cvtColor(image_t, cv2.COLOR_RGB2GRAY)
        means = masked_gray_means(gray_t, cv2.cvtColor(warped_k, cv2.COLOR_RGB2GRAY),
                                  weight_u8, small)
        weight = None
    else:
        weight = weight_u8.astype(np.float32)
        means = area_means(cv2.merge([weight, gray_float(image_t) * weight,
                                      gray_float(warped_k) * weight]), small)
    w, mean_t, mean_k = means[..., 0], means[..., 1], means[..., 2]
    diff = np.abs(mean_t - mean_k) / np.maximum(w, 1e-3)
    diff = cv2.blur(diff, (3, 3))
    confidence = np.exp(-(diff / (sigma * 255.0)) ** 2)
    confidence = cv2.resize(confidence, (width, height), interpolation=cv2.INTER_LINEAR)
    if masked:
        # Confidences are >= 0, so multiplying by the mask zeroes exactly the invalid pixels.
        np.multiply(confidence, weight if weight is not None else weight_u8, out=confidence)
    return confidence.astype(np.float32, copy=False)


def gray_float(image: np.ndarray) -> np.ndarray:
    """Return the (H, W) float32 grey levels of an RGB(A) or grey image.

    Args:
        image: (H, W, 3|4) RGB(A) or (H, W) grey image; a float32 grey input is returned as
            is (no copy), so :func:`photometric_confidence` can reuse one frame t's grey.

    Returns:
        (H, W) float32 grey levels.
    """
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return image.astype(np.float32, copy=False)


def flow_confidence(*, geometric: 'np.ndarray | None' = None,
                    photometric: 'np.ndarray | None' = None,
                    valid: 'np.ndarray | None' = None) -> np.ndarray:
    """Combine confidence cues (product) and zero it where the flow is invalid.

    Args:
        geometric: (H, W) float32 from :func:`sweep_confidence`, or None.
        photometric: (H, W) float32 from :func:`photometric_confidence`, or None.
        valid: (H, W) bool flow validity, or None.

    Returns:
        (H, W) float32 confidence in [0, 1]; all ones (on valid pixels) without cues.

    Raises:
        ValueError: If no input gives the image shape.
    """
    parts = [c for c in (geometric, photometric) if c is not None]
    if not parts:
        if valid is None:
            raise ValueError('flow_confidence needs at least one input')
        return valid.astype(np.float32)
    if len(parts) == 1:
        confidence = parts[0].astype(np.float32, copy=True)
    else:
        # The first product allocates the result: no copy pass of the first cue.
        confidence = np.multiply(parts[0], parts[1], dtype=np.float32)
    for part in parts[2:]:
        confidence *= part
    if valid is not None:
        confidence *= valid
    return confidence
