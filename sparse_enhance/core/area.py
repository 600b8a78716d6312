"""Cell means on a coarse grid: OpenCV's ``INTER_AREA`` downscale, fused with what feeds it.

The photometric confidence and the fill average full-resolution planes over cells of about
4 x 4 pixels. KITTI's 1242 x 375 is no multiple of 4, so ``cv2.resize(..., INTER_AREA)`` takes
its general path (fractional cell borders), which costs ~1.4 ms for three float32 planes on
this project's CPU, and its inputs cost as much again to build (grey conversions, products,
a merge, a cast). The kernels here compute the same means in one pass over the source, with
OpenCV's cell weights (``computeResizeAreaTab``), in float32:

* :func:`area_means`: the cell means of float32 planes (the plain reference is
  ``cv2.resize(planes, size, interpolation=cv2.INTER_AREA)``);
* :func:`masked_gray_means`: the cell means of a 0/1 mask and of two uint8 grey images
  times the mask, the planes of
  :func:`~sparse_enhance.core.flow.photometric_confidence`;
* :func:`depth_means`: the cell means of a blocked depth image and of its covered pixels, the
  planes of :func:`~sparse_enhance.core.fill.coarse_inverse_depth`.

Equal to the references within float32 rounding (``test/test_area.py``). No ROS.
"""

import functools

import numba
import numpy as np


