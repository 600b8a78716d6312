"""Blocked warping (the paper's Sec. 3.2) and the backward warp of a temporal frame.

Each projected point's flow is copied to its b x b block of pixels; where blocks overlap the
nearer point wins. Or (``config.BLOCK_SPREADS`` ``'depth'``, the front-end's default) each point's
*depth* is copied, and every pixel of the block takes Eq. 1 at its own coordinates with it:
the rotation's flow and the translation's change across the block are then exact, where the
copied flow is the point's at every pixel (at 4x down, 3 px blocks are 12 px of the full
frame). Both choose the same winner. This is a z-buffer of depth keys (see
:mod:`sparse_enhance.core.projection`) followed by a b x b min-filter: at every pixel it leaves
the key, and so the index, of the nearest point whose block covers the pixel. Only the band of
rows that holds points is processed.

The runtime's kernels (numba): :func:`winners_from_pixels` (z-buffer and min-filter) and
:func:`warp_frame` (per-pixel flows and the sampling map, then ``cv2.remap``). Their plain
references are :func:`~sparse_enhance.core.projection.zbuffer` with ``cv2.erode``,
:func:`warp_blocks` and :func:`backward_warp`.
"""

from dataclasses import dataclass
import threading

import cv2
import numba
import numpy as np

from sparse_enhance.config import MAX_BLOCK
from sparse_enhance.core.projection import INDEX_BITS, MAX_POINTS, pixel_of
from sparse_enhance.errors import ConfigError


@dataclass(frozen=True)
class BlockWinners:
    """Which point each pixel copies its flow from, on a band of rows of the image.

    Attributes:
        index: (rows, W) int32 index of the winning point per pixel of the band; ``count``
            where no block covers the pixel (gathers take it from one extra table row).
        row0: First image row of the band.
        count: Number of points M (the index of the empty pixels).
        size: (width, height) of the full image.
    """

    index: np.ndarray
    row0: int
    count: int
    size: tuple[int, int]

    def valid(self) -> np.ndarray:
        """Return the (H, W) bool mask of pixels covered by a point's block."""
        return self.expand(self.index < self.count, False)

    def gather(self, values: np.ndarray, empty: float = 0.0) -> np.ndarray:
        """Return per-point ``values`` copied to each pixel, ``empty`` where none.

        Args:
            values: (M,) or (M, C) per-point values.
            empty: The value of uncovered pixels.

        Returns:
            (H, W) or (H, W, C) array of ``values.dtype``.
        """
        values = np.asarray(values)
        width, height = self.size
        out = np.empty((height, width) + values.shape[1:], values.dtype)
        row1 = self.row0 + self.index.shape[0]
        out[:self.row0] = empty
        out[row1:] = empty
        # The gather writes the band in place: no band-sized temporary, no second copy.
        self._take(values, empty, out[self.row0:row1])
        return out

    def _take(self, values: np.ndarray, empty: float, out: np.ndarray) -> None:
        tail = np.full((1,) + values.shape[1:], empty, dtype=values.dtype)
        table = np.concatenate([values, tail])
        if table.ndim == 2 and table.shape[1] == 2 and table.dtype == np.float32:
            # One 8-byte gather per pixel instead of two: view the (x, y) pairs as complex64.
            np.take(table.view(np.complex64)[:, 0], self.index, mode='clip',
                    out=out.view(np.complex64)[..., 0])
        else:
            np.take(table, self.index, axis=0, mode='clip', out=out)

    def expand(self, band: np.ndarray, fill: 'float | bool') -> np.ndarray:
        """Place a band-shaped array into a full (H, W, ...) array filled with ``fill``."""
        width, height = self.size
        out = np.full((height, width) + band.shape[2:], fill, dtype=band.dtype)
        out[self.row0:self.row0 + band.shape[0]] = band
        return out


