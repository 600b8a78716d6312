"""Blocked warping (the paper's Sec. 3.2) and the backward warp of a temporal frame.

Each projected point's flow is copied to its b x b block of pixels; where blocks overlap the
nearer point wins. This is a z-buffer of depth keys (see
:mod:`sparse_enhance.core.projection`) followed by a b x b min-filter (``cv2.erode`` on the
float64 keys): at every pixel it leaves the key, and so the index, of the nearest point whose
block covers the pixel. Only the band of rows that holds points is processed.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from sparse_enhance.core.projection import decode_index, depth_keys, key_image, pixel_of
from sparse_enhance.errors import ConfigError

MAX_BLOCK = 15


@dataclass(frozen=True)
class BlockWinners:
    """Which point each pixel copies its flow from, on a band of rows of the image.

    Attributes:
        index: (rows, W) int64 index of the winning point per pixel of the band; a value
            >= ``count`` where no block covers the pixel (gathers clip it onto one extra
            table row).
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

    def gather_band(self, values: np.ndarray, empty: float = 0.0) -> np.ndarray:
        """As :meth:`gather`, on the band only: (rows, W) or (rows, W, C)."""
        values = np.asarray(values)
        out = np.empty(self.index.shape + values.shape[1:], values.dtype)
        self._take(values, empty, out)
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

    Args:
        col: (M,) int columns in [0, W).
        row: (M,) int rows in [0, H).
        depth: (M,) float depth in m.
        block: Odd block size in 1..15.
        size: (width, height).
        single: Also return the per-pixel (b = 1) z-buffer winners, at no extra scatter.

    Returns:
        ``(blocked, single_or_none)`` :class:`BlockWinners`.

    Raises:
        ConfigError: On an even or out-of-range block size.
    """
    if block % 2 != 1 or not 1 <= block <= MAX_BLOCK:
        raise ConfigError(f'block size must be odd and in 1..{MAX_BLOCK}, got {block}')
    width, height = size
    count = len(depth)
    if count == 0:
        empty = BlockWinners(np.zeros((0, width), np.int64), 0, 0, size)
        return empty, (empty if single else None)
    radius = block // 2
    row0 = max(int(row.min()) - radius, 0)
    row1 = min(int(row.max()) + radius + 1, height)
    keys = key_image(col, row, depth_keys(depth), width, row1 - row0, row0)
    single_winners = None
    if block == 1:
        single_winners = BlockWinners(_clip_empty(decode_index(keys, in_place=True), count),
                                      row0, count, size)
        return single_winners, (single_winners if single else None)
    # Rectangular kernels are separable in OpenCV; the constant border is +max, so pixels
    # near the border only see the points inside the image.
    blocked = cv2.erode(keys, np.ones((block, block), np.uint8))
    if single:
        single_winners = BlockWinners(_clip_empty(decode_index(keys, in_place=True), count),
                                      row0, count, size)
    return (BlockWinners(_clip_empty(decode_index(blocked, in_place=True), count), row0,
                         count, size), single_winners)


def _clip_empty(index: np.ndarray, count: int) -> np.ndarray:
    # Empty pixels decode to MAX_POINTS (>= count); take(mode='clip') maps them onto the
    # extra table row at ``count``, so no pass over the image is spent on them here.
    return index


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
