"""The fill's inverse depth searched along epipolar lines: moving traffic and cells without LiDAR.

The depth flow is static-world: each LiDAR point moves with the ego-motion alone. Drive 0052 is
a traffic jam, and the trucks and cars beside and ahead of the car move (slowly, so the LiDAR
odometry does not flag most of their points): their LiDAR flow misses by pixels, the
confidence drops, and the networks and the feedback take nothing from the temporal frames
there, where an image flow (the DIS-flow variant) follows them. The fill (core/fill.py) has
the same blind spot above the LiDAR band, where its ``'rotation'`` mode takes every pixel as
infinitely far (an overpass, the box of a truck beside the car).

With the ego-motion known, a pixel's flow has one unknown, its inverse depth rho: Eq. 1,
``p_k ~ K (R K^-1 p_t + t rho)``, moves it along its epipolar line. A vehicle that drives
along the lane, parallel to the camera's own translation, moves along the same lines (its
motion only scales the translation), so one rho per pixel also fits it: an effective inverse
depth, negative for a vehicle that outruns the camera. So each coarse cell tries every rho of
:data:`SEARCH_RHO` on both temporal frames at once (a plane sweep: the absolute difference of
frame t's and frame k's box means over the cell, summed over the frames and aggregated over
:data:`SEARCH_WINDOW` x :data:`SEARCH_WINDOW` cells), refines the best between its neighbours
with a parabola, and takes it where its cost is below :data:`SEARCH_GAIN` times the cost of
the cell's own inverse depth (the LiDAR's, or the fill's). :func:`search_fill` does that on a
:data:`SEARCH_SCALE`-pixel grid and hands the fill every pixel of a cell the search took:
LiDAR pixels there are filled with the searched flow instead (``refill``), with the fill's
own confidence (at most ``fill_confidence`` times its photometric agreement). A
one-dimensional search per cell with a known direction: a few milliseconds a frame, against
the two-dimensional search of an optical flow. At a standstill the ego-motion has no
translation and the epipolar lines say nothing; the search then runs along a virtual
translation along the direction of travel (:func:`standstill_transforms`), which the traffic
of the lane follows while the car waits. Measured in docs/results.md (sixteenth and
seventeenth sessions). No ROS.
"""

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from sparse_enhance.core.fill import (coarse_inverse_depth, dense_inverse_depth, FILL_SCALE,
                                      propagate_inverse_depth)

#: Inverse depths tried, 1/m: -0.1 (traffic that outruns the camera) to 0.4 (2.5 m), in steps
#: of 0.025.
SEARCH_RHO = tuple(float(r) for r in np.round(np.arange(-0.1, 0.40001, 0.025), 4))
#: The search's cell, pixels (twice the fill's: a quarter of the cells, within 0.05 dB).
SEARCH_SCALE = 8
#: Cells per side the photometric cost is summed over.
SEARCH_WINDOW = 3
#: A cell takes the searched inverse depth where its cost is below this share of its own's.
SEARCH_GAIN = 0.9
#: ... and at least this much below it (grey levels, summed over the temporal frames): ties
#: of a flat or well-fitted cell stay with its own.
SEARCH_MARGIN = 0.5
#: A standstill: no temporal frame moves any image corner by this much (pixels) over the
#: hypotheses. A car at a standstill has no parallax to search; the traffic around it moves.
SEARCH_MIN_PARALLAX = 1.0
#: At a standstill the search runs along the lines of a virtual translation of this many
#: metres per frame of time offset along the car's direction of travel (the camera's optical
#: axis when it has none): traffic driving along the lane moves along those lines, and the
#: hypotheses then span 2.5 % of a vehicle's distance a frame towards the focus of expansion
#: to 10 % away from it.
STANDSTILL_STEP_M = 0.25
#: Cost of a hypothesis whose point leaves frame k or falls behind it (grey levels).
_OUTSIDE = 64.0


