"""The degradations of the three enhancement tasks, defined once for training, evaluation and bags.

Images are H x W x 3 (RGB) or H x W uint8; every function returns a new uint8 array.

- ``sr`` (super-resolution, as VESPCN): the HR frame is cropped from the top-left to multiples
  of ``sr_scale`` = 4 (KITTI 1242x375 -> 1240x372), then downscaled 4x with antialiased
  bicubic interpolation (PIL ``BICUBIC``, a = -0.5 with the kernel widened by the scale factor:
  MATLAB's ``imresize``) -> 310x93. The LR intrinsics follow the pixel-centre convention:
  ``fx' = fx / 4``, ``cx' = (cx + 0.5) / 4 - 0.5`` (same for y); the crop keeps the origin, so
  it does not change K. The ground truth is the cropped HR frame. Training and evaluation are
  the same (no random parameter).
- ``deblur`` (as EDVR): isotropic Gaussian blur, OpenCV ``GaussianBlur`` with
  ``BORDER_REFLECT``, kernel size ``2 * ceil(3 sigma) + 1``. Every frame gets its own sigma
  (``blur_per_frame``, the default): U[1.0, 3.0] px for training, U[1.5, 2.5] px for
  evaluation (from the frame's rng). The ground truth is the sharp frame. Why per frame: a
  video's blur changes from frame to frame (shake, speed, exposure); under one blur for
  every frame the temporal frames are exactly as blurred as frame t and carry nothing a
  single-frame net lacks -- measured here: DIS-flow's net, whose alignment is good, also
  lost to the single-frame net then (26.02 vs 26.17 dB on the real drive). The fixed
  protocol (one sigma for every frame: ``blur_per_frame=False``; training draws one sigma a
  sample, evaluation uses 2.0 px, a 13x13 kernel) stays available (``eval --blur fixed``).
- ``denoise`` (as DVDnet): additive white Gaussian noise on the [0, 1] scale, sigma ~
  U[5, 40] / 255 for training, 20 / 255 for evaluation, then clipped to [0, 1] and rounded to
  uint8. The ground truth is the clean frame.

Randomness comes only from the ``rng`` argument. Training (``train=True``) draws sigma first
(``rng.uniform(low, high)``) and then, for denoising, the noise (``rng.standard_normal``,
float32). Evaluation uses the fixed sigmas; its noise comes from ``rng`` or, where none is
given, from ``np.random.default_rng(0)`` so that every evaluation sees the same noise.
"""

from dataclasses import dataclass
import math

import cv2
import numpy as np
from PIL import Image

from sparse_enhance.errors import ConfigError

TASKS = ('sr', 'deblur', 'denoise')


@dataclass(frozen=True)
class DegradeConfig:
    """Parameters of the degradations (see the module docstring).

    Attributes:
        sr_scale: Super-resolution factor (integer, >= 2).
        blur_sigma_train: (low, high) px, the uniform range of the training blur sigma.
        blur_sigma_eval: Blur sigma in px for evaluation under the fixed protocol.
        blur_sigma_eval_range: (low, high) px, the per-frame evaluation blur sigma.
        blur_per_frame: Each frame its own blur sigma (True) or the fixed protocol.
        noise_sigma_train: (low, high), the uniform range of the training noise sigma (0-1 scale).
        noise_sigma_eval: Noise sigma for evaluation (0-1 scale).
    """

    sr_scale: int = 4
    blur_sigma_train: tuple[float, float] = (1.0, 3.0)
    blur_sigma_eval: float = 2.0
    blur_sigma_eval_range: tuple[float, float] = (1.5, 2.5)
    blur_per_frame: bool = True
    noise_sigma_train: tuple[float, float] = (5 / 255, 40 / 255)
    noise_sigma_eval: float = 20 / 255

    def __post_init__(self) -> None:
        if int(self.sr_scale) != self.sr_scale or self.sr_scale < 2:
            raise ConfigError(f'sr_scale must be an integer >= 2, got {self.sr_scale}')
        for name in ('blur_sigma_train', 'blur_sigma_eval_range', 'noise_sigma_train'):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ConfigError(f'{name} must be (low, high) with 0 < low <= high, '
                                  f'got {getattr(self, name)}')
        for name in ('blur_sigma_eval', 'noise_sigma_eval'):
            if not getattr(self, name) > 0:
                raise ConfigError(f'{name} must be > 0, got {getattr(self, name)}')


