"""Recursive temporal feedback: the previous enhanced frame, warped, blended into the next.

A network that sees frames t-1, t, t+1 averages three noisy observations of a static pixel at
best. Its previous *output* already holds what it made of the frames before, so blending that
output, warped onto frame t with the flow the front-end warps frame t-1 with (fill included),
into the output of frame t accumulates every earlier frame with exponentially decaying weight
(a recursive temporal filter, as real-time renderers accumulate frames; not in the paper).
Two guards keep a wrong flow (a moving vehicle, a depth edge, a wrong fill) from smearing:

- the weight is the gain times the photometric agreement of the warped previous output with
  frame t's output (:func:`~sparse_enhance.core.flow.photometric_confidence` over 2 x 2
  cells, tolerance :data:`AGREEMENT_SIGMA`): the outputs are denoised, so this check is sharp
  where the same check on the noisy inputs is not; 0 where the warp has no flow;
- the warped previous output is clamped to the range of frame t's output in each pixel's
  3 x 3 neighbourhood widened by ``clamp`` levels (neighbourhood clamping), so it can pull a
  pixel only towards what frame t's own output allows.

The gain follows the noise of the input (:func:`noise_level`, :func:`noise_gain`): averaging
pays where the noise is strong, while at low noise the sub-pixel errors of the warp blur more
detail than the averaging removes noise (drive 0052 at sigma 5: -0.64 dB with the full gain),
so the gain ramps from 0 to all of it between :data:`NOISE_RAMP` grey levels of the estimate.

What it buys is measured in docs/results.md ("Recursive temporal feedback"): denoising gains;
deblurring loses and super-resolution gains nothing (their remaining errors are the same in
every frame, and the warp's interpolation only blurs them), so the option ships on for
denoising only. No ROS.
"""

import threading

import cv2
import numba
import numpy as np

from sparse_enhance.core.flow import photometric_confidence

#: The 3 x 3 neighbourhood of the clamp.
_KERNEL = np.ones((3, 3), np.uint8)
#: Scratch images per thread, reused while the frame size stays (fresh full-resolution arrays
#: every frame cost as much as the work here: page faults).
_SCRATCH = threading.local()


def _scratch(height: int, width: int) -> dict[str, np.ndarray]:
    """Return this thread's scratch images for frames of (height, width)."""
    buffers = getattr(_SCRATCH, 'buffers', None)
    if buffers is None or buffers['low'].shape[:2] != (height, width):
        buffers = _SCRATCH.buffers = {
            'rgba': np.empty((height, width, 4), np.uint8),
            'warped': np.empty((height, width, 4), np.uint8),
            'low': np.empty((height, width, 3), np.uint8),
            'high': np.empty((height, width, 3), np.uint8)}
    return buffers


#: The noise estimate (grey levels, :func:`noise_level`) below which the feedback is off and
#: above which it has its whole gain, linear between: tuned on drive 0052 (its Gaussian noise
#: sigma 5 / 10 / 15 per channel reads 3.6 / 6.5 / 9.4 there, the clean frames 1.2;
#: docs/results.md).
NOISE_RAMP = (4.0, 9.0)
#: Immerkaer's noise-estimation kernel (a difference of two Laplacians, blind to planes;
#: ``_noise_kernel`` applies it, this is its definition for tests and readers).
NOISE_KERNEL = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.int32)


def noise_level(image: np.ndarray, row_step: int = 1) -> float:
    """Estimate the noise sigma of a uint8 RGB frame's grey image, in grey levels.

    Immerkaer's fast estimate (1996): ``sqrt(pi / 2) / 6`` times the mean absolute response
    of the grey image to :data:`NOISE_KERNEL` (borders left out; a numba kernel, ~0.4 ms at
    KITTI size). Texture adds a little (about 1.2 levels on clean KITTI frames); white noise of
    sigma s per channel reads about 0.67 s (the grey weights average it).

    Args:
        image: (H, W, 3) uint8 RGB frame (H, W >= 3).
        row_step: Measure every ``row_step``-th row only (1: every row).

    Returns:
        The estimate, grey levels of 255.
    """
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    total, count = _noise_kernel(grey, row_step)
    return float(np.sqrt(np.pi / 2) / 6 * total / max(count, 1))


@numba.njit(cache=True, nogil=True)
def _noise_kernel(grey, row_step):  # pragma: no cover (compiled)
    # Sum of |response to [1, -2, 1] across times [1, -2, 1] down| over every row_step-th
    # interior row, and the number of pixels summed.
    height, width = grey.shape
    total = 0
    count = 0
    for y in range(1, height - 1, row_step):
        for x in range(1, width - 1):
            r = np.int32(0)
            for dy, wy in ((-1, 1), (0, -2), (1, 1)):
                row = grey[y + dy]
                r += wy * (np.int32(row[x - 1]) - 2 * np.int32(row[x]) + np.int32(row[x + 1]))
            total += abs(r)
            count += 1
    return total, count


def noise_gain(level: float) -> float:
    """Return the share of the feedback gain at a noise estimate: 0 .. 1 along NOISE_RAMP."""
    low, high = NOISE_RAMP
    return float(min(max((level - low) / (high - low), 0.0), 1.0))


#: Grey-level tolerance of the agreement check (fraction of 255) and its cell, pixels: tuned on
#: the recorded outputs of both real drives (docs/results.md).
AGREEMENT_SIGMA = 0.025
AGREEMENT_SCALE = 2