def block_winners(uv: np.ndarray, depth: np.ndarray, block: int, size: tuple[int, int]
                  ) -> BlockWinners:
    """Find, for each pixel, the nearest point whose b x b block covers it.

    Args:
        uv: (M, 2) float pixel coordinates of the points inside the image.
        depth: (M,) float depth in m.
        block: Odd block size b in 1..15 (1: only the point's own pixel).
        size: (width, height).

    Returns:
        The :class:`BlockWinners`.

    Raises:
        ConfigError: On an even or out-of-range block size.
    """
    col, row = pixel_of(np.asarray(uv), size)
    return winners_from_pixels(col, row, depth, block, size)[0]


def winners_from_pixels(col: np.ndarray, row: np.ndarray, depth: np.ndarray, block: int,
                        size: tuple[int, int], *, single: bool = False
                        ) -> tuple[BlockWinners, 'BlockWinners | None']:
    """As :func:`block_winners`, from integer pixels; optionally also the b = 1 winners.

    A numba kernel: the z-buffer of int64 keys ``round(depth_mm) << INDEX_BITS | index``
    (the order of :func:`~sparse_enhance.core.projection.depth_keys`) on the band of rows
    that holds the points, then a separable b x b min-filter (what ``cv2.erode`` of the key
    image gives; :func:`~sparse_enhance.core.projection.zbuffer` is the b = 1 reference).

    Args:
        col: (M,) int columns in [0, W).
        row: (M,) int rows in [0, H).
        depth: (M,) float depth in m.
        block: Odd block size in 1..15.
        size: (width, height).
        single: Also return the per-pixel (b = 1) z-buffer winners, at no extra scatter.

    Returns:
        ``(blocked, single_or_none)`` :class:`BlockWinners` (int32 indices, ``count`` where
        empty).

    Raises:
        ConfigError: On an even or out-of-range block size, or more than MAX_POINTS points.
    """
    if block % 2 != 1 or not 1 <= block <= MAX_BLOCK:
        raise ConfigError(f'block size must be odd and in 1..{MAX_BLOCK}, got {block}')
    width, height = size
    count = len(depth)
    if count == 0:
        empty = BlockWinners(np.zeros((0, width), np.int32), 0, 0, size)
        return empty, (empty if single else None)
    if count > MAX_POINTS:
        raise ConfigError(f'{count} points exceed the z-buffer limit of {MAX_POINTS}')
    radius = block // 2
    row0 = max(int(row.min()) - radius, 0)
    row1 = min(int(row.max()) + radius + 1, height)
    blocked = np.empty((row1 - row0, width), np.int32)
    one = np.empty((row1 - row0, width) if single else (0, width), np.int32)
    _winners_kernel(np.ascontiguousarray(col, np.int32), np.ascontiguousarray(row, np.int32),
                    np.ascontiguousarray(depth, np.float32), radius, row0, blocked, one)
    single_winners = BlockWinners(one, row0, count, size) if single else None
    return BlockWinners(blocked, row0, count, size), single_winners


_EMPTY_KEY = (2 ** 31 - 1) * 2 ** INDEX_BITS + MAX_POINTS
_MAX_DEPTH_MM = float(2 ** 31 - 2)


