"""Blind Gaussian deconvolution of a frame: the deblur networks' frame-t input. No ROS, no torch.

The deblur networks work at 1/4 resolution and write their residual through a pixel shuffle;
a small network of that kind (47 k parameters, in the 10 Hz budget) deblurs far less than a
linear deconvolution with the right kernel (docs/results.md, "A blind Wiener deconvolution
before the deblur networks"). So frame t reaches the networks deconvolved:

1. :func:`estimate_blur_sigma`: the Gaussian blur of a frame from its strongest edges. For a
   step edge blurred by a Gaussian of sigma s, blurring again by sigma r lowers the peak
   gradient by ``R = sqrt(s^2 + r^2) / s``, so ``s = r / sqrt(R^2 - 1)``; R is the median
   ratio over the 2 % of pixels with the largest gradient (Sobel on the grey image, r = 2 px).
   The estimate includes the camera's own blur and the Sobel's: ``SHARP_SIGMA`` (0.86 px,
   measured on the sharp training frames of drive 0052), so the blur to undo is
   ``sqrt(s^2 - SHARP_SIGMA^2)``.
2. :func:`wiener_deconvolve`: the Wiener filter ``H / (H^2 + lambda)`` of that Gaussian's
   transfer function H, in the Fourier domain (``cv2.dft``), on the frame reflect-padded by
   ``PAD`` px, per colour channel; ``WIENER_LAMBDA`` 1e-3 was picked on the training frames
   (blurs sigma 1, 2, 3). Rounded and clipped to uint8, as a frame.
3. :func:`blind_deconvolve` keeps the deconvolution only where it does not ring: where the blur
   is no Gaussian (a long motion blur, a defocus disk) the Gaussian's inverse amplifies
   frequencies the true blur wiped out or inverted, and the result's gradients lose their
   sparsity (:func:`gradient_sparsity`, the l1 / l2 ratio of Krishnan et al. 2011); there the
   frame goes on as it is. The networks are trained on the degradation family through this
   same function (data/degrade.py: Gaussian, motion and steady blurs), so they learn what
   either input needs.
"""

import functools
import math

import cv2
import numpy as np

#: Reblur sigma of the estimate, px.
REBLUR_SIGMA = 2.0
#: Share of pixels (the largest gradients) the estimate reads.
EDGE_SHARE = 0.02
#: What :func:`estimate_blur_sigma` gives on a sharp frame (the camera's own blur and the
#: Sobel's): 0.857 / 0.876 px on the sharp training frames of drive 0052 (sample 0-9 /
#: kitti_raw_more 0-27).
SHARP_SIGMA = 0.86
#: Blurs (sigma, px) below this are left as they are; above ``MAX_SIGMA`` clamped to it.
MIN_SIGMA = 0.3
MAX_SIGMA = 4.0
#: The estimate's rounding (px) before the filter is built: a steady blur reuses one filter.
SIGMA_STEP = 0.02
#: Wiener regularisation (on the [0, 1] transfer function).
WIENER_LAMBDA = 1e-3
#: Reflect padding before the (periodic) Fourier transform, px.
PAD = 32
#: The largest :func:`gradient_sparsity` of the deconvolution over the frame's that
#: :func:`blind_deconvolve` keeps. On the sharp training frames of drive 0052 (sample 0-9)
#: blurred by Gaussians of sigma 0.5-3 px the ratio is 0.98-1.03, with a 5-7 px motion blur
#: after a Gaussian (where the deconvolution still gains) 1.01-1.05; with an 11 px motion blur,
#: a 9 px one after sigma 0.7 or a defocus disk of radius 3 px (where it loses 0.7-8 dB)
#: 1.12-1.22.
MAX_SPARSITY_RATIO = 1.08


def _grey_gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the float32 grey frame and its Sobel x and y gradients (RGB or grey uint8)."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    grey = grey.astype(np.float32)
    return grey, cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1)