def temporal_feedback(output: np.ndarray, previous: np.ndarray, sample_map: np.ndarray,
                      valid: np.ndarray, gain: float, clamp: int, *,
                      out: 'np.ndarray | None' = None) -> np.ndarray:
    """Blend the previous enhanced frame, warped onto frame t and clamped, into frame t's output.

    ``warped = previous(sample_map)`` (bilinear, border replicated), clamped per channel to
    ``[min - clamp, max + clamp]`` of ``output`` over each pixel's 3 x 3 neighbourhood; the
    result is ``output + w * (clamped - output)``, rounded to nearest (halves up), uint8, with
    ``w = gain * photometric_confidence(output, warped, valid)`` (:data:`AGREEMENT_SCALE`,
    :data:`AGREEMENT_SIGMA`), 0 where ``valid`` is False.

    Args:
        output: (H, W, 3) uint8 enhanced frame t (RGB).
        previous: (H, W, 3) uint8 enhanced frame t-1 (the result of this function for it, so
            that the feedback recurses).
        sample_map: (H, W, 2) float32 absolute sampling map: pixel p of frame t is seen at
            ``sample_map[p]`` in frame t-1 (``p + flow``).
        valid: (H, W) bool: the pixels with a flow to frame t-1 (LiDAR or fill).
        gain: Largest blend weight, in [0, 1).
        clamp: Levels the clamp range is widened by, >= 0.
        out: Optional C-contiguous writeable (H, W, 3) uint8 array for the result; may be
            ``output`` itself (the clamp range is taken first and each pixel is read before
            it is written): no new full-resolution array, whose page faults cost as much as
            the blend.

    Returns:
        (H, W, 3) uint8 frame t with the feedback (``out``, or a new array).

    Raises:
        ValueError: On shapes or types that do not match.
    """
    if output.dtype != np.uint8 or previous.dtype != np.uint8:
        raise ValueError('temporal_feedback takes uint8 images')
    if output.shape != previous.shape or output.ndim != 3 or output.shape[2] != 3:
        raise ValueError(f'output {output.shape} and previous {previous.shape} must be one '
                         '(H, W, 3) shape')
    height, width = output.shape[:2]
    if sample_map.shape != (height, width, 2) or valid.shape != (height, width):
        raise ValueError(f'sample_map {sample_map.shape} / valid {valid.shape} do not fit '
                         f'an image of {width}x{height}')
    if clamp < 0:
        raise ValueError(f'clamp must be >= 0, got {clamp}')
    if not 0.0 <= gain < 1.0:
        raise ValueError(f'feedback gain must be in [0, 1), got {gain}')
    if out is not None and not (out.shape == output.shape and out.dtype == np.uint8
                                and out.flags.c_contiguous and out.flags.writeable):
        raise ValueError('out must be a C-contiguous writeable uint8 array of the output shape')
    output = np.ascontiguousarray(output)
    scratch = _scratch(height, width)
    # RGBA: cv2.remap reads four channels about 2.5x faster than three (the agreement and
    # the blend take RGBA as it is).
    rgba = cv2.cvtColor(np.ascontiguousarray(previous), cv2.COLOR_RGB2RGBA,
                        dst=scratch['rgba'])
    warped = cv2.remap(rgba, np.ascontiguousarray(sample_map, np.float32), None,
                       cv2.INTER_LINEAR, dst=scratch['warped'], borderMode=cv2.BORDER_REPLICATE)
    weight = photometric_confidence(output, warped, valid, scale=AGREEMENT_SCALE,
                                    sigma=AGREEMENT_SIGMA)
    weight *= np.float32(gain)
    low = cv2.erode(output, _KERNEL, dst=scratch['low'], borderType=cv2.BORDER_REPLICATE)
    high = cv2.dilate(output, _KERNEL, dst=scratch['high'], borderType=cv2.BORDER_REPLICATE)
    if out is None:
        out = np.empty_like(output)
    _blend_kernel(output, warped, low, high, np.ascontiguousarray(weight, np.float32),
                  np.int32(min(clamp, 255)), out)
    return out


@numba.njit(cache=True, nogil=True)
def _blend_kernel(output, warped, low, high, weight, clamp, out):  # pragma: no cover
    # Row by row on flat views of the C-contiguous (H, W, 3) arrays (several times faster
    # than 3-D indexing); ``warped`` is the RGBA warp, its first three channels read.
    # Weight 0 gives output exactly (v + 0 * d + 0.5, truncated), and every value is >= 0,
    # so truncating v + 0.5 rounds to nearest.
    height, width = weight.shape
    for y in range(height):
        value_row, low_row, high_row = output[y].ravel(), low[y].ravel(), high[y].ravel()
        out_row, weight_row, warped_row = out[y].ravel(), weight[y], warped[y]
        for x in range(width):
            w = weight_row[x]
            for c in range(3):
                i = 3 * x + c
                value = np.int32(value_row[i])
                previous = min(max(np.int32(warped_row[x, c]), np.int32(low_row[i]) - clamp),
                               np.int32(high_row[i]) + clamp)
                blended = np.float32(value) + w * np.float32(previous - value)
                out_row[i] = np.uint8(np.int32(blended + np.float32(0.5)))