@functools.lru_cache(maxsize=32)
def area_weights(src: int, dst: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return, per source pixel, the (at most two) cells it falls in and its weights there.

    OpenCV's ``computeResizeAreaTab`` for a downscale (``src > dst``): cell ``d`` spans
    ``[d s, (d + 1) s)`` with ``s = src / dst``; a pixel cut by a cell border counts in both
    cells with the share of it inside each, and every weight is divided by the cell's width.

    Args:
        src: Source length in pixels.
        dst: Number of cells, 1..src.

    Returns:
        ``(first, first_weight, second, second_weight)``: (src,) int32 cell indices and float32
        weights; ``second`` is -1 (weight 0) for a pixel inside one cell. Read only.

    Raises:
        ValueError: Unless 1 <= dst <= src.
    """
    if not 1 <= dst <= src:
        raise ValueError(f'an area downscale needs 1 <= cells <= pixels, got {dst} of {src}')
    scale = 1.0 / (dst / src)       # as OpenCV derives it from the inverse scale
    first = np.full(src, -1, np.int32)
    second = np.full(src, -1, np.int32)
    first_w = np.zeros(src, np.float32)
    second_w = np.zeros(src, np.float32)

    def put(pixel: int, cell: int, weight: float) -> None:
        if first[pixel] < 0:
            first[pixel], first_w[pixel] = cell, weight
        else:
            second[pixel], second_w[pixel] = cell, weight

    for cell in range(dst):
        start = cell * scale
        end = start + scale
        width = min(scale, src - start)
        lo, hi = int(np.ceil(start)), int(np.floor(end))
        hi = min(hi, src - 1)
        lo = min(lo, hi)
        if lo - start > 1e-3:
            put(lo - 1, cell, (lo - start) / width)
        for pixel in range(lo, hi):
            put(pixel, cell, 1.0 / width)
        if end - hi > 1e-3:
            put(hi, cell, min(min(end - hi, 1.0), width) / width)
    for array in (first, first_w, second, second_w):
        array.flags.writeable = False
    return first, first_w, second, second_w


def area_means(planes: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Average (H, W) or (H, W, C) float32 planes over the cells of a coarse grid.

    Args:
        planes: (H, W) or (H, W, C) float32.
        size: (w, h) cells, w <= W and h <= H.

    Returns:
        (h, w) or (h, w, C) float32 cell means, as ``cv2.resize(planes, size,
        interpolation=cv2.INTER_AREA)`` gives them, within float32 rounding.

    Raises:
        ValueError: On a grid finer than the planes.
    """
    planes = np.asarray(planes, np.float32)
    flat = planes[..., None] if planes.ndim == 2 else planes
    height, width = flat.shape[:2]
    xs = area_weights(width, int(size[0]))
    ys = area_weights(height, int(size[1]))
    out = np.empty((int(size[1]), int(size[0]), flat.shape[2]), np.float32)
    _area_kernel(flat, *xs, *ys, out)
    return out[..., 0] if planes.ndim == 2 else out


def masked_gray_means(gray_t: np.ndarray, gray_k: np.ndarray, mask: np.ndarray,
                      size: tuple[int, int]) -> np.ndarray:
    """Cell means of a mask and of two grey images times the mask.

    Args:
        gray_t: (H, W) uint8 grey image (row-strided views will do).
        gray_k: (H, W) uint8 grey image.
        mask: (H, W) bool or 0/1 uint8 weight.
        size: (w, h) cells.

    Returns:
        (h, w, 3) float32: the means of ``mask``, ``gray_t * mask`` and ``gray_k * mask``, as
        ``cv2.resize`` of the merged float32 planes with ``INTER_AREA`` gives them, within
        float32 rounding.

    Raises:
        ValueError: On mismatched shapes or types, or a grid finer than the images.
    """
    height, width = mask.shape
    if gray_t.shape != (height, width) or gray_k.shape != (height, width) \
            or gray_t.dtype != np.uint8 or gray_k.dtype != np.uint8:
        raise ValueError("masked_gray_means needs two uint8 grey images of the mask's size, "
                         f'got {gray_t.shape} {gray_t.dtype}, {gray_k.shape} {gray_k.dtype} '
                         f'for a {mask.shape} mask')
    xs = area_weights(width, int(size[0]))
    ys = area_weights(height, int(size[1]))
    out = np.empty((int(size[1]), int(size[0]), 3), np.float32)
    _gray_kernel(gray_t, gray_k, mask.view(np.uint8), *xs, *ys, out)
    return out


def depth_means(depth: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Cell means of a blocked depth image (0 where uncovered) and of its covered pixels.

    Args:
        depth: (H, W) float32 depth, m, 0 (or negative) where no point covers the pixel.
        size: (w, h) cells.

    Returns:
        ``(mean_depth, share)``: (h, w) float32 means of ``depth * covered`` and of
        ``covered`` (``covered = depth > 0``), as two ``INTER_AREA`` resizes give them.
    """
    height, width = depth.shape
    xs = area_weights(width, int(size[0]))
    ys = area_weights(height, int(size[1]))
    out = np.empty((int(size[1]), int(size[0]), 2), np.float32)
    _depth_kernel(np.asarray(depth, np.float32), *xs, *ys, out)
    return out[..., 0], out[..., 1]


# The kernels share one shape: each source row, weighted, into its (at most two) cell rows
# (contiguous, vectorised), then each cell row's columns into its cells. OpenCV sums the
# columns first; the sums differ by float32 rounding only.

@numba.njit(cache=True, nogil=True)
def _rows_into_cells(row, y, yc0, yw0, yc1, yw1, rows):  # pragma: no cover (compiled)
    for c, beta in ((yc0[y], yw0[y]), (yc1[y], yw1[y])):
        if c >= 0:
            target = rows[c]
            for i in range(target.shape[0]):
                target[i] += beta * row[i]


@numba.njit(cache=True, nogil=True)
def _columns_into_cells(rows, channels, xc0, xw0, xc1, xw1, out):  # pragma: no cover
    out[:] = 0.0
    for c in range(out.shape[0]):
        row = rows[c]
        cells = out[c]
        for x in range(xc0.shape[0]):
            a, wa, b, wb = xc0[x], xw0[x], xc1[x], xw1[x]
            for p in range(channels):
                value = row[x * channels + p]
                cells[a, p] += value * wa
                if b >= 0:
                    cells[b, p] += value * wb


@numba.njit(cache=True, nogil=True)
def _area_kernel(planes, xc0, xw0, xc1, xw1, yc0, yw0, yc1, yw1,
                 out):  # pragma: no cover (compiled)
    height, width, channels = planes.shape
    rows = np.zeros((out.shape[0], width * channels), np.float32)
    for y in range(height):
        _rows_into_cells(planes[y].reshape(width * channels), y, yc0, yw0, yc1, yw1, rows)
    _columns_into_cells(rows, channels, xc0, xw0, xc1, xw1, out)


@numba.njit(cache=True, nogil=True)
def _gray_kernel(gray_t, gray_k, mask, xc0, xw0, xc1, xw1, yc0, yw0, yc1, yw1,
                 out):  # pragma: no cover (compiled)
    height, width = mask.shape
    rows = np.zeros((out.shape[0], width * 3), np.float32)
    row = np.empty(width * 3, np.float32)
    for y in range(height):
        m = mask[y]
        if not m.any():     # a masked-out row adds zeros
            continue
        t, k = gray_t[y], gray_k[y]
        for x in range(width):
            w = np.float32(m[x] != 0)
            row[3 * x] = w
            row[3 * x + 1] = np.float32(t[x]) * w
            row[3 * x + 2] = np.float32(k[x]) * w
        _rows_into_cells(row, y, yc0, yw0, yc1, yw1, rows)
    _columns_into_cells(rows, 3, xc0, xw0, xc1, xw1, out)


@numba.njit(cache=True, nogil=True)
def _depth_kernel(depth, xc0, xw0, xc1, xw1, yc0, yw0, yc1, yw1,
                  out):  # pragma: no cover (compiled)
    height, width = depth.shape
    rows = np.zeros((out.shape[0], width * 2), np.float32)
    row = np.empty(width * 2, np.float32)
    for y in range(height):
        d = depth[y]
        for x in range(width):
            z = d[x]
            covered = z > 0
            row[2 * x] = z if covered else np.float32(0.0)
            row[2 * x + 1] = np.float32(1.0) if covered else np.float32(0.0)
        _rows_into_cells(row, y, yc0, yw0, yc1, yw1, rows)
    _columns_into_cells(rows, 2, xc0, xw0, xc1, xw1, out)


__all__ = ['area_means', 'area_weights', 'depth_means', 'masked_gray_means']
