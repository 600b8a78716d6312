"""Photometric refinement of the ego-motion between frame t and a temporal frame k.

The depth flow of drive 0052 differs from a photometric reference mostly by one offset over
the whole image per frame pair (docs/results.md, ``d ref``): a rotation error of a few
hundredths of a degree, which a 10 Hz gyro cannot avoid. This stage fits that error where
it shows, in the images: a small rotation ``omega`` of camera k (and optionally a scale of the
translation) that makes frame k, sampled where the merged LiDAR points land in it, match
frame t at those points. The model, per point i with camera-t coordinates ``X_i`` and
pixel ``p_i`` in frame t::

    X_k,i = R(omega) (R_kt X_i + (1 + s) t_kt),   p_k,i = pi(X_k,i)
    I_k(p_k,i) = alpha I_t(p_i) + beta

solved by Gauss-Newton with Huber weights (occlusions and moving points are outliers) on
grey images smoothed (and for large frames halved) once per frame. ``R(omega)`` is the
rotation vector's exponential; the corrected ego-motion is
``T_camk_camt' = [R(omega) | 0] @ [R_kt | (1 + s) t_kt]``.

numpy, OpenCV and a numba kernel; :class:`~sparse_enhance.core.frontend.FlowFrontEnd` runs it
between the Eq. 1 flow and the warp (``FrontEndConfig.refine``).
"""

from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numba
import numpy as np

from sparse_enhance.config import REFINE_MODES
from sparse_enhance.core.geometry import rotation_exp
#: Frames wider than this are halved before the fit (the error is a fraction of a pixel at
#: full size either way; halving quarters the smoothing and sampling cost).
HALVE_ABOVE_WIDTH = 2000
#: Points nearer than this to camera k leave the fit, m.
MIN_DEPTH_M = 0.1


@dataclass(frozen=True)
class RefineImage:
    """One frame as the fit samples it.

    Attributes:
        gray: (h, w) float32 smoothed grey level (0..255).
        scale: Size of ``gray`` over the frame's (1, or 0.5 for frames wider than
            ``HALVE_ABOVE_WIDTH``).
    """

    gray: np.ndarray
    scale: float


@dataclass(frozen=True)
class RefineFit:
    """The outcome of one fit.

    Attributes:
        T_camk_camt: (4, 4) float64 refined ego-motion (the given one if not ``accepted``).
        omega_rad: (3,) rotation vector of camera k's correction, rad (the one fitted, also
            when it was not taken).
        scale: Translation scale correction s (0 in rotation mode).
        points: Points the fit used.
        cost_before: Robust cost (mean Huber loss, grey levels^2) with the given ego-motion.
        cost_after: Robust cost with the refined one.
        accepted: The refinement lowered the cost, stayed within the limits and had enough
            points.
    """

    T_camk_camt: np.ndarray
    omega_rad: np.ndarray
    scale: float
    points: int
    cost_before: float
    cost_after: float
    accepted: bool


def prepare_image(image: np.ndarray, *, sigma_px: float = 1.0) -> RefineImage:
    """Return the smoothed grey level of a frame (what the fit samples).

    Args:
        image: (H, W, 3) RGB or (H, W, 4) RGBA uint8 (or float) frame, or (H, W) grey.
        sigma_px: Gaussian smoothing at the working size, px (noise and aliasing; a wider
            basin).

    Returns:
        The :class:`RefineImage`.
    """
    if image.dtype not in (np.uint8, np.uint16, np.float32):
        image = image.astype(np.float32)     # what cvtColor takes
    if image.ndim == 3:
        code = cv2.COLOR_RGBA2GRAY if image.shape[2] == 4 else cv2.COLOR_RGB2GRAY
        gray = cv2.cvtColor(image, code)
    else:
        gray = image
    gray = gray.astype(np.float32)
    scale = 1.0
    if gray.shape[1] > HALVE_ABOVE_WIDTH:
        scale = 0.5
        gray = cv2.resize(gray, (gray.shape[1] // 2, gray.shape[0] // 2),
                          interpolation=cv2.INTER_AREA)
    if sigma_px > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), sigma_px)
    return RefineImage(np.ascontiguousarray(gray), scale)


