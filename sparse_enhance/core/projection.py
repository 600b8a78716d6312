"""Pinhole projection of camera-frame points and the z-buffer (nearest point wins).

Pixel convention: pixel (u, v) covers [u - 0.5, u + 0.5) x [v - 0.5, v + 0.5), the centre of the
top-left pixel is (0, 0) (OpenCV's). ``size`` is always ``(width, height)``.

The z-buffer works on float64 *keys* ``2**52 + round(depth_mm) * 2**INDEX_BITS +
point_index``: they are exact integers, the smaller key is the nearer point (ties: the lower
index). The ``2**52`` bias gives every key the same binary exponent, so the integer part is the
float's mantissa bits and the point index comes back out of a key by masking its bit pattern
(no float -> int conversion pass). :mod:`sparse_enhance.core.warp` uses the same ordering (as
int64 keys) for the blocked fill.

:func:`project_rows` is the runtime's projection (a numba kernel, float32 as the front-end
computes); :func:`project_points` is its plain float64 reference.
"""

from typing import NamedTuple

import numba
import numpy as np

from sparse_enhance.errors import ConfigError

INDEX_BITS = 21
MAX_POINTS = 2 ** INDEX_BITS - 1
# Every key lies in [2**52, 2**53), where float64 integers are exact and share one exponent.
KEY_BIAS = float(2 ** 52)
# Keys of empty pixels: larger than every real key, and their index bits decode to MAX_POINTS.
EMPTY_KEY = KEY_BIAS + float((2 ** 31 - 1) * 2 ** INDEX_BITS + MAX_POINTS)
_MAX_DEPTH_MM = 2 ** 31 - 2


def transform_rows(T: np.ndarray, rows: np.ndarray, out: 'np.ndarray | None' = None
                   ) -> np.ndarray:
    """Apply a rigid transform to points stored as rows x, y, z.

    Row-wise multiply-adds instead of a matrix product: numpy's ``(N, 3) @ (3, 3)`` takes a
    slow path for such thin matrices, many times slower than the multiply-adds.

    Args:
        T: (4, 4) float64 transform ``T_b_a``.
        rows: (3, N) float32 points in frame a.
        out: Optional (3, N) float32 output (may not alias ``rows``).

    Returns:
        (3, N) float32 points in frame b.
    """
    if out is None:
        out = np.empty(rows.shape, np.float32)
    R = T[:3, :3].astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    tmp = np.empty(rows.shape[1], np.float32)
    for i in range(3):
        np.multiply(rows[0], R[i, 0], out=out[i])
        out[i] += t[i]
        np.multiply(rows[1], R[i, 1], out=tmp)
        out[i] += tmp
        np.multiply(rows[2], R[i, 2], out=tmp)
        out[i] += tmp
    return out


def cull_to_frustum(points_cam: np.ndarray, K: np.ndarray, size: tuple[int, int], *,
                    margin_px: float = 0.0, min_depth_m: float = 0.1) -> np.ndarray:
    """Return which points lie in front of the camera and inside the image (plus a margin).

    Args:
        points_cam: (N, 3) float points in the camera frame (x right, y down, z forward), m.
        K: (3, 3) float64 intrinsics.
        size: (width, height) of the image in pixels.
        margin_px: Extra border in pixels on every side (keeps points that ego-motion may
            bring into view).
        min_depth_m: Points nearer than this (or behind the camera) are culled.

    Returns:
        (N,) bool mask of the kept points.
    """
    z = points_cam[:, 2]
    front = z > min_depth_m
    zs = np.where(front, z, 1.0)
    u = (K[0, 0] * points_cam[:, 0] + K[0, 1] * points_cam[:, 1]) / zs + K[0, 2]
    v = K[1, 1] * points_cam[:, 1] / zs + K[1, 2]
    width, height = size
    return (front & (u >= -0.5 - margin_px) & (u < width - 0.5 + margin_px)
            & (v >= -0.5 - margin_px) & (v < height - 0.5 + margin_px))