def epipolar_inverse_depth(gray_t: np.ndarray, frames: 'list[tuple[np.ndarray, np.ndarray]]',
                           K: np.ndarray, own: np.ndarray, *,
                           rhos: 'tuple[float, ...]' = SEARCH_RHO,
                           window: int = SEARCH_WINDOW,
                           gain: float = SEARCH_GAIN,
                           margin: 'float | None' = None) -> tuple[np.ndarray, np.ndarray]:
    """Search each coarse cell's inverse depth along its epipolar lines (a plane sweep).

    The grid is ``own``'s: (h, w) cells over the (H, W) image, cell (i, j) centred on
    ``((j + 0.5) W / w - 0.5, (i + 0.5) H / h - 0.5)``. Both images are box-averaged over one
    cell (``cv2.blur``, uint8) and sampled bilinearly: frame t at the cell centre, frame k at
    the centre's point under each hypothesis.

    Args:
        gray_t: (H, W) uint8 grey frame t.
        frames: ``(gray_k, T_camk_camt)`` per temporal frame: (H, W) uint8 grey frame k, (4, 4)
            float64 ego-motion (frame t points into frame k).
        K: (3, 3) float64 intrinsics of the (H, W) images.
        own: (h, w) float32 each cell's own inverse depth (1/m), the one to beat.
        rhos: Inverse depths tried, 1/m, ascending and evenly spaced (>= 3).
        window: Cells per side of the cost's aggregation (odd).
        gain: Share of the own inverse depth's cost the best hypothesis must be below.

    Returns:
        ``(rho, taken)``: (h, w) float32 the best inverse depth of each cell (refined between
        the hypotheses) and (h, w) bool the cells where it beats ``own``.

    Raises:
        ValueError: On shapes or settings that do not fit.
    """
    gray_t = np.ascontiguousarray(gray_t)
    if gray_t.ndim != 2 or gray_t.dtype != np.uint8:
        raise ValueError(f'gray_t must be an (H, W) uint8 image, got {gray_t.shape} '
                         f'{gray_t.dtype}')
    if window % 2 != 1 or window < 1 or len(rhos) < 3:
        raise ValueError('the window must be odd and the search needs >= 3 hypotheses')
    steps = np.diff(np.asarray(rhos, np.float64))
    if not np.allclose(steps, steps[0]) or steps[0] <= 0:
        raise ValueError('rhos must ascend in even steps')
    height, width = gray_t.shape
    own = np.ascontiguousarray(own, np.float32)
    hc, wc = own.shape
    if not 1 <= hc <= height or not 1 <= wc <= width:
        raise ValueError(f'a grid of {wc}x{hc} cells does not fit a {width}x{height} image')
    cell_w, cell_h = width / wc, height / hc
    box = (max(int(round(cell_w)), 1), max(int(round(cell_h)), 1))
    # cv2.blur's window of an even size is centred half a pixel up-left of its pixel.
    shift = ((box[0] + 1) % 2 * 0.5, (box[1] + 1) % 2 * 0.5)
    boxed_t = cv2.blur(gray_t, box, borderType=cv2.BORDER_REPLICATE)
    n = len(rhos)
    # Hypotheses 0..n-1, then the cell's own inverse depth: one (n + 1)-channel image.
    cost = np.zeros((hc, wc, n + 1), np.float32)
    K = np.asarray(K, np.float64)
    K_inv = np.linalg.inv(K)
    for gray_k, T in frames:
        gray_k = np.ascontiguousarray(gray_k)
        if gray_k.shape != gray_t.shape or gray_k.dtype != np.uint8:
            raise ValueError(f'frame k {gray_k.shape} {gray_k.dtype} is not like frame t')
        T = np.asarray(T, np.float64)
        boxed_k = cv2.blur(gray_k, box, borderType=cv2.BORDER_REPLICATE)
        _cost_kernel(boxed_t, boxed_k, own, np.asarray(rhos, np.float64),
                     K @ T[:3, :3] @ K_inv, K @ T[:3, 3], cell_w, cell_h, shift[0], shift[1],
                     _OUTSIDE, cost)
    if window > 1:
        cost = cv2.blur(cost, (window, window), borderType=cv2.BORDER_REFLECT).reshape(
            hc, wc, n + 1)
    best = np.argmin(cost[..., :n], axis=2)
    low = np.take_along_axis(cost, np.maximum(best - 1, 0)[..., None], 2)[..., 0]
    mid = np.take_along_axis(cost, best[..., None], 2)[..., 0]
    high = np.take_along_axis(cost, np.minimum(best + 1, n - 1)[..., None], 2)[..., 0]
    # The vertex of the parabola through the best hypothesis and its neighbours.
    curvature = low - 2 * mid + high
    interior = (best > 0) & (best < n - 1) & (curvature > 1e-6)
    offset = np.where(interior, 0.5 * (low - high) / np.where(interior, curvature, 1.0), 0.0)
    rho = np.asarray(rhos, np.float32)[best] + np.clip(offset, -0.5, 0.5) * np.float32(steps[0])
    margin = SEARCH_MARGIN if margin is None else margin
    return rho.astype(np.float32), mid < np.float32(gain) * cost[..., n] - np.float32(margin)