def sample(image: RefineImage, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return the bilinear interpolant of a frame and its derivatives at frame pixels.

    The derivatives are those of the bilinear patch the sample falls in (per frame pixel);
    outside the image the border is replicated.

    Args:
        image: The :class:`RefineImage`.
        u: (N,) frame pixel columns (pixel centres at integers).
        v: (N,) frame pixel rows.

    Returns:
        (N, 3) float64 grey level, d/du, d/dv.
    """
    u = np.ascontiguousarray(u, np.float64).ravel()
    v = np.ascontiguousarray(v, np.float64).ravel()
    out = np.empty((u.size, 3))
    _sample_kernel(image.gray, float(image.scale), u, v, out)
    return out


@numba.njit(cache=True, nogil=True)
def _sample_kernel(gray, scale, u, v, out):  # pragma: no cover (compiled)
    for i in range(u.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _bilinear(gray, scale, u[i], v[i])


@numba.njit(cache=True, nogil=True, inline='always')
def _bilinear(gray, scale, u, v):  # pragma: no cover (compiled)
    height, width = gray.shape
    # Pixel centres: frame pixel p <-> working pixel (p + 0.5) * s - 0.5.
    su = min(max((u + 0.5) * scale - 0.5, 0.0), width - 1.0)
    sv = min(max((v + 0.5) * scale - 0.5, 0.0), height - 1.0)
    u0 = min(int(np.floor(su)), width - 2)
    v0 = min(int(np.floor(sv)), height - 2)
    fu, fv = su - u0, sv - v0
    i00, i01 = gray[v0, u0], gray[v0, u0 + 1]
    i10, i11 = gray[v0 + 1, u0], gray[v0 + 1, u0 + 1]
    top = i00 + fu * (i01 - i00)
    bottom = i10 + fu * (i11 - i10)
    d_u = ((1.0 - fv) * (i01 - i00) + fv * (i11 - i10)) * scale
    d_v = ((1.0 - fu) * (i10 - i00) + fu * (i11 - i01)) * scale
    return top + fv * (bottom - top), d_u, d_v


def select_points(rows: np.ndarray, valid: 'np.ndarray | None', image_t: RefineImage,
                  max_points: int) -> np.ndarray:
    """Return the indices of the valid points with the strongest grey gradient in frame t.

    Args:
        rows: (5, M) float32 rows x, y, z (camera t, m), u, v (frame t pixels).
        valid: (M,) bool: the point's flow lands in frame k; None: every point.
        image_t: Frame t's :class:`RefineImage`.
        max_points: At most this many.

    Returns:
        (N,) int64 indices into the points.
    """
    # At most a few times max_points are looked at (strided), at their nearest working
    # pixel, for the cost.
    index = np.arange(rows.shape[1]) if valid is None else np.flatnonzero(valid)
    index = index[::max(1, index.size // (4 * max_points))]
    if index.size == 0 or min(image_t.gray.shape) < 3:
        return index[:0]
    gray = image_t.gray
    height, width = gray.shape
    col = np.clip(np.rint((rows[3, index] + 0.5) * image_t.scale - 0.5).astype(np.intp), 1,
                  width - 2)
    row = np.clip(np.rint((rows[4, index] + 0.5) * image_t.scale - 0.5).astype(np.intp), 1,
                  height - 2)
    strength = (np.abs(gray[row, col + 1] - gray[row, col - 1])
                + np.abs(gray[row + 1, col] - gray[row - 1, col]))
    if index.size > max_points:
        keep = np.argpartition(strength, index.size - max_points)[index.size - max_points:]
        index = index[keep]
        strength = strength[keep]
    return index[strength > 0]


class _Problem(NamedTuple):
    """One fit's fixed data: the points, frame t's grey levels at them, frame k, bounds."""

    X_t: np.ndarray          # (N, 3) float64 camera-t points
    target: np.ndarray       # (N,) float64 frame t's grey level at each point
    gray: np.ndarray         # frame k's grey level
    scale: float             # frame k's working scale
    K: np.ndarray
    bounds: tuple[float, float, float, float]   # u_lo, u_hi, v_lo, v_hi in frame k


def normal_equations_reference(problem: _Problem, R: np.ndarray, t: np.ndarray,
                               t_rot: np.ndarray, gain: float, bias: float, delta: float,
                               with_scale: bool
                               ) -> tuple[np.ndarray, np.ndarray, float, int, np.ndarray]:
    """Return the Gauss-Newton normal equations of the photometric fit (numpy reference).

    Args:
        problem: The fit's fixed data.
        R: (3, 3) camera k <- camera t rotation at the current estimate.
        t: (3,) translation at the current estimate, m.
        t_rot: (3,) ``R(omega) t_kt``: the translation the scale multiplies, m.
        gain: alpha of the brightness model.
        bias: beta of the brightness model.
        delta: Huber threshold, grey levels (<= 0: the residuals only).
        with_scale: Also the translation scale's column.

    Returns:
        H (P, P), g (P,) with the step solving ``H step = -g`` (P = 5 or 6: omega, [s],
        alpha, beta), the mean Huber loss, the points counted, and every point's residual
        (NaN where it leaves frame k).
    """
    n_params = 6 if with_scale else 5
    X = problem.X_t @ R.T + t
    z = X[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        u = problem.K[0, 0] * X[:, 0] / z + problem.K[0, 2]
        v = problem.K[1, 1] * X[:, 1] / z + problem.K[1, 2]
    u_lo, u_hi, v_lo, v_hi = problem.bounds
    inside = (z > MIN_DEPTH_M) & (u >= u_lo) & (u <= u_hi) & (v >= v_lo) & (v <= v_hi)
    got = sample(RefineImage(problem.gray, problem.scale), u[inside], v[inside])
    residual = np.full(len(z), np.nan)
    r = got[:, 0] - gain * problem.target[inside] - bias
    residual[inside] = r
    H, g = np.zeros((n_params, n_params)), np.zeros(n_params)
    if delta <= 0 or not inside.any():
        return H, g, 0.0, int(inside.sum()), residual
    a = np.abs(r)
    weight = np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-12))
    loss = np.where(a <= delta, 0.5 * a * a, delta * (a - 0.5 * delta))
    x, y, zi = X[inside, 0], X[inside, 1], z[inside]
    xn, yn = x / zi, y / zi
    fx, fy = problem.K[0, 0], problem.K[1, 1]
    # X' = X + omega x X: d(pi)/d(omega) at X, depth-free (the rotational flow field).
    ju = [-fx * xn * yn, fx * (1 + xn * xn), -fx * yn]
    jv = [-fy * (1 + yn * yn), fy * xn * yn, fy * xn]
    if with_scale:
        ju.append(fx * (t_rot[0] - xn * t_rot[2]) / zi)
        jv.append(fy * (t_rot[1] - yn * t_rot[2]) / zi)
    A = np.empty((len(r), n_params))
    A[:, :n_params - 2] = got[:, 1:2] * np.stack(ju, axis=1) + got[:, 2:3] * np.stack(jv, axis=1)
    A[:, -2] = -problem.target[inside]
    A[:, -1] = -1.0
    Aw = A * weight[:, None]
    return A.T @ Aw, Aw.T @ r, float(loss.sum()) / len(r), len(r), residual


def normal_equations(problem: _Problem, R: np.ndarray, t: np.ndarray, t_rot: np.ndarray,
                     gain: float, bias: float, delta: float, with_scale: bool
                     ) -> tuple[np.ndarray, np.ndarray, float, int, np.ndarray]:
    """:func:`normal_equations_reference` as the runtime computes it (a numba kernel)."""
    n_params = 6 if with_scale else 5
    H, g = np.zeros((n_params, n_params)), np.zeros(n_params)
    residual = np.empty(len(problem.target))
    K = problem.K
    loss, count = _normal_kernel(problem.gray, float(problem.scale), problem.X_t,
                                 problem.target, np.ascontiguousarray(R, np.float64),
                                 np.ascontiguousarray(t, np.float64),
                                 np.ascontiguousarray(t_rot, np.float64), K[0, 0], K[1, 1],
                                 K[0, 2], K[1, 2], *problem.bounds, float(gain), float(bias),
                                 float(delta), with_scale, MIN_DEPTH_M, H, g, residual)
    return H, g, (loss / count if count else 0.0), count, residual


@numba.njit(cache=True, nogil=True)
def _normal_kernel(gray, scale, X_t, target, R, t, t_rot, fx, fy, cx, cy, u_lo, u_hi, v_lo,
                   v_hi, gain, bias, delta, with_scale, min_depth, H, g,
                   residual):  # pragma: no cover (compiled)
    n_params = H.shape[0]
    a = np.empty(n_params)
    loss_sum = 0.0
    count = 0
    for i in range(X_t.shape[0]):
        x = R[0, 0] * X_t[i, 0] + R[0, 1] * X_t[i, 1] + R[0, 2] * X_t[i, 2] + t[0]
        y = R[1, 0] * X_t[i, 0] + R[1, 1] * X_t[i, 1] + R[1, 2] * X_t[i, 2] + t[1]
        z = R[2, 0] * X_t[i, 0] + R[2, 1] * X_t[i, 1] + R[2, 2] * X_t[i, 2] + t[2]
        residual[i] = np.nan
        if not z > min_depth:
            continue
        xn, yn = x / z, y / z
        u, v = fx * xn + cx, fy * yn + cy
        if not (u >= u_lo and u <= u_hi and v >= v_lo and v <= v_hi):
            continue
        value, gu, gv = _bilinear(gray, scale, u, v)
        r = value - gain * target[i] - bias
        residual[i] = r
        count += 1
        if delta <= 0.0:
            continue
        ar = abs(r)
        if ar <= delta:
            weight = 1.0
            loss_sum += 0.5 * ar * ar
        else:
            weight = delta / ar
            loss_sum += delta * (ar - 0.5 * delta)
        a[0] = gu * (-fx * xn * yn) + gv * (-fy * (1.0 + yn * yn))
        a[1] = gu * (fx * (1.0 + xn * xn)) + gv * (fy * xn * yn)
        a[2] = gu * (-fx * yn) + gv * (fy * xn)
        if with_scale:
            a[3] = (gu * fx * (t_rot[0] - xn * t_rot[2])
                    + gv * fy * (t_rot[1] - yn * t_rot[2])) / z
        a[n_params - 2] = -target[i]
        a[n_params - 1] = -1.0
        for p in range(n_params):
            g[p] += weight * a[p] * r
            for q in range(p, n_params):
                H[p, q] += weight * a[p] * a[q]
    for p in range(n_params):
        for q in range(p):
            H[p, q] = H[q, p]
    return loss_sum, count


def refine_egomotion(image_t: RefineImage, image_k: RefineImage, rows: np.ndarray,
                     valid: np.ndarray, T_camk_camt: np.ndarray, K: np.ndarray,
                     size: tuple[int, int], *, with_scale: bool = False,
                     max_points: int = 1500, min_points: int = 200, iterations: int = 4,
                     max_rotation_rad: float = 0.01, max_scale: float = 0.3,
                     margin_px: float = 2.0, huber_k: float = 0.5,
                     candidates: 'np.ndarray | None' = None, kernel: bool = True
                     ) -> RefineFit:
    """Fit the rotation (and translation scale) error of ``T_camk_camt`` photometrically.

    Args:
        image_t: Frame t (:func:`prepare_image`).
        image_k: Frame k.
        rows: (5, M) float32 rows x, y, z (camera t, m), u, v (frame t pixels) of the merged
            points.
        valid: (M,) bool: the point's Eq. 1 flow lands in frame k.
        T_camk_camt: (4, 4) float64 camera k <- camera t, the ego-motion to refine.
        K: (3, 3) intrinsics of both frames (frame pixels).
        size: (width, height) of the frames.
        with_scale: Also fit the scale of the translation.
        max_points: Points the fit uses at most (the most textured).
        min_points: Fewer usable points: no refinement.
        iterations: Gauss-Newton iterations.
        max_rotation_rad: A larger correction is refused (a wrong minimum).
        max_scale: A larger translation scale correction is refused.
        margin_px: Points that land nearer the border of frame k are left out.
        huber_k: Huber threshold in robust standard deviations of the first residuals.
        candidates: Indices from :func:`select_points` over every point of frame t (one
            selection for all its frames k); the fit takes the valid ones, at most
            ``max_points``. None: selects from the valid points itself.
        kernel: The numba normal equations (False: the numpy reference; the same fit).

    Returns:
        The :class:`RefineFit`; its ``T_camk_camt`` is the given one unless ``accepted``.
    """
    T = np.asarray(T_camk_camt, np.float64)
    if candidates is None:
        index = select_points(rows, valid, image_t, max_points)
    else:
        index = candidates[valid[candidates]][:max_points]
    refused = RefineFit(T, np.zeros(3), 0.0, int(index.size), float('nan'), float('nan'),
                        False)
    if index.size < min_points or min(image_k.gray.shape) < 2:
        return refused
    width, height = size
    problem = _Problem(np.ascontiguousarray(rows[:3, index].T, np.float64),
                       sample(image_t, rows[3, index], rows[4, index])[:, 0].copy(),
                       image_k.gray, image_k.scale, np.asarray(K, np.float64),
                       (margin_px, width - 1 - margin_px, margin_px, height - 1 - margin_px))
    solve = normal_equations if kernel else normal_equations_reference
    R_kt, t_kt = T[:3, :3], T[:3, 3]
    n_motion = 4 if with_scale else 3
    params = np.zeros(n_motion + 2)     # omega (3), [s], alpha - 1, beta
    delta, cost_before, cost = 0.0, None, float('nan')
    for iteration in range(iterations + 1):
        R_omega = rotation_exp(params[:3])
        scale = params[3] if with_scale else 0.0
        args = (R_omega @ R_kt, R_omega @ ((1.0 + scale) * t_kt), R_omega @ t_kt,
                1.0 + params[-2], params[-1])
        if cost_before is None:
            # The Huber threshold from the first residuals (MAD), kept for every iteration
            # so that the costs compare.
            residual = solve(problem, *args, 0.0, with_scale)[4]
            residual = residual[np.isfinite(residual)]
            if residual.size < min_points:
                return refused
            mad = np.median(np.abs(residual - np.median(residual)))
            delta = max(huber_k * 1.4826 * mad, 1.0)
        H, g, cost, count, _ = solve(problem, *args, delta, with_scale)
        if count < min_points:
            return refused
        if cost_before is None:
            cost_before = cost
        if iteration == iterations:
            break
        # A light damping keeps the brightness and the poorly seen axes well posed.
        H[np.diag_indices_from(H)] *= 1.0 + 1e-6
        H[np.diag_indices_from(H)] += 1e-9 * np.trace(H)
        try:
            params = params + np.linalg.solve(H, -g)
        except np.linalg.LinAlgError:
            return refused       # nothing to fit on (no texture where the points are)
    omega = params[:3]
    scale = float(params[3]) if with_scale else 0.0
    accepted = bool(cost < cost_before and np.linalg.norm(omega) <= max_rotation_rad
                    and abs(scale) <= max_scale and np.all(np.isfinite(params)))
    if not accepted:
        return RefineFit(T, omega, scale, int(index.size), cost_before, cost, False)
    R = rotation_exp(omega)
    T_out = np.eye(4)
    T_out[:3, :3] = R @ R_kt
    T_out[:3, 3] = R @ ((1.0 + scale) * t_kt)
    return RefineFit(T_out, omega, scale, int(index.size), cost_before, cost, True)


__all__ = ['HALVE_ABOVE_WIDTH', 'MIN_DEPTH_M', 'normal_equations',
           'normal_equations_reference', 'prepare_image', 'refine_egomotion', 'REFINE_MODES',
           'RefineFit', 'RefineImage', 'sample', 'select_points']