@numba.njit(cache=True, nogil=True)
def _winners_kernel(col, row, depth, radius, row0, blocked, single):  # pragma: no cover
    rows, width = blocked.shape
    count = len(depth)
    keys = np.full((rows, width), _EMPTY_KEY, np.int64)
    for i in range(count):
        mm = np.rint(np.float64(depth[i]) * 1000.0)
        if not mm <= _MAX_DEPTH_MM:
            mm = _MAX_DEPTH_MM
        key = (np.int64(mm) << INDEX_BITS) | i
        r, c = row[i] - row0, col[i]
        if key < keys[r, c]:
            keys[r, c] = key
    if single.shape[0] > 0:
        _decode(keys, count, single)
    # Min over the block: along each row into a ring of 2 radius + 1 rows (they stay in the
    # cache), then down the ring's rows; loops over contiguous columns vectorise.
    span = 2 * radius + 1
    ring = np.empty((span, width), np.int64)
    column = np.empty((1, width), np.int64)
    for r in range(rows + radius):
        if r < rows:
            across = ring[r % span]
            across[:] = keys[r]
            for d in range(1, radius + 1):
                for c in range(width - d):
                    across[c] = min(across[c], keys[r, c + d])
                for c in range(d, width):
                    across[c] = min(across[c], keys[r, c - d])
        out = r - radius
        if out >= 0:
            low, high = max(out - radius, 0), min(out + radius, rows - 1)
            best = column[0]
            best[:] = ring[low % span]
            for j in range(low + 1, high + 1):
                below = ring[j % span]
                for c in range(width):
                    best[c] = min(best[c], below[c])
            _decode(column, count, blocked[out:out + 1])


@numba.njit(cache=True, nogil=True)
def _decode(keys, count, out):  # pragma: no cover (compiled)
    rows, width = keys.shape
    for r in range(rows):
        for c in range(width):
            out[r, c] = min(np.int32(keys[r, c] & MAX_POINTS), np.int32(count))


def warp_frame(winners: BlockWinners, flow_table: np.ndarray, valid_table: np.ndarray,
               image: 'np.ndarray | None', flow: 'np.ndarray | None', valid: np.ndarray, *,
               depth_table: 'np.ndarray | None' = None, depth: 'np.ndarray | None' = None,
               valid_float: 'np.ndarray | None' = None,
               sample_out: 'np.ndarray | None' = None,
               pixel_eq1: 'tuple[np.ndarray, np.ndarray, float] | None' = None,
               rho_table: 'np.ndarray | None' = None
               ) -> 'np.ndarray | None':
    """Blocked warping of one temporal frame: per-point flows to pixels, and the warp (fast).

    Each pixel takes the flow and validity of its winning point (0 and False where no block
    covers it): a numba kernel that also writes the sampling map ``p + flow(p)`` of the band
    for ``cv2.remap`` (bilinear, border replicated; outside the band the flow is 0 and frame k
    is copied). The plain reference is :func:`warp_blocks` (+ ``cv2.remap``). With
    ``pixel_eq1`` each pixel instead takes Eq. 1 at its own coordinates with its winning
    point's depth (``'depth'`` of ``config.BLOCK_SPREADS``; plain reference
    :func:`~sparse_enhance.core.fill.inverse_depth_flow` of the winners' inverse depth): valid
    where the point is and the pixel's own point lies in front of camera k and inside frame k.

    Args:
        winners: The :class:`BlockWinners` of frame t's points.
        flow_table: (M + 1, 2) C-contiguous float32 per-point flow (dx, dy), row M zero.
        valid_table: (M + 1,) bool per-point validity, row M False.
        image: (H, W, C) or (H, W) frame k (any type cv2.remap takes; RGBA uint8 warps
            fastest), or None (no warp).
        flow: (H, W, 2) C-contiguous float32 output: the dense flow, or None (not written:
            the warp needs only the sampling map).
        valid: (H, W) bool output: the validity.
        depth_table: (M + 1,) float32 per-point depth, row M zero (with ``depth``).
        depth: Optional (H, W) float32 output: the depth of each pixel's winning point.
        valid_float: Optional (H, W) float32 output: the validity as 0 / 1.
        sample_out: Optional (H, W, 2) C-contiguous float32 output: the whole image's
            sampling map, ``flow_to_map(flow)`` bit for bit (``p`` where no block covers the
            pixel), without the dense flow (what core/feedback.py warps the previous output
            with); the warp then reads its band.
        pixel_eq1: ``(H, e, min_depth_m)``: ``K R K^-1`` (3, 3) and ``K t`` (3,) of the
            ego-motion to frame k and the nearest accepted depth in camera k; needs
            ``depth_table``. None: the points' flows (``flow_table``) are copied.
        rho_table: With ``pixel_eq1``, :func:`inverse_depths` of ``depth_table`` if the
            caller has it (the same for every frame k); else computed here.

    Returns:
        Frame k warped onto frame t (its shape and dtype), or None without an image.

    Raises:
        ValueError: A ``sample_out`` of another shape or type.
    """
    row0, rows = winners.row0, winners.index.shape[0]
    if sample_out is not None:
        height, width = valid.shape
        check_sample_out(sample_out, (height, width), 'warp_frame')
        _grid_rows(sample_out, 0, row0)
        _grid_rows(sample_out, row0 + rows, height)
        sample = sample_out[row0:row0 + rows]
    elif image is not None:
        sample = _sample_buffer(rows, valid.shape[1])
    else:
        sample = _NO_MAP
    none = _NO_IMAGE
    if pixel_eq1 is None:
        _flow_kernel(winners.index, row0, flow_table, valid_table,
                     _NO_FLOW if flow is None else flow, valid, sample,
                     depth_table if depth is not None else _NO_TABLE,
                     none if depth is None else depth,
                     none if valid_float is None else valid_float)
    else:
        if depth_table is None:
            raise ValueError('warp_frame: pixel_eq1 needs the depth_table')
        H, e, min_depth = pixel_eq1
        if rho_table is None:
            rho_table = inverse_depths(depth_table)
        _eq1_kernel(winners.index, row0, depth_table, rho_table, valid_table,
                    np.ascontiguousarray(H, np.float64), np.ascontiguousarray(e, np.float64),
                    float(min_depth), _NO_FLOW if flow is None else flow, valid, sample,
                    none if depth is None else depth,
                    none if valid_float is None else valid_float)
    if image is None:
        return None
    warped = np.empty_like(image)
    warped[:row0] = image[:row0]
    warped[row0 + rows:] = image[row0 + rows:]
    if rows:
        cv2.remap(image, sample, None, cv2.INTER_LINEAR, dst=warped[row0:row0 + rows],
                  borderMode=cv2.BORDER_REPLICATE)
    return warped