@numba.njit(cache=True, nogil=True)
def _cost_kernel(boxed_t, boxed_k, own, rhos, H, e, cell_w, cell_h, shift_x, shift_y,
                 outside, cost):  # pragma: no cover (compiled)
    # Per cell and hypothesis (the last: the cell's own rho), add |frame t's box mean at the
    # cell centre - frame k's at the centre's epipolar point| to the cost.
    height, width = boxed_k.shape
    hc, wc = own.shape
    n = rhos.shape[0]
    for i in range(hc):
        v = (i + 0.5) * cell_h - 0.5
        for j in range(wc):
            u = (j + 0.5) * cell_w - 0.5
            target = _bilinear(boxed_t, u + shift_x, v + shift_y)
            a0 = H[0, 0] * u + H[0, 1] * v + H[0, 2]
            a1 = H[1, 0] * u + H[1, 1] * v + H[1, 2]
            a2 = H[2, 0] * u + H[2, 1] * v + H[2, 2]
            for h in range(n + 1):
                rho = rhos[h] if h < n else np.float64(own[i, j])
                z = a2 + e[2] * rho
                if z <= 1e-6:
                    cost[i, j, h] += outside
                    continue
                x = (a0 + e[0] * rho) / z + shift_x
                y = (a1 + e[1] * rho) / z + shift_y
                if not (0.0 <= x <= width - 1 and 0.0 <= y <= height - 1):
                    cost[i, j, h] += outside
                    continue
                cost[i, j, h] += abs(_bilinear(boxed_k, x, y) - target)


@numba.njit(cache=True, nogil=True, inline='always')
def _bilinear(image, x, y):  # pragma: no cover (compiled)
    # Bilinear sample of a uint8 image at (x, y) inside [0, W - 1] x [0, H - 1].
    height, width = image.shape
    x = min(max(x, 0.0), width - 1.0)
    y = min(max(y, 0.0), height - 1.0)
    x0 = min(int(x), width - 2)
    y0 = min(int(y), height - 2)
    fx = x - x0
    fy = y - y0
    top = image[y0, x0] + fx * (np.float64(image[y0, x0 + 1]) - image[y0, x0])
    bottom = image[y0 + 1, x0] + fx * (np.float64(image[y0 + 1, x0 + 1]) - image[y0 + 1, x0])
    return top + fy * (bottom - top)


