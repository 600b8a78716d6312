"""Dense fill of the depth flow where no LiDAR block covers a pixel.

The blocked depth of :class:`~sparse_enhance.core.frontend.FlowResult` covers only the LiDAR
band (on KITTI about half of the image: the HDL-64 sees nothing above ~2 degrees up). This
module gives the uncovered pixels a flow from a propagated depth, computed at a coarse
resolution (``1/scale``) and bilinearly upsampled:

1. the blocked depth is averaged per ``scale x scale`` cell and inverted (rho = 1 / z);
2. empty cells take the inverse depth of the nearest covered cell in their column, searched
   upwards from below and, above the band, the topmost one (``'column'``), or are set to
   rho = 0, infinite depth (``'rotation'``, the pure-rotation homography ``K R K^-1``);
   columns without any point get rho = 0 in both;
3. Eq. 1 in inverse depth, ``p_k ~ K (R K^-1 p_t + t rho)``, gives the flow of every cell.

Filled pixels are flagged by their own mask, so a caller can give them a lower confidence than
the LiDAR pixels and a network can tell the two apart. No ROS.

:func:`fill_flow` is the plain reference (``cv2.resize`` of the coarse flow and mask);
:func:`densify`, what the Enhancer and the training samples run, upsamples them in numba
kernels that give the same values bit for bit (OpenCV's bilinear coefficients and order of
operations) and only where a pixel is filled, then warps with ``cv2.remap``.
"""

from dataclasses import dataclass
import functools

import cv2
import numba
import numpy as np

from sparse_enhance.core.area import depth_means
from sparse_enhance.core.flow import photometric_confidence
from sparse_enhance.core.warp import check_sample_out

FILL_MODES = ('none', 'rotation', 'column')
#: Coarse cell of the fill, pixels (densify's default; the shipped weights were trained so).
FILL_SCALE = 4


@dataclass(frozen=True)
class FilledFlow:
    """The fill of one temporal frame k (all on frame t's pixel grid).

    Attributes:
        flow: (H, W, 2) float32 (dx, dy) of the filled pixels, 0 elsewhere.
        mask: (H, W) bool, true on pixels without a LiDAR block whose filled flow lands
            inside frame k.
    """

    flow: np.ndarray
    mask: np.ndarray