def _check_image(image: np.ndarray, *, allow_float: bool = False) -> np.ndarray:
    image = np.asarray(image)
    dtypes = (np.uint8, np.float32) if allow_float else (np.uint8,)
    if image.dtype not in dtypes:
        raise ConfigError(f'image must be {" or ".join(np.dtype(d).name for d in dtypes)}, '
                          f'got {image.dtype}')
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ConfigError(f'image must be H x W or H x W x 3, got shape {image.shape}')
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ConfigError(f'image is empty: shape {image.shape}')
    return image


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ConfigError(f'unknown task {task!r}; expected one of {", ".join(TASKS)}')


def crop_to_multiple(image: np.ndarray, multiple: int = 4) -> np.ndarray:
    """Crop from the top-left so that H and W are multiples of ``multiple``.

    Args:
        image: H x W x 3 or H x W uint8.
        multiple: The factor (>= 1).

    Returns:
        (H - H % multiple) x (W - W % multiple) [x 3] uint8, a contiguous copy.

    Raises:
        ConfigError: On a bad image, or one smaller than ``multiple``.
    """
    image = _check_image(image)
    if multiple < 1:
        raise ConfigError(f'multiple must be >= 1, got {multiple}')
    height, width = image.shape[:2]
    if height < multiple or width < multiple:
        raise ConfigError(f'image {width}x{height} is smaller than the multiple {multiple}')
    return np.array(image[:height - height % multiple, :width - width % multiple])


def _resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    pil = Image.fromarray(np.ascontiguousarray(image))
    return np.asarray(pil.resize((width, height), Image.Resampling.BICUBIC)).copy()