def inverse_depths(depth_table: np.ndarray) -> np.ndarray:
    """Return the float64 ``1 / depth`` of a per-point depth table (0 where depth <= 0)."""
    depth_table = np.asarray(depth_table)
    return np.divide(1.0, depth_table, out=np.zeros(len(depth_table), np.float64),
                     where=depth_table > 0)


def check_sample_out(sample_out: np.ndarray, shape: tuple[int, int], caller: str) -> None:
    """Check a caller's whole-image sampling-map output: (H, W, 2) C-contiguous float32.

    Raises:
        ValueError: Another shape or type, or an array that cannot be written into.
    """
    height, width = shape
    if not (isinstance(sample_out, np.ndarray) and sample_out.dtype == np.float32
            and sample_out.shape == (height, width, 2) and sample_out.flags.c_contiguous
            and sample_out.flags.writeable):
        raise ValueError(f'{caller} sample_out must be a C-contiguous writeable float32 '
                         f'({height}, {width}, 2) array')


_NO_MAP = np.zeros((0, 0, 2), np.float32)
_NO_FLOW = _NO_MAP
_NO_IMAGE = np.zeros((0, 0), np.float32)
_NO_TABLE = np.zeros(0, np.float32)
_SAMPLE_BUFFERS = threading.local()


def _sample_buffer(rows: int, width: int) -> np.ndarray:
    """Return a (rows, width, 2) float32 scratch map, one buffer per thread, reused."""
    buffer = getattr(_SAMPLE_BUFFERS, 'map', None)
    if buffer is None or buffer.shape[1] != width or buffer.shape[0] < rows:
        buffer = _SAMPLE_BUFFERS.map = np.empty((max(rows, 1), width, 2), np.float32)
    return buffer[:rows]