@dataclass(frozen=True)
class SearchedFill:
    """The fill's coarse inverse depth with the search's cells, and the pixels it refills.

    Attributes:
        dense: (h, w) float32 inverse depth on the fill's grid (1/m): ``densify``'s ``dense``.
        refill: (H, W) bool LiDAR pixels of the cells the search took: left out of the LiDAR
            mask (:meth:`lidar_mask`) and of the depth (``depth``), so that densify fills them.
        depth: (H, W) float32 the blocked depth, 0 on ``refill``: ``FillInput.depth``.
        taken: Share of the search's cells that took the searched inverse depth.
        transforms: Per temporal frame (in the order given) the (4, 4) ego-motion ``dense``
            belongs to: the frame's own, or at a standstill its virtual translation
            (:func:`standstill_transforms`); the fill's Eq. 1 takes these.
        standstill: Whether the search ran along a standstill's virtual translation.
    """

    dense: np.ndarray
    refill: np.ndarray
    depth: np.ndarray
    taken: float
    transforms: tuple = ()
    standstill: bool = False

    def lidar_mask(self, valid: np.ndarray) -> np.ndarray:
        """Return a temporal frame's LiDAR mask without the refilled pixels (a new array)."""
        return np.logical_and(valid, ~self.refill)


def parallax(T_camk_camt: np.ndarray, K: np.ndarray, size: tuple[int, int],
             rhos: 'tuple[float, ...]' = SEARCH_RHO) -> float:
    """Return how far the search's hypotheses move an image corner in frame k, at most (px).

    Eq. 1 at the four corners for the first and the last inverse depth of ``rhos``: 0 without
    a translation (a car at a standstill, or a pure rotation).
    """
    width, height = size
    T = np.asarray(T_camk_camt, np.float64)
    K = np.asarray(K, np.float64)
    corners = np.array([[0.0, 0.0, 1.0], [width - 1.0, 0.0, 1.0], [0.0, height - 1.0, 1.0],
                        [width - 1.0, height - 1.0, 1.0]]).T
    base = K @ T[:3, :3] @ np.linalg.inv(K) @ corners
    shift = (K @ T[:3, 3])[:, None]
    ends = [base + shift * rho for rho in (rhos[0], rhos[-1])]
    if any((p[2] <= 1e-6).any() for p in ends):
        return float('inf')     # a corner behind camera k: it moves, a lot
    a, b = (p[:2] / p[2] for p in ends)
    return float(np.hypot(*(a - b)).max())


def standstill_transforms(transforms: 'list[np.ndarray]', offsets: 'list[int]', *,
                          step: float = STANDSTILL_STEP_M) -> tuple[list[np.ndarray], float]:
    """Return the temporal frames' ego-motions with a virtual translation, and the rho scale.

    Frame k's translation gains ``step`` metres per frame of time offset along the direction of
    travel ``u`` (unit; that of ``sum_k offset_k t_k``, or the camera's optical axis without
    one: ``(0, 0, -1)`` in ``T_camk_camt``, points come nearer a camera that drives forward).
    Where each ``t_k = offset_k a u`` (a car creeping straight), a static point of inverse
    depth rho then lands where it did with inverse depth ``rho a / (a + step)``: the returned
    scale (its mean over the frames; 0 at a dead stop).

    Args:
        transforms: (4, 4) ``T_camk_camt`` of each temporal frame.
        offsets: Each frame's time offset from frame t, in frames (non-zero).

    Returns:
        ``(virtual transforms, scale)``.
    """
    Ts = [np.asarray(T, np.float64) for T in transforms]
    travel = sum(o * T[:3, 3] for o, T in zip(offsets, Ts))
    norm = float(np.linalg.norm(travel))
    u = travel / norm if norm > 1e-9 else np.array([0.0, 0.0, -1.0])
    speed = float(np.mean([T[:3, 3] @ u / o for o, T in zip(offsets, Ts)]))
    virtual = []
    for o, T in zip(offsets, Ts):
        out = T.copy()
        out[:3, 3] = T[:3, 3] + step * o * u
        virtual.append(out)
    return virtual, max(speed, 0.0) / (max(speed, 0.0) + step)


