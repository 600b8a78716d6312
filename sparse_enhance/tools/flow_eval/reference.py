"""Reference flows: a synthetic drive's ground truth, a careful photometric flow of a real one."""

import numpy as np


REFERENCE_FB_TOL_PX = 0.5     # forward-backward disagreement above this: reference unreliable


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


def _targets(flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the (H, W) float32 x and y each pixel's flow points at."""
    height, width = flow.shape[:2]
    return (np.arange(width, dtype=np.float32)[None, :] + flow[..., 0],
            np.arange(height, dtype=np.float32)[:, None] + flow[..., 1])


def in_bounds(flow: np.ndarray) -> np.ndarray:
    """Return (H, W) bool: where the (H, W, 2) flow points inside the image."""
    height, width = flow.shape[:2]
    x, y = _targets(flow)
    return (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)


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
    reliable = in_bounds(forward) & (disagreement < fb_tol_px)   # NaN compares False
    return forward, reliable