@numba.njit(cache=True, nogil=True)
def _grid_rows(sample, y0, y1):  # pragma: no cover (compiled)
    # The sampling map of rows y0..y1 without a flow: each pixel's own coordinates.
    width = sample.shape[1]
    for y in range(y0, y1):
        yf = np.float32(y)
        for x in range(width):
            sample[y, x, 0] = np.float32(x)
            sample[y, x, 1] = yf


@numba.njit(cache=True, nogil=True)
def _band_outputs(index, row0, flow, valid, sample, depth,
                  valid_float):  # pragma: no cover (compiled)
    # The band's rows and which optional outputs were asked for (an empty array: not);
    # outside the band no block covers a pixel: plain fills (memsets) of those outputs.
    rows = index.shape[0]
    mapped = sample.shape[0] > 0
    with_flow = flow.shape[0] > 0
    with_depth, with_float = depth.shape[0] > 0, valid_float.shape[0] > 0
    for y0, y1 in ((0, row0), (row0 + rows, valid.shape[0])):
        if with_flow:
            flow[y0:y1] = 0.0
        valid[y0:y1] = False
        if with_depth:
            depth[y0:y1] = 0.0
        if with_float:
            valid_float[y0:y1] = 0.0
    return rows, mapped, with_flow, with_depth, with_float


@numba.njit(cache=True, nogil=True)
def _flow_kernel(index, row0, flow_table, valid_table, flow, valid, sample,
                 depth_table, depth, valid_float):  # pragma: no cover (compiled)
    height, width = valid.shape
    rows, mapped, with_flow, with_depth, with_float = _band_outputs(
        index, row0, flow, valid, sample, depth, valid_float)
    # The band, row by row: branch-free inner loops (the optional outputs in their own
    # passes over the row, which stays in the cache).
    for r in range(rows):
        y = r + row0
        yf = np.float32(y)
        winner = index[r]
        if mapped and with_flow:
            for x in range(width):
                i = winner[x]
                dx, dy = flow_table[i, 0], flow_table[i, 1]
                flow[y, x, 0] = dx
                flow[y, x, 1] = dy
                valid[y, x] = valid_table[i]
                # The sampling point as np.add(grid, flow) gives it (float32).
                sample[r, x, 0] = np.float32(x) + dx
                sample[r, x, 1] = yf + dy
        elif mapped:
            for x in range(width):
                i = winner[x]
                valid[y, x] = valid_table[i]
                sample[r, x, 0] = np.float32(x) + flow_table[i, 0]
                sample[r, x, 1] = yf + flow_table[i, 1]
        elif not with_flow:
            for x in range(width):
                valid[y, x] = valid_table[winner[x]]
        else:
            for x in range(width):
                i = winner[x]
                flow[y, x, 0] = flow_table[i, 0]
                flow[y, x, 1] = flow_table[i, 1]
                valid[y, x] = valid_table[i]
        if with_depth:
            for x in range(width):
                depth[y, x] = depth_table[winner[x]]
        if with_float:
            for x in range(width):
                valid_float[y, x] = np.float32(1.0) if valid[y, x] else np.float32(0.0)