def coarse_size(size: tuple[int, int], scale: int) -> tuple[int, int]:
    """Return the (width, height) of the coarse grid of an image: ceil(size / scale)."""
    return -(-int(size[0]) // scale), -(-int(size[1]) // scale)


def coarse_inverse_depth(depth: np.ndarray, scale: int) -> tuple[np.ndarray, np.ndarray]:
    """Average a blocked depth image over coarse cells as inverse depth.

    The grid has :func:`coarse_size` cells; a cell covers ``H / h`` x ``W / w`` pixels (area
    averaging, ``cv2.INTER_AREA``), so cell (i, j) is centred on the image point
    ``((j + 0.5) W / w - 0.5, (i + 0.5) H / h - 0.5)``.

    Args:
        depth: (H, W) float32 depth in frame t, m, 0 where no point covers the pixel.
        scale: About how many pixels a cell spans (>= 1).

    Returns:
        ``(rho, known)``: (h, w) float32 inverse of the mean depth of the covered pixels of
        each cell (1/m, 0 where none) and bool, true where a cell has a covered pixel.
    """
    height, width = depth.shape
    wc, hc = coarse_size((width, height), scale)
    # Cell means of depth * covered and of covered (core.area, as two INTER_AREA resizes):
    # the covered pixels' mean depth, whose inverse is the cell's (no full-resolution pass).
    mean_depth, share = depth_means(np.asarray(depth, np.float32), (wc, hc))
    known = (share > 0) & (mean_depth > 0)
    rho = np.divide(share, mean_depth, out=np.zeros_like(share), where=known)
    return rho, known


def propagate_inverse_depth(rho: np.ndarray, known: np.ndarray, mode: str) -> np.ndarray:
    """Fill the unknown cells of a coarse inverse-depth map.

    Args:
        rho: (h, w) float32 inverse depth, 1/m (ignored where not ``known``).
        known: (h, w) bool.
        mode: ``'column'``: an unknown cell takes the nearest known cell below it in its
            column, or above the topmost known cell that cell's value (vertical structures
            and the road continue); ``'rotation'``: unknown cells inside or below a column's
            known span take the nearest known cell above them (holes of the band), cells
            above the band get 0 (infinitely far).  Columns with no known cell get 0 in both.

    Returns:
        (h, w) float32 inverse depth, 1/m, equal to ``rho`` where ``known``.

    Raises:
        ValueError: Unknown mode.
    """
    if mode not in ('rotation', 'column'):
        raise ValueError(f"mode must be 'rotation' or 'column', got {mode!r}")
    h = rho.shape[0]
    rows = np.arange(h, dtype=np.int32)[:, None]
    # Nearest known row at or above each cell (-1: none), and at or below (h: none).
    above = np.maximum.accumulate(np.where(known, rows, np.int32(-1)), axis=0)
    if mode == 'column':
        below = np.minimum.accumulate(np.where(known, rows, np.int32(h))[::-1], axis=0)[::-1]
        source = np.where(below < h, below, above)
        has = source >= 0
    else:
        source = above
        has = source >= 0
    picked = np.take_along_axis(rho, np.maximum(source, 0), axis=0)
    out = np.where(known, rho, np.where(has, picked, np.float32(0.0)))
    return out.astype(np.float32, copy=False)


def inverse_depth_flow(rho: np.ndarray, T_camk_camt: np.ndarray, K: np.ndarray,
                       cell: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Flow of every pixel of an inverse-depth map (Eq. 1 with rho = 1 / z).

    Pixel (i, j) of the map stands for the image point ``((j + 0.5) * cw - 0.5,
    (i + 0.5) * ch - 0.5)``, the centre of a ``cw x ch`` cell (cell = (1, 1): the pixel).

    Args:
        rho: (h, w) float32 inverse depth in frame t, 1/m (0: infinitely far).
        T_camk_camt: (4, 4) float64 pose, maps frame t points into frame k.
        K: (3, 3) float64 intrinsics of the full-resolution image.
        cell: (cw, ch) cell size of the map in image pixels.

    Returns:
        (h, w, 2) float32 flow (dx, dy) in image pixels; points behind camera k get a flow
        that sends them outside any image (1e6 px).
    """
    h, w = rho.shape
    u = ((np.arange(w, dtype=np.float64) + 0.5) * cell[0] - 0.5)[None, :]
    v = ((np.arange(h, dtype=np.float64) + 0.5) * cell[1] - 0.5)[:, None]
    T = np.asarray(T_camk_camt, np.float64)
    K = np.asarray(K, np.float64)
    H = K @ T[:3, :3] @ np.linalg.inv(K)
    e = K @ T[:3, 3]
    r = rho.astype(np.float64)
    x = H[0, 0] * u + H[0, 1] * v + H[0, 2] + e[0] * r
    y = H[1, 0] * u + H[1, 1] * v + H[1, 2] + e[1] * r
    z = H[2, 0] * u + H[2, 1] * v + H[2, 2] + e[2] * r
    ahead = z > 1e-6
    z = np.where(ahead, z, 1.0)
    flow = np.empty((h, w, 2), np.float32)
    flow[..., 0] = np.where(ahead, x / z - u, 1e6)
    flow[..., 1] = np.where(ahead, y / z - v, 1e6)
    return flow


def dense_inverse_depth(depth: np.ndarray, scale: int, mode: str) -> np.ndarray:
    """Return the propagated coarse inverse depth of a blocked depth image (steps 1 and 2).

    What :func:`fill_flow` computes first; it depends on frame t alone, so a caller that fills
    several temporal frames of one frame t computes it once and passes it to each.

    Args:
        depth: (H, W) float32 blocked depth of frame t, m, 0 where no block covers the pixel.
        scale: Coarse cell size in pixels (>= 1).
        mode: ``'rotation'`` or ``'column'`` (see :func:`propagate_inverse_depth`).

    Returns:
        (h, w) float32 inverse depth, 1/m, on the :func:`coarse_size` grid.
    """
    rho, known = coarse_inverse_depth(depth, scale)
    return propagate_inverse_depth(rho, known, mode)


def fill_flow(depth: np.ndarray, T_camk_camt: np.ndarray, K: np.ndarray, *,
              mode: str = 'rotation', scale: int = 4,
              dense: 'np.ndarray | None' = None) -> FilledFlow:
    """Flow of the pixels without a LiDAR block, from the propagated coarse inverse depth.

    Args:
        depth: (H, W) float32 blocked depth of frame t, m, 0 where no point's block covers
            the pixel (``FlowResult.depth``).
        T_camk_camt: (4, 4) float64 ego-motion of the temporal frame k.
        K: (3, 3) float64 intrinsics of the (H, W) images.
        mode: ``'rotation'`` or ``'column'`` (see :func:`propagate_inverse_depth`).
        scale: Coarse cell size in pixels (the flow is computed per cell and bilinearly
            upsampled).
        dense: :func:`dense_inverse_depth` of ``depth`` at ``scale`` and ``mode``, made
            once for several temporal frames (default: computed here).

    Returns:
        The :class:`FilledFlow`: the flow of every pixel (read it where ``mask`` is true)
        and the mask of the empty pixels whose cell's flow lands inside frame k.

    Raises:
        ValueError: Unknown mode or scale < 1.
    """
    height, width = depth.shape
    dense = _checked_dense(depth, scale, mode, dense)
    coarse, inside = _coarse_fill(dense, T_camk_camt, K, (width, height))
    if coarse.shape[:2] != (height, width):
        # cv2.resize maps pixel centres to cell centres, the convention of the coarse grid.
        flow = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_LINEAR)
        inside = cv2.resize(inside, (width, height), interpolation=cv2.INTER_NEAREST)
    else:
        flow = coarse
    mask = np.logical_and(depth <= 0, inside.view(np.bool_))
    return FilledFlow(flow, mask)


def _checked_dense(depth: np.ndarray, scale: int, mode: str,
                   dense: 'np.ndarray | None') -> np.ndarray:
    """Return ``dense`` (computed from ``depth`` if None), checked against the scale's grid."""
    if scale < 1:
        raise ValueError(f'scale must be >= 1, got {scale}')
    height, width = depth.shape
    if dense is None:
        return dense_inverse_depth(depth, scale, mode)
    if dense.shape != coarse_size((width, height), scale)[::-1]:
        raise ValueError(f'dense inverse depth of shape {dense.shape} is not the '
                         f'{scale}-pixel grid of a {width}x{height} depth')
    return dense


def _coarse_fill(dense: np.ndarray, T_camk_camt: np.ndarray, K: np.ndarray,
                 size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Return the coarse cells' flow (hc, wc, 2) float32 and 0/1 uint8 'lands inside frame k'."""
    width, height = size
    hc, wc = dense.shape
    cell = (width / wc, height / hc)
    coarse = inverse_depth_flow(dense, T_camk_camt, K, cell)
    centre_u = (np.arange(wc, dtype=np.float32) + 0.5) * cell[0] - 0.5
    centre_v = (np.arange(hc, dtype=np.float32) + 0.5) * cell[1] - 0.5
    target_u = centre_u[None, :] + coarse[..., 0]
    target_v = centre_v[:, None] + coarse[..., 1]
    inside = ((target_u >= -0.5) & (target_u < width - 0.5) & (target_v >= -0.5)
              & (target_v < height - 0.5)).view(np.uint8)
    return coarse, inside


@dataclass(frozen=True)
class FillInput:
    """One temporal frame k's LiDAR warp, as :func:`densify` completes it (frame t's grid).

    Attributes:
        image_t: (H, W, 3) uint8 frame t (as degraded as the network input).
        image_k: (H, W, 3) uint8 temporal frame k.
        warped: (H, W, 3) uint8 frame k warped with the LiDAR flow (a strided view will do).
        mask: (H, W) bool LiDAR warp validity.
        confidence: (H, W) float32 LiDAR flow confidence.
        depth: (H, W) float32 blocked depth of frame t, m, 0 where no block covers the pixel.
        T_camk_camt: (4, 4) float64 ego-motion.
        K: (3, 3) float64 intrinsics of the images.
    """

    image_t: np.ndarray
    image_k: np.ndarray
    warped: np.ndarray
    mask: np.ndarray
    confidence: np.ndarray
    depth: np.ndarray
    T_camk_camt: np.ndarray
    K: np.ndarray


@dataclass(frozen=True)
class Densified:
    """A temporal frame's warp, mask and confidence with the filled pixels (new arrays).

    Attributes:
        warped: (H, W, 3) uint8 the LiDAR warp, frame k warped with the filled flow on the
            filled pixels.
        mask: (H, W) bool the LiDAR mask or filled.
        confidence: (H, W) float32 the LiDAR confidence, the filled pixels' own on them.
        filled: (H, W) bool the filled pixels.
    """

    warped: np.ndarray
    mask: np.ndarray
    confidence: np.ndarray
    filled: np.ndarray


def densify(frame: FillInput, *, mode: str = 'rotation', scale: int = FILL_SCALE,
            fill_confidence: float = 0.5, photometric_scale: int = 4,
            photometric_sigma: float = 0.08, dense: 'np.ndarray | None' = None,
            in_place: bool = False, sample_out: 'np.ndarray | None' = None) -> Densified:
    """Complete one temporal frame's warp, mask and confidence with the filled flow.

    Filled pixels get frame k warped with :func:`fill_flow`'s flow, mask 1 and the
    confidence ``fill_confidence`` times the photometric agreement of frame t and the filled
    warp (:func:`~sparse_enhance.core.flow.photometric_confidence`), so that a wrong fill (a
    moving object, a wrong propagated depth) is down-weighted and a filled pixel never looks
    more trustworthy than ``fill_confidence``. The LiDAR pixels (``frame.mask`` true) keep
    their values; ``frame``'s arrays are not changed unless ``in_place``.

    Args:
        frame: The LiDAR warp of frame k (:class:`FillInput`).
        mode: ``'rotation'`` or ``'column'`` (see :func:`propagate_inverse_depth`).
        scale: Coarse cell size of the fill, pixels.
        fill_confidence: Largest confidence of a filled pixel, in [0, 1].
        photometric_scale: Averaging size of the photometric cue, pixels.
        photometric_sigma: Grey-level tolerance of the photometric cue (fraction of 255).
        dense: :func:`dense_inverse_depth` of ``frame.depth`` (at ``scale``, ``mode``),
            shared by the temporal frames of one frame t; default computed here.
        in_place: Write the warp and the confidence into ``frame.warped`` and
            ``frame.confidence`` (C-contiguous uint8 and float32 arrays; a caller's own
            buffers) instead of copies; the values are the same.
        sample_out: Optional (H, W, 2) C-contiguous float32 sampling map ``p + flow`` of
            the LiDAR pixels (``flow_to_map`` of their flow); the filled pixels' sampling
            points are written into it (the others are left as they are), so that
            ``cv2.remap`` of frame k with it gives the filled warp (core/feedback.py warps
            the previous output so).

    Returns:
        The :class:`Densified` warp, mask, confidence and filled pixels.

    Raises:
        ValueError: ``in_place`` or ``sample_out`` with arrays it cannot write into, a
            scale < 1, or a ``dense`` of another grid.
    """
    depth = np.ascontiguousarray(frame.depth, np.float32)
    height, width = depth.shape
    dense = _checked_dense(depth, scale, mode, dense)
    if in_place:
        warped, confidence = frame.warped, frame.confidence
        if not (isinstance(warped, np.ndarray) and warped.dtype == np.uint8
                and warped.flags.c_contiguous and warped.flags.writeable
                and isinstance(confidence, np.ndarray) and confidence.dtype == np.float32
                and confidence.flags.c_contiguous and confidence.flags.writeable):
            raise ValueError('densify in_place needs C-contiguous writeable uint8 warped '
                             'and float32 confidence arrays')
    else:
        warped = np.array(frame.warped, order='C')
        confidence = np.array(frame.confidence, np.float32)
    if sample_out is not None:
        check_sample_out(sample_out, (height, width), 'densify')
    coarse, inside = _coarse_fill(dense, frame.T_camk_camt, frame.K, (width, height))
    hc, wc = inside.shape
    across, down = _resize_tables((wc, hc), (width, height))
    fill_mask = np.empty((height, width), np.bool_)
    mask = np.empty((height, width), np.bool_)
    counts = np.empty(height, np.int64)
    _fill_masks(inside, depth, np.asarray(frame.mask, np.bool_), across[3], down[3],
                fill_mask, mask, counts)
    rows = np.flatnonzero(counts)
    if rows.size == 0:
        return Densified(warped, mask, confidence, fill_mask)
    row0, row1 = int(rows[0]), int(rows[-1]) + 1
    # Rows mostly filled (above the LiDAR band) are remapped whole; below the last of them
    # only the filled pixels (holes of the band) are, as one list. cv2.remap samples each
    # pixel from its own map entry alone, so both give the values of one remap of the band.
    dense_rows = np.flatnonzero(counts[row0:row1] * 2 >= width)
    split = row0 + int(dense_rows[-1]) + 1 if dense_rows.size else row0
    count = int(counts[split:row1].sum())
    sample = np.empty((split - row0, width, 2), np.float32)
    # The list as rows of 1024 points (cv2.remap wants maps under 32767 x 32767).
    points = np.zeros((-(-count // 1024) * 1024, 2), np.float32)
    index = np.empty(count, np.int64)
    # The sampling points p + flow, the flow upsampled as fill_flow's cv2.resize does it.
    _fill_maps(coarse, *across[:3], *down[:3], fill_mask, row0, split, row1, sample, points,
               index)
    if sample_out is not None:
        _write_samples(fill_mask, row0, sample, points, index, sample_out)
    image_k = frame.image_k
    if split > row0:
        band = cv2.remap(image_k, sample, None, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        # cv2.copyTo writes into the (row-contiguous) view in place.
        cv2.copyTo(band, fill_mask[row0:split].view(np.uint8), warped[row0:split])
    if count:
        values = cv2.remap(image_k, points.reshape(-1, 1024, 2), None, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        # warped is C-contiguous (a copy or checked), so the reshaped image is a view of it.
        _scatter(values.reshape(points.shape[0], -1), index,
                 warped.reshape(height * width, -1))
    where_u8 = fill_mask[row0:row1].view(np.uint8)
    photometric = photometric_confidence(frame.image_t[row0:row1], warped[row0:row1], where_u8,
                                         scale=photometric_scale, sigma=photometric_sigma,
                                         masked=False)
    photometric *= np.float32(fill_confidence)
    cv2.copyTo(photometric, where_u8, confidence[row0:row1])
    return Densified(warped, mask, confidence, fill_mask)


@functools.lru_cache(maxsize=16)
def _resize_tables(coarse: tuple[int, int], size: tuple[int, int]
                   ) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Return cv2.resize's upsampling coefficients from a coarse (w, h) grid to (W, H).

    ``(across, down)``, per image column and per image row: the bilinear source cell, the
    weights of it and of the next, and the nearest-neighbour cell (read-only arrays).

    OpenCV's coefficients: ``f = float((d + 0.5) * src / dst - 0.5)``, ``s = floor(f)``,
    weights ``1 - (f - s)`` and ``f - s``, both clamped to the edge cell at the borders;
    nearest: ``min(floor(d * src / dst), src - 1)``.
    """
    tables = []
    for src, dst in zip(coarse, size):
        scale = 1.0 / (dst / src)
        f = ((np.arange(dst) + 0.5) * scale - 0.5).astype(np.float32)
        first = np.floor(f).astype(np.int32)
        frac = f - first.astype(np.float32)
        low, high = first < 0, first >= src - 1
        frac[low | high] = 0.0
        first[low] = 0
        first[high] = src - 1
        nearest = np.minimum(np.floor(np.arange(dst) * scale), src - 1).astype(np.int32)
        for table in (first, frac, nearest):
            table.flags.writeable = False
        weight0 = np.float32(1.0) - frac
        weight0.flags.writeable = False
        tables.append((first, weight0, frac, nearest))
    return tables[0], tables[1]


@numba.njit(cache=True, nogil=True)
def _write_samples(fill, row0, sample, points, index, out):  # pragma: no cover (compiled)
    # The filled pixels' sampling points into a whole-image map: the rows remapped whole,
    # then the band's holes (their flat pixel index).
    for r in range(sample.shape[0]):
        y = row0 + r
        for x in range(fill.shape[1]):
            if fill[y, x]:
                out[y, x, 0] = sample[r, x, 0]
                out[y, x, 1] = sample[r, x, 1]
    width = out.shape[1]
    for n in range(index.shape[0]):
        y, x = divmod(index[n], width)
        out[y, x, 0] = points[n, 0]
        out[y, x, 1] = points[n, 1]


@numba.njit(cache=True, nogil=True)
def _scatter(values, index, out):  # pragma: no cover (compiled)
    for n in range(index.shape[0]):
        out[index[n]] = values[n]


@numba.njit(cache=True, nogil=True)
def _fill_masks(inside, depth, lidar, xnear, ynear, fill, union,
                counts):  # pragma: no cover (compiled)
    # fill_flow's mask (no block, cell lands in frame k; nearest-upsampled), without LiDAR.
    height, width = depth.shape
    near = np.empty(width, np.bool_)
    last = -1
    for y in range(height):
        if ynear[y] != last:    # the cell row's flags across the image, once per cell row
            last = ynear[y]
            for x in range(width):
                near[x] = inside[last, xnear[x]] != 0
        count = 0
        for x in range(width):
            on = near[x] & (depth[y, x] <= 0) & ~lidar[y, x]
            fill[y, x] = on
            union[y, x] = on | lidar[y, x]
            count += on
        counts[y] = count


@numba.njit(cache=True, nogil=True)
def _across(coarse, row, x0s, xa0, xa1, out):  # pragma: no cover (compiled)
    # One cell row interpolated across the image (cv2.resize's horizontal pass).
    wc = coarse.shape[1]
    for x in range(x0s.shape[0]):
        cx0 = x0s[x]
        cx1 = min(cx0 + 1, wc - 1)
        for c in range(2):
            out[x, c] = coarse[row, cx0, c] * xa0[x] + coarse[row, cx1, c] * xa1[x]


@numba.njit(cache=True, nogil=True)
def _fill_maps(coarse, x0s, xa0, xa1, y0s, yb0, yb1, fill, row0, split, row1, sample, points,
               index):  # pragma: no cover (compiled)
    # The sampling points p + flow, the flow as cv2.resize(INTER_LINEAR) of float32 gives it:
    # each cell row across the image, then the two rows around a pixel row down.
    hc = coarse.shape[0]
    width = fill.shape[1]
    upper = np.empty((width, 2), np.float32)
    lower = np.empty((width, 2), np.float32)
    rows = (-1, -1)
    n = 0
    for y in range(row0, row1):
        cy0 = y0s[y]
        cy1 = min(cy0 + 1, hc - 1)
        if (cy0, cy1) != rows:
            _across(coarse, cy0, x0s, xa0, xa1, upper)
            _across(coarse, cy1, x0s, xa0, xa1, lower)
            rows = (cy0, cy1)
        b0, b1 = yb0[y], yb1[y]
        yf = np.float32(y)
        if y < split:
            band = sample[y - row0]
            for x in range(width):
                band[x, 0] = np.float32(x) + (upper[x, 0] * b0 + lower[x, 0] * b1)
                band[x, 1] = yf + (upper[x, 1] * b0 + lower[x, 1] * b1)
            continue
        for x in range(width):
            if fill[y, x]:
                points[n, 0] = np.float32(x) + (upper[x, 0] * b0 + lower[x, 0] * b1)
                points[n, 1] = yf + (upper[x, 1] * b0 + lower[x, 1] * b1)
                index[n] = y * width + x
                n += 1


__all__ = ['Densified', 'FILL_MODES', 'FILL_SCALE', 'FilledFlow', 'FillInput',
           'coarse_inverse_depth', 'dense_inverse_depth', 'densify', 'fill_flow',
           'inverse_depth_flow', 'propagate_inverse_depth']