def downscale_bicubic(image: np.ndarray, scale: int = 4) -> np.ndarray:
    """Downscale by an integer factor with antialiased bicubic interpolation (MATLAB imresize).

    Args:
        image: H x W x 3 or H x W uint8, H and W multiples of ``scale``.
        scale: The factor.

    Returns:
        H/scale x W/scale [x 3] uint8.

    Raises:
        ConfigError: On a bad image or sizes that are not multiples of ``scale``.
    """
    image = _check_image(image)
    height, width = image.shape[:2]
    if scale < 1 or height % scale or width % scale:
        raise ConfigError(f'image {width}x{height} is not a multiple of the scale {scale}; '
                          'crop it with crop_to_multiple() first')
    return _resize(image, width // scale, height // scale)


def upscale_bicubic(image: np.ndarray, scale: int = 4) -> np.ndarray:
    """Upscale by an integer factor with bicubic interpolation (the SR 'bicubic' baseline).

    Args:
        image: h x w x 3 or h x w uint8.
        scale: The factor.

    Returns:
        h*scale x w*scale [x 3] uint8.

    Raises:
        ConfigError: On a bad image or scale.
    """
    image = _check_image(image)
    if scale < 1:
        raise ConfigError(f'scale must be >= 1, got {scale}')
    height, width = image.shape[:2]
    return _resize(image, width * scale, height * scale)


def blur_kernel_size(sigma: float) -> int:
    """Return the Gaussian kernel size ``2 * ceil(3 sigma) + 1`` used for ``sigma``."""
    return 2 * math.ceil(3.0 * sigma) + 1


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Blur with an isotropic Gaussian (kernel ``2 ceil(3 sigma) + 1``, reflected border).

    Args:
        image: H x W x 3 or H x W, uint8 (rounded result) or float32.
        sigma: Standard deviation in px (> 0).

    Returns:
        The blurred image, same shape and dtype.

    Raises:
        ConfigError: On a bad image or sigma.
    """
    image = _check_image(image, allow_float=True)
    if not sigma > 0:
        raise ConfigError(f'blur sigma must be > 0, got {sigma}')
    size = blur_kernel_size(sigma)
    return cv2.GaussianBlur(np.ascontiguousarray(image), (size, size), sigmaX=sigma,
                            sigmaY=sigma, borderType=cv2.BORDER_REFLECT)


def add_noise(image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Add white Gaussian noise of std ``sigma`` on the [0, 1] scale, clip and round to uint8.

    Args:
        image: H x W x 3 or H x W uint8.
        sigma: Noise standard deviation in [0, 1] units (20/255 = 20 grey levels).
        rng: Source of the noise (``standard_normal``, float32).

    Returns:
        The noisy image, same shape, uint8.

    Raises:
        ConfigError: On a bad image or sigma.
    """
    image = _check_image(image)
    if not 0 <= sigma <= 1:
        raise ConfigError(f'noise sigma must be in [0, 1], got {sigma}')
    noise = rng.standard_normal(image.shape, dtype=np.float32)
    noisy = image.astype(np.float32) + noise * np.float32(sigma * 255.0)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def scale_intrinsics(K: np.ndarray, scale: float) -> np.ndarray:
    """Return the intrinsics of an image resized by ``scale`` (pixel-centre convention).

    ``fx' = s fx``, ``fy' = s fy``, skew' = s skew, ``cx' = (cx + 0.5) s - 0.5``,
    ``cy' = (cy + 0.5) s - 0.5``: pixel centres sit at integer coordinates, and a resize maps the
    image's outer edge (-0.5 .. W - 0.5) onto the new one.

    Args:
        K: 3x3 intrinsics (pixels).
        scale: New size / old size (1/4 for the SR input).

    Returns:
        3x3 float64 intrinsics of the resized image.

    Raises:
        ConfigError: On a bad K or scale.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise ConfigError(f'K must be a 3x3 intrinsics matrix with last row [0, 0, 1], got {K}')
    if not scale > 0:
        raise ConfigError(f'scale must be > 0, got {scale}')
    scaled = K.copy()
    scaled[:2, :2] *= scale
    scaled[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5
    return scaled


def degraded_intrinsics(K: np.ndarray, task: str, *,
                        config: DegradeConfig = DegradeConfig()) -> np.ndarray:
    """Return the intrinsics of the degraded image of ``task`` for an HR image with ``K``.

    Args:
        K: 3x3 intrinsics of the HR image.
        task: One of ``TASKS``.
        config: The degradation parameters.

    Returns:
        3x3 float64: K scaled by ``1 / sr_scale`` for 'sr', an unchanged copy otherwise.

    Raises:
        ConfigError: On an unknown task or bad K.
    """
    _check_task(task)
    if task == 'sr':
        return scale_intrinsics(K, 1.0 / config.sr_scale)
    return scale_intrinsics(K, 1.0)


def degrade(image: np.ndarray, task: str, *, rng: 'np.random.Generator | None' = None,
            train: bool = False, config: DegradeConfig = DegradeConfig()) -> np.ndarray:
    """Make the degraded input of ``task`` from a clean frame.

    Args:
        image: H x W x 3 or H x W uint8, the clean (HR) frame.
        task: 'sr', 'deblur' or 'denoise'.
        rng: Randomness; required when ``train`` is true. In evaluation it only feeds the
            denoising noise and defaults to ``np.random.default_rng(0)``.
        train: Draw sigma from the training range instead of the evaluation one (deblur,
            per frame: the evaluation range; fixed protocol: the evaluation sigma).
        config: The degradation parameters.

    Returns:
        uint8, same number of channels: for 'sr' the ``sr_scale``-times downscaled crop
        (1242x375 -> 310x93), else an image of the input's size.

    Raises:
        ConfigError: On an unknown task, a bad image, or ``train`` without ``rng``.
    """
    _check_task(task)
    image = _check_image(image)
    if train and rng is None:
        raise ConfigError('train=True needs an rng (a fixed default would give every sample '
                          'the same degradation)')
    if task == 'sr':
        return downscale_bicubic(crop_to_multiple(image, config.sr_scale), config.sr_scale)
    if rng is None:
        rng = np.random.default_rng(0)
    if task == 'deblur':
        if train:
            sigma = rng.uniform(*config.blur_sigma_train)
        elif config.blur_per_frame:
            sigma = rng.uniform(*config.blur_sigma_eval_range)
        else:
            sigma = config.blur_sigma_eval
        return gaussian_blur(image, sigma)
    sigma = rng.uniform(*config.noise_sigma_train) if train else config.noise_sigma_eval
    return add_noise(image, sigma, rng)


def target_for(image: np.ndarray, task: str, *,
               config: DegradeConfig = DegradeConfig()) -> np.ndarray:
    """Return the ground truth an enhanced output of ``task`` is compared with.

    Args:
        image: H x W x 3 or H x W uint8, the clean frame.
        task: One of ``TASKS``.
        config: The degradation parameters.

    Returns:
        uint8: for 'sr' the HR frame cropped to multiples of ``sr_scale`` (the enhanced output's
        size); otherwise a copy of ``image``.

    Raises:
        ConfigError: On an unknown task or a bad image.
    """
    _check_task(task)
    image = _check_image(image)
    if task == 'sr':
        return crop_to_multiple(image, config.sr_scale)
    return image.copy()