def project_points(points_cam: np.ndarray, K: np.ndarray, size: tuple[int, int], *,
                   min_depth_m: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project camera-frame points with the pinhole model, keeping those inside the image.

    Args:
        points_cam: (N, 3) float points in the camera frame, m.
        K: (3, 3) float64 intrinsics (zero skew).
        size: (width, height) in pixels.
        min_depth_m: Points nearer than this (or behind the camera) are dropped.

    Returns:
        ``(uv, depth, index)``: (M, 2) float32 pixel coordinates, (M,) float32 depth z in m,
        (M,) int64 index of each kept point in ``points_cam``.
    """
    z = points_cam[:, 2]
    front = z > min_depth_m
    zs = np.where(front, z, 1.0)
    u = K[0, 0] * points_cam[:, 0] / zs + K[0, 2]
    v = K[1, 1] * points_cam[:, 1] / zs + K[1, 2]
    width, height = size
    keep = front & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
    index = np.flatnonzero(keep)
    uv = np.empty((len(index), 2), np.float32)
    uv[:, 0] = u[index]
    uv[:, 1] = v[index]
    return uv, z[index].astype(np.float32), index


class ProjectedPoints(NamedTuple):
    """The merged points that project into the image, as :func:`project_rows` keeps them.

    Attributes:
        rows: (5, M) float32 rows x, y, z (camera frame, m) and u, v (pixel coordinates).
        sweep_id: (M,) int16 sweep of each point.
        col: (M,) int32 pixel column containing (u, v) (row: pixel row).
        row: (M,) int32.
    """

    rows: np.ndarray
    sweep_id: np.ndarray
    col: np.ndarray
    row: np.ndarray


def project_rows(points_cam: np.ndarray, sweep_id: np.ndarray, K: np.ndarray,
                 size: tuple[int, int], *, min_depth_m: float) -> ProjectedPoints:
    """Project camera-frame points stored as rows and keep those inside the image (fast).

    The same pinhole model and pixel convention as :func:`project_points`, in float32:
    ``u = (x * (1 / z)) * fx + cx`` (each operation rounded to float32), and likewise v.

    Args:
        points_cam: (3, N) float32 rows x, y, z in the camera frame, m.
        sweep_id: (N,) int sweep of each point.
        K: (3, 3) float64 intrinsics (zero skew).
        size: (width, height) in pixels.
        min_depth_m: Points nearer than this (or behind the camera) are dropped.

    Returns:
        The :class:`ProjectedPoints`, in the order of ``points_cam``.
    """
    points = np.ascontiguousarray(points_cam, np.float32)
    ids = np.ascontiguousarray(sweep_id, np.int16)
    n = points.shape[1]
    rows = np.empty((5, n), np.float32)
    ids_out = np.empty(n, np.int16)
    pixels = np.empty((2, n), np.int32)
    width, height = size
    f32 = np.float32
    m = _project_kernel(points, ids, f32(K[0, 0]), f32(K[1, 1]), f32(K[0, 2]), f32(K[1, 2]),
                        f32(min_depth_m), f32(width - 0.5), f32(height - 0.5), rows, ids_out,
                        pixels)
    return ProjectedPoints(rows[:, :m], ids_out[:m], pixels[0, :m], pixels[1, :m])


@numba.njit(cache=True, nogil=True)
def _project_kernel(points, ids, fx, fy, cx, cy, min_z, u_end, v_end, rows, ids_out,
                    pixels):  # pragma: no cover (compiled)
    one, half = np.float32(1.0), np.float32(0.5)
    m = 0
    for i in range(points.shape[1]):
        z = points[2, i]
        if not z > min_z:
            continue
        inv_z = one / z
        u = points[0, i] * inv_z * fx + cx
        v = points[1, i] * inv_z * fy + cy
        if not (u >= -half and u < u_end and v >= -half and v < v_end):
            continue
        rows[0, m] = points[0, i]
        rows[1, m] = points[1, i]
        rows[2, m] = z
        rows[3, m] = u
        rows[4, m] = v
        ids_out[m] = ids[i]
        # u >= -0.5, so truncation is the floor.
        pixels[0, m] = np.int32(u + half)
        pixels[1, m] = np.int32(v + half)
        m += 1
    return m


def pixel_of(uv: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Return the integer pixel (column, row) that contains each coordinate.

    Args:
        uv: (M, 2) float pixel coordinates inside the image.
        size: (width, height).

    Returns:
        (M,) int32 columns and (M,) int32 rows, clipped to the image.
    """
    width, height = size
    col = np.clip(np.floor(uv[:, 0] + 0.5), 0, width - 1).astype(np.int32)
    row = np.clip(np.floor(uv[:, 1] + 0.5), 0, height - 1).astype(np.int32)
    return col, row


def depth_keys(depth: np.ndarray) -> np.ndarray:
    """Return each point's z-buffer key ``2**52 + round(depth_mm) * 2**INDEX_BITS + index``.

    Args:
        depth: (M,) float depth in m, M <= MAX_POINTS.

    Returns:
        (M,) float64 exact-integer keys; smaller is nearer.

    Raises:
        ConfigError: With more than MAX_POINTS points.
    """
    n = len(depth)
    if n > MAX_POINTS:
        raise ConfigError(f'{n} points exceed the z-buffer limit of {MAX_POINTS}')
    keys = np.multiply(depth, 1000.0, dtype=np.float64)
    np.rint(keys, out=keys)
    np.minimum(keys, _MAX_DEPTH_MM, out=keys)
    keys *= float(2 ** INDEX_BITS)
    keys += KEY_BIAS
    keys += np.arange(n, dtype=np.float64)
    return keys


def key_image(col: np.ndarray, row: np.ndarray, keys: np.ndarray, width: int, height: int,
              row0: int = 0) -> np.ndarray:
    """Scatter keys into an image keeping the minimum (nearest) per pixel.

    Args:
        col: (M,) int columns.
        row: (M,) int rows, in [row0, row0 + height).
        keys: (M,) float64 keys from :func:`depth_keys`.
        width: Image width.
        height: Rows of the (band of the) image.
        row0: First image row of the band.

    Returns:
        (height, width) float64 keys, EMPTY_KEY where no point falls.
    """
    image = np.full(height * width, EMPTY_KEY)
    np.minimum.at(image, (row.astype(np.int64) - row0) * width + col, keys)
    return image.reshape(height, width)


def decode_index(keys: np.ndarray, *, in_place: bool = False) -> np.ndarray:
    """Return the point index in each key (MAX_POINTS for EMPTY_KEY), int64, same shape.

    Args:
        keys: float64 keys from :func:`depth_keys` (or EMPTY_KEY), any shape.
        in_place: Overwrite ``keys`` (C-contiguous float64) with the indices and return an
            int64 view of it: no new image is allocated.

    Returns:
        int64 point indices.
    """
    if in_place:
        bits = keys.view(np.int64)
        np.bitwise_and(bits, MAX_POINTS, out=bits)
        return bits
    return np.ascontiguousarray(keys, np.float64).view(np.int64) & MAX_POINTS


def zbuffer(uv: np.ndarray, depth: np.ndarray, size: tuple[int, int]
            ) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise projected points keeping the nearest point per pixel.

    Args:
        uv: (M, 2) float pixel coordinates inside the image (from :func:`project_points`).
        depth: (M,) float depth in m.
        size: (width, height).

    Returns:
        ``(depth_image, winner)``: (H, W) float32 depth of the nearest point (0 where empty)
        and (H, W) int32 index into ``uv`` of that point (-1 where empty).
    """
    width, height = size
    if len(depth) == 0:
        return np.zeros((height, width), np.float32), np.full((height, width), -1, np.int32)
    col, row = pixel_of(uv, size)
    index = decode_index(key_image(col, row, depth_keys(depth), width, height))
    empty = index == MAX_POINTS
    winner = np.where(empty, -1, index).astype(np.int32)
    depth_image = np.where(empty, 0.0, np.asarray(depth, np.float32)[np.where(empty, 0, index)])
    return depth_image.astype(np.float32), winner