@numba.njit(cache=True, nogil=True)
def _eq1_kernel(index, row0, depth_table, rho_table, valid_table, H, e, min_depth, flow,
                valid, sample, depth, valid_float):  # pragma: no cover (compiled)
    # Each pixel of the band: Eq. 1 at its own coordinates with its winner's inverse depth
    # rho = 1 / z, p_k ~ H p + e rho (H = K R K^-1, e = K t); the depth in camera k is
    # z (H p + e rho)_2, above min_depth where that third component is above min_depth rho;
    # rho 0 (no depth) is invalid. One reciprocal a pixel and selects, no branches in the
    # row loop.
    height, width = valid.shape
    rows, mapped, with_flow, with_depth, with_float = _band_outputs(
        index, row0, flow, valid, sample, depth, valid_float)
    zero, one = np.float32(0.0), np.float32(1.0)
    u_end, v_end = width - 0.5, height - 0.5
    for r in range(rows):
        y = r + row0
        yf = np.float32(y)
        winner = index[r]
        bx = H[0, 1] * y + H[0, 2]
        by = H[1, 1] * y + H[1, 2]
        bz = H[2, 1] * y + H[2, 2]
        for x in range(width):
            i = winner[x]
            rho = rho_table[i]
            w = H[2, 0] * x + bz + e[2] * rho
            inv_w = 1.0 / w
            u = (H[0, 0] * x + bx + e[0] * rho) * inv_w
            v = (H[1, 0] * x + by + e[1] * rho) * inv_w
            ok = (valid_table[i] & (rho > 0.0) & (w > min_depth * rho) & (u >= -0.5)
                  & (u < u_end) & (v >= -0.5) & (v < v_end))
            dx = np.float32(u - x) if ok else zero
            dy = np.float32(v - y) if ok else zero
            valid[y, x] = ok
            if with_flow:
                flow[y, x, 0] = dx
                flow[y, x, 1] = dy
            if mapped:
                # The sampling point as np.add(grid, flow) gives it (float32).
                sample[r, x, 0] = np.float32(x) + dx
                sample[r, x, 1] = yf + dy
            if with_depth:
                depth[y, x] = depth_table[i]
            if with_float:
                valid_float[y, x] = one if ok else zero


def warp_blocks(uv: np.ndarray, flow: np.ndarray, depth: np.ndarray, block: int,
                size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Copy each point's flow to its b x b block, the nearer point winning overlaps.

    Args:
        uv: (M, 2) float pixel coordinates of the points in frame t.
        flow: (M, 2) float32 per-point flow to frame k (dx, dy) in pixels.
        depth: (M,) float depth of the points in frame t, m.
        block: Odd block size in 1..15.
        size: (width, height).

    Returns:
        ``(flow, valid, depth)``: (H, W, 2) float32 dense flow (0 where invalid), (H, W) bool
        validity, (H, W) float32 depth of the winning point (0 where invalid).
    """
    winners = block_winners(uv, depth, block, size)
    return (winners.gather(np.asarray(flow, np.float32)), winners.valid(),
            winners.gather(np.asarray(depth, np.float32)))


def flow_to_map(flow: np.ndarray, row0: int = 0) -> np.ndarray:
    """Return the absolute sampling map ``p + flow(p)`` for :func:`cv2.remap`.

    Args:
        flow: (rows, W, 2) float32 flow of a band of rows starting at image row ``row0``.
        row0: Image row of the first band row.

    Returns:
        (rows, W, 2) float32 map (x, y) in frame-k pixel coordinates.
    """
    rows, width = flow.shape[:2]
    grid = np.empty((rows, width, 2), np.float32)
    grid[..., 0] = np.arange(width, dtype=np.float32)[None, :]
    grid[..., 1] = np.arange(row0, row0 + rows, dtype=np.float32)[:, None]
    grid += flow
    return grid


def backward_warp(image: np.ndarray, flow: np.ndarray, valid: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Warp temporal frame k onto frame t: ``warped(p) = image(p + flow(p))``, bilinear.

    Args:
        image: (H, W) or (H, W, C) frame k (any dtype cv2.remap takes, e.g. uint8).
        flow: (H, W, 2) float32 flow on frame t's grid.
        valid: (H, W) bool flow validity.

    Returns:
        ``(warped, mask)``: the warped frame (same shape and dtype as ``image``; 0 where the
        mask is False) and the (H, W) bool mask: valid flow whose target lies inside frame k.
    """
    height, width = image.shape[:2]
    sample = flow_to_map(np.asarray(flow, np.float32))
    warped = cv2.remap(image, sample, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    mask = (valid & (sample[..., 0] >= 0) & (sample[..., 0] <= width - 1)
            & (sample[..., 1] >= 0) & (sample[..., 1] <= height - 1))
    warped[~mask] = 0
    return warped, mask