def _gray(image: np.ndarray) -> np.ndarray:
    """Return a uint8 RGB frame's grey image (a grey image as it is)."""
    if image.ndim == 3:
        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(image)


def search_fill(depth: np.ndarray, image_t: np.ndarray,
                frames: 'list[tuple[np.ndarray, np.ndarray]]', K: np.ndarray, mode: str, *,
                offsets: 'list[int] | None' = None, scale: int = FILL_SCALE,
                search_scale: int = SEARCH_SCALE, gain: float = SEARCH_GAIN,
                window: int = SEARCH_WINDOW) -> SearchedFill:
    """Return the fill's inverse depth (core.fill), searched along epipolar lines where it pays.

    The fill's coarse inverse depth (:func:`~sparse_enhance.core.fill.dense_inverse_depth`
    at ``scale``) is computed as always; the search runs on a ``search_scale`` grid against
    the same propagation there (the LiDAR's cell means, the fill's elsewhere), and the cells it
    takes (nearest-upsampled to the fill's grid) get the searched inverse depth.

    Where no temporal frame has :data:`SEARCH_MIN_PARALLAX` (a standstill, a creep), the
    epipolar lines say nothing; with ``offsets`` the search then runs along the lines of
    :func:`standstill_transforms`' virtual translation instead (traffic that drives along the
    lane while the car stands moves along them), and ``dense`` and ``transforms`` are in that
    virtual geometry (the static world's flows unchanged, exactly so for a straight creep);
    without ``offsets`` it is skipped.

    Args:
        depth: (H, W) float32 blocked depth of frame t, m, 0 where no block covers a pixel.
        image_t: (H, W, 3) uint8 RGB frame t (as degraded as the input), or its grey image.
        frames: ``(image_k, T_camk_camt)`` of each temporal frame (RGB or grey, as frame t).
        K: (3, 3) float64 intrinsics of the images.
        mode: The fill's propagation, ``'rotation'`` or ``'column'``.
        scale: The fill's cell, pixels.
        search_scale: The search's cell, pixels.
        gain: See :func:`epipolar_inverse_depth`.
        window: See :func:`epipolar_inverse_depth`.
        offsets: Each temporal frame's time offset from frame t, in frames (as ``frames``):
            the directions of a standstill's virtual translation.

    Returns:
        The :class:`SearchedFill`.
    """
    depth = np.ascontiguousarray(depth, np.float32)
    dense = dense_inverse_depth(depth, scale, mode)
    height, width = depth.shape
    transforms = [np.asarray(T, np.float64) for _, T in frames]
    rho_scale = 1.0
    standstill = max((parallax(T, K, (width, height)) for T in transforms), default=0.0) \
        < SEARCH_MIN_PARALLAX
    if standstill:
        if offsets is None or not frames:
            return SearchedFill(dense, np.zeros((height, width), bool), depth, 0.0,
                                tuple(transforms), True)
        transforms, rho_scale = standstill_transforms(transforms, list(offsets))
        dense = (dense * np.float32(rho_scale)).astype(np.float32)
    rho, known = coarse_inverse_depth(depth, search_scale)
    own = propagate_inverse_depth(rho, known, mode) * np.float32(rho_scale)
    grays = [(_gray(image_k), T) for (image_k, _), T in zip(frames, transforms)]
    best, taken = epipolar_inverse_depth(_gray(image_t), grays, K, own, gain=gain,
                                         window=window)
    hc, wc = dense.shape
    take = cv2.resize(taken.view(np.uint8), (wc, hc), interpolation=cv2.INTER_NEAREST) > 0
    searched = cv2.resize(best, (wc, hc), interpolation=cv2.INTER_NEAREST)
    dense = np.where(take, searched, dense).astype(np.float32)
    pixels = cv2.resize(take.view(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST)
    refill = (pixels > 0) & (depth > 0)
    return SearchedFill(dense, refill, np.where(refill, np.float32(0.0), depth),
                        float(taken.mean()), tuple(transforms), standstill)
