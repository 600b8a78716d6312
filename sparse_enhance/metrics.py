"""Image quality metrics: the one definition of PSNR and SSIM for every tool.

PSNR: ``10 log10(peak^2 / MSE)`` with the MSE in float64 over every value given (all pixels
and channels), inf for identical images. SSIM: :func:`skimage.metrics.structural_similarity`
with the settings of Wang et al. 2004 (:data:`SSIM_SETTINGS`: an 11x11 Gaussian window of
sigma 1.5, population covariances, over the three channels of an 8-bit RGB image).

No ROS or torch imports; training computes its MSE on tensors and calls
:func:`psnr_from_mse`.
"""

import math
from typing import Any

import numpy as np

#: Peak value of 8-bit images.
PEAK_U8 = 255.0
#: Keyword arguments of skimage.metrics.structural_similarity for (H, W, 3) uint8 images:
#: the Gaussian-weighted SSIM of Wang et al. 2004 (the figures of docs/results.md).
SSIM_SETTINGS: dict[str, Any] = {'channel_axis': 2, 'data_range': 255, 'gaussian_weights': True,
                                 'sigma': 1.5, 'use_sample_covariance': False}


def psnr_from_mse(mse: float, peak: float = PEAK_U8) -> float:
    """Return the PSNR in dB of a mean squared error.

    Args:
        mse: Mean squared error (>= 0), in the units of ``peak`` squared.
        peak: Largest signal value (255 for 8-bit images, 1 for images in [0, 1]).

    Returns:
        ``10 log10(peak^2 / mse)``; inf when ``mse`` is 0.
    """
    return math.inf if mse == 0 else 10.0 * math.log10(peak ** 2 / mse)


def psnr(output: np.ndarray, target: np.ndarray, peak: float = PEAK_U8) -> float:
    """Return the PSNR in dB of two same-shape images (MSE over all values, float64).

    Args:
        output: Image of any shape and numeric dtype (e.g. (H, W, 3) uint8).
        target: Reference of the same shape.
        peak: Largest signal value (default 255: 8-bit images).

    Returns:
        PSNR in dB (inf for identical images).
    """
    mse = float(np.mean((output.astype(np.float64) - target.astype(np.float64)) ** 2))
    return psnr_from_mse(mse, peak)


def ssim(output: np.ndarray, target: np.ndarray) -> float:
    """Return the SSIM of two (H, W, 3) uint8 images with :data:`SSIM_SETTINGS`.

    Args:
        output: (H, W, 3) uint8 image, both sides at least 11 pixels.
        target: (H, W, 3) uint8 reference.

    Returns:
        Mean SSIM in [-1, 1] (1 for identical images).
    """
    from skimage.metrics import structural_similarity
    return float(structural_similarity(target, output, **SSIM_SETTINGS))


def psnr_ssim(output: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Return (:func:`psnr`, :func:`ssim`) of an (H, W, 3) uint8 image against its reference."""
    return psnr(output, target), ssim(output, target)