def _estimate(grey: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> float:
    """Return :func:`estimate_blur_sigma` from the grey frame and its gradients."""
    if min(grey.shape) < 8:
        return 0.0
    sharp = cv2.magnitude(gx, gy)
    reblurred = cv2.GaussianBlur(grey, (0, 0), REBLUR_SIGMA)
    blurred = cv2.magnitude(cv2.Sobel(reblurred, cv2.CV_32F, 1, 0),
                            cv2.Sobel(reblurred, cv2.CV_32F, 0, 1))
    flat = sharp.ravel()
    rank = min(int(flat.size * (1 - EDGE_SHARE)), flat.size - 1)
    threshold = float(np.partition(flat, rank)[rank])
    edges = sharp > max(threshold, 1e-3)
    if np.count_nonzero(edges) < 16:
        return 0.0
    ratio = float(np.median(sharp[edges] / np.maximum(blurred[edges], 1e-6)))
    if ratio <= 1.0 + 1e-6:
        return MAX_SIGMA
    total = REBLUR_SIGMA / math.sqrt(ratio * ratio - 1.0)
    return math.sqrt(max(total * total - SHARP_SIGMA * SHARP_SIGMA, 0.0))


def estimate_blur_sigma(image: np.ndarray) -> float:
    """Return the Gaussian blur (sigma, px) of an RGB uint8 frame beyond a sharp frame's.

    Args:
        image: (h, w, 3) RGB or (h, w) grey, uint8.

    Returns:
        sigma >= 0 (0: as sharp as a sharp frame, or no edges to tell).
    """
    return _estimate(*_grey_gradients(image))


def _filter_sigma(sigma: float) -> float:
    """Return the sigma the filter is built for: rounded to ``SIGMA_STEP``, at most MAX_SIGMA."""
    return min(round(float(sigma) / SIGMA_STEP) * SIGMA_STEP, MAX_SIGMA)


@functools.lru_cache(maxsize=8)
def _filter_spectrum(height: int, width: int, sigma: float, lam: float) -> np.ndarray:
    """Return the Wiener filter of a Gaussian on the (height, width) DFT grid, packed (CCS).

    ``cv2.dft``'s packed layout of a real array's spectrum, for ``cv2.mulSpectrums``: the
    DFT of the filter's (real, even) kernel. Cached per size and sigma (sigma is rounded to
    ``SIGMA_STEP`` by the caller, so a steady video reuses one).
    """
    fy = np.fft.fftfreq(height)[:, None]
    fx = np.fft.fftfreq(width)[None, :]
    H = np.exp(-2 * math.pi ** 2 * sigma * sigma * (fx * fx + fy * fy))
    kernel = np.real(np.fft.ifft2(H / (H * H + lam))).astype(np.float32)
    return cv2.dft(kernel)


def wiener_deconvolve(image: np.ndarray, sigma: float, lam: float = WIENER_LAMBDA
                      ) -> np.ndarray:
    """Return the Wiener deconvolution of a Gaussian blur of ``sigma`` px, uint8.

    Args:
        image: (h, w, 3) or (h, w) uint8.
        sigma: The blur's sigma, px (rounded to ``SIGMA_STEP``; below ``MIN_SIGMA``: a copy
            of the image; above ``MAX_SIGMA``: ``MAX_SIGMA``).
        lam: Regularisation.

    Returns:
        An array of the image's shape, uint8 (rounded, clipped).
    """
    image = np.asarray(image)
    sigma = _filter_sigma(sigma)
    if sigma < MIN_SIGMA:
        return image.copy()
    height, width = image.shape[:2]
    ph = cv2.getOptimalDFTSize(height + 2 * PAD)
    pw = cv2.getOptimalDFTSize(width + 2 * PAD)
    # Reflect to PAD and beyond to the fast DFT size (the extra rows / columns also reflected).
    padded = cv2.copyMakeBorder(image, PAD, ph - height - PAD, PAD, pw - width - PAD,
                                cv2.BORDER_REFLECT)
    filt = _filter_spectrum(ph, pw, sigma, float(lam))
    planes = cv2.split(padded) if padded.ndim == 3 else [padded]
    out = []
    for plane in planes:
        spectrum = cv2.mulSpectrums(cv2.dft(plane.astype(np.float32)), filt, 0)
        restored = cv2.idft(spectrum, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)
        # Round half away from zero like np.round's nearest (values >= 0 after the clip).
        out.append(np.clip(restored[PAD:PAD + height, PAD:PAD + width], 0, 255))
    result = out[0] if len(out) == 1 else cv2.merge(out)
    return np.round(result).astype(np.uint8)


def _sparsity(gx: np.ndarray, gy: np.ndarray) -> float:
    l2 = math.hypot(cv2.norm(gx, cv2.NORM_L2), cv2.norm(gy, cv2.NORM_L2))
    if l2 == 0.0:
        return 0.0
    return (cv2.norm(gx, cv2.NORM_L1) + cv2.norm(gy, cv2.NORM_L1)) / l2


def gradient_sparsity(image: np.ndarray) -> float:
    """Return ``|grad|_1 / |grad|_2`` of a grey (or RGB) uint8 image (Sobel; Krishnan et al.).

    Lower for a sharp frame of few strong edges; higher where a deconvolution rings (the
    ringing spreads gradient energy over many pixels). 0 for a flat image.
    """
    return _sparsity(*_grey_gradients(image)[1:])


def blind_deconvolve(image: np.ndarray) -> np.ndarray:
    """Return frame ``image`` deconvolved with its estimated Gaussian blur (uint8).

    Unless the deconvolution rings: where its :func:`gradient_sparsity` exceeds the frame's
    by more than ``MAX_SPARSITY_RATIO`` the blur is no Gaussian (a long motion blur, a
    defocus disk: the Gaussian's inverse amplifies where their transfer function is near zero
    or negative) and the frame is returned as it is. The frame's grey gradients serve both
    the estimate and the check.
    """
    grey, gx, gy = _grey_gradients(image)
    sigma = _estimate(grey, gx, gy)
    if _filter_sigma(sigma) < MIN_SIGMA:
        return np.array(image, copy=True)      # nothing to undo: no filter, no check
    out = wiener_deconvolve(image, sigma)
    before = _sparsity(gx, gy)
    if before > 0.0 and gradient_sparsity(out) > MAX_SPARSITY_RATIO * before:
        return np.array(image, copy=True)
    return out
