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

The degradation *family* (issue 9: networks that hold up under degradations they were not
tuned to) is a second, opt-in protocol: :func:`sample_degradation` draws a
:class:`Degradation` from a seeded ``rng`` and :func:`apply_degradation` makes the input;
:func:`degradation_intrinsics` gives its K. The fixed protocol above is unchanged.

- ``sr``: one kernel per sample (a video comes from one camera and one resizer), uniform over
  ``SR_KERNELS``: ``bicubic`` (``cv2.INTER_CUBIC`` without antialiasing: a = -0.75 sampled at
  the LR pixel centres, aliased), ``bicubic_aa`` (the fixed protocol's PIL kernel),
  ``area`` (``cv2.INTER_AREA``: the mean of each 4x4 block), ``bilinear`` (``cv2.INTER_LINEAR``
  without antialiasing: the mean of the 2x2 HR pixels around each LR centre, aliased),
  ``bilinear_aa`` (PIL ``BILINEAR``: a triangle 8 HR px wide) and ``gauss`` (Gaussian blur of
  sigma U[0.8, 2.4] HR px, then ``cv2.INTER_LINEAR`` sampling at the LR pixel centres).
  Every kernel keeps the pixel-centre convention of the fixed protocol (LR pixel i sits at
  HR 4 i + 1.5). Before the kernel the crop is shifted by (dx, dy) ~ U[-0.5, 0.5] HR px
  (``cv2.warpAffine``, bicubic, reflected border; no warp at all for a zero shift), so LR
  pixel i sits at HR 4 i + 1.5 + dx and the LR intrinsics are the fixed protocol's with
  ``cx' -= dx / 4``, ``cy' -= dy / 4``. The evaluation grid (``degradation_grid``) runs each
  kernel without shift, ``gauss`` at sigma 1.6 HR px (the 'BD' protocol of VSR papers).
- ``deblur``: a Gaussian sigma U[0.5, 3.0] px and, with probability 1/3, a short linear
  motion blur (length U[3, 9] px, angle U[0, 180) degrees: a line kernel, anti-aliased,
  normalised) applied after it; each frame its own draw (shake, speed, exposure change from
  frame to frame), except in a share ``STEADY_BLUR_PROBABILITY`` (1/2) of the samples, where
  every frame has frame t's blur (defocus, a steady speed: the temporal frames then are as
  blurred as frame t, as under the evaluation grid and a user's one-kernel degradation, and
  a network must learn not to blend them in where they carry nothing sharper).
- ``denoise``: one noise level per sample (the frames of a video share a sensor and gain):
  Gaussian sigma U[0, 50] / 255 and, with probability 1/2, a signal-dependent (Poisson-
  Gaussian) part: the variance is ``sigma^2 + gain * x`` on the [0, 1] scale with gain
  U[0, 0.03]; the noise itself is new in every frame.
"""

from dataclasses import dataclass
import math
from typing import Optional

import cv2
import numpy as np
from PIL import Image

from sparse_enhance.config import TASKS
from sparse_enhance.errors import ConfigError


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


# --------------------------------------------------------------------------- family
#: Downscaling kernels of the SR family (see the module docstring).
SR_KERNELS = ('bicubic', 'bicubic_aa', 'area', 'bilinear', 'bilinear_aa', 'gauss')
#: The ``gauss`` kernel's sigma range (training) and value (evaluation grid), HR px.
SR_GAUSS_SIGMA_TRAIN = (0.8, 2.4)
SR_GAUSS_SIGMA_EVAL = 1.6
#: Largest sub-pixel shift of the SR family, HR px (per axis, uniform in [-s, s]).
SR_MAX_SHIFT = 0.5
BLUR_SIGMA_FAMILY = (0.5, 3.0)
MOTION_PROBABILITY = 1.0 / 3.0
#: Deblur family: the share of samples whose frames all have frame t's blur (module docstring).
STEADY_BLUR_PROBABILITY = 0.5
MOTION_LENGTH = (3.0, 9.0)
NOISE_SIGMA_FAMILY = (0.0, 50 / 255)
NOISE_GAIN_FAMILY = (0.0, 0.03)
POISSON_PROBABILITY = 0.5


@dataclass(frozen=True)
class Degradation:
    """One frame's degradation drawn from the family (see the module docstring).

    Attributes:
        task: 'sr', 'deblur' or 'denoise'.
        kernel: SR: one of ``SR_KERNELS``.
        kernel_sigma: SR ``gauss``: the Gaussian's sigma, HR px (0 otherwise).
        shift: SR: (dx, dy) HR px; LR pixel i sits at HR 4 i + 1.5 + dx.
        blur_sigma: Deblur: Gaussian sigma, px (0: none).
        motion_length: Deblur: length of the linear motion kernel, px (0: none).
        motion_angle: Deblur: its direction, degrees from the image x axis (y down).
        noise_sigma: Denoise: signal-independent std on the [0, 1] scale.
        noise_gain: Denoise: signal-dependent variance per unit intensity (0: Gaussian only).
    """

    task: str
    kernel: str = 'bicubic_aa'
    kernel_sigma: float = 0.0
    shift: tuple[float, float] = (0.0, 0.0)
    blur_sigma: float = 0.0
    motion_length: float = 0.0
    motion_angle: float = 0.0
    noise_sigma: float = 0.0
    noise_gain: float = 0.0

    def __post_init__(self) -> None:
        _check_task(self.task)
        if self.task == 'sr' and self.kernel not in SR_KERNELS:
            raise ConfigError(f'unknown SR kernel {self.kernel!r}; expected one of '
                              f'{", ".join(SR_KERNELS)}')
        if self.kernel == 'gauss' and not self.kernel_sigma > 0:
            raise ConfigError(f'the gauss kernel needs kernel_sigma > 0, got {self.kernel_sigma}')
        if self.blur_sigma < 0 or self.motion_length < 0 or self.noise_sigma < 0 \
                or self.noise_gain < 0:
            raise ConfigError(f'degradation parameters must be >= 0: {self}')

    @property
    def name(self) -> str:
        """A short label (the grid's row name)."""
        if self.task == 'sr':
            text = self.kernel + (f' s{self.kernel_sigma:g}' if self.kernel == 'gauss' else '')
            return text + (f' shift{self.shift[0]:+.2f},{self.shift[1]:+.2f}'
                           if any(self.shift) else '')
        if self.task == 'deblur':
            text = f'gauss s{self.blur_sigma:g}' if self.blur_sigma else 'sharp'
            return text + (f' + motion {self.motion_length:g}px@{self.motion_angle:g}'
                           if self.motion_length else '')
        text = f'sigma {self.noise_sigma * 255:g}'
        return text + (f' + poisson gain {self.noise_gain:g}' if self.noise_gain else '')


def sample_degradation(task: str, rng: np.random.Generator) -> Degradation:
    """Draw one degradation of the family (see the module docstring for the ranges).

    Args:
        task: One of ``TASKS``.
        rng: Randomness: the draws come in a fixed order, so one seed gives one degradation.

    Returns:
        The :class:`Degradation`.

    Raises:
        ConfigError: On an unknown task.
    """
    _check_task(task)
    if task == 'sr':
        kernel = SR_KERNELS[int(rng.integers(len(SR_KERNELS)))]
        sigma = float(rng.uniform(*SR_GAUSS_SIGMA_TRAIN))
        shift = tuple(float(v) for v in rng.uniform(-SR_MAX_SHIFT, SR_MAX_SHIFT, 2))
        return Degradation('sr', kernel=kernel, kernel_sigma=sigma if kernel == 'gauss' else 0.0,
                           shift=shift)
    if task == 'deblur':
        sigma = float(rng.uniform(*BLUR_SIGMA_FAMILY))
        motion = rng.random() < MOTION_PROBABILITY
        length = float(rng.uniform(*MOTION_LENGTH))
        angle = float(rng.uniform(0.0, 180.0))
        return Degradation('deblur', blur_sigma=sigma, motion_length=length if motion else 0.0,
                           motion_angle=angle if motion else 0.0)
    sigma = float(rng.uniform(*NOISE_SIGMA_FAMILY))
    poisson = rng.random() < POISSON_PROBABILITY
    gain = float(rng.uniform(*NOISE_GAIN_FAMILY))
    return Degradation('denoise', noise_sigma=sigma, noise_gain=gain if poisson else 0.0)


def sample_degradations(task: str, rng: np.random.Generator,
                        num_frames: int) -> list[Degradation]:
    """Draw the degradations of the frames of one sample (frame t first).

    SR and denoise: one degradation for every frame (one camera, one resizer, one sensor
    gain; the noise itself is drawn anew per frame by :func:`apply_degradation`). Deblur: each
    frame its own (a video's blur changes from frame to frame), except with probability
    :data:`STEADY_BLUR_PROBABILITY`, frame t's for every frame (a steady blur). That choice is
    drawn after frame t's degradation, so frame t's draw is the same as without it.

    Args:
        task: One of ``TASKS``.
        rng: Randomness.
        num_frames: Frames of the sample (>= 1).

    Returns:
        ``num_frames`` degradations.
    """
    first = sample_degradation(task, rng)
    if task != 'deblur':
        return [first] * num_frames
    if rng.random() < STEADY_BLUR_PROBABILITY:      # drawn after frame t's degradation
        return [first] * num_frames
    return [first] + [sample_degradation(task, rng) for _ in range(num_frames - 1)]


def degradation_grid(task: str) -> list[Degradation]:
    """Return the evaluation grid of a task: one fixed degradation per row.

    SR: each of ``SR_KERNELS`` without shift (``gauss`` at ``SR_GAUSS_SIGMA_EVAL``). Deblur:
    Gaussian sigma 1, 2 and 3 px, and sigma 1 px plus a 7 px motion blur at 30 degrees.
    Denoise: sigma 10, 25 and 50 (of 255), and Poisson-Gaussian (sigma 5, gain 0.02).

    Raises:
        ConfigError: On an unknown task.
    """
    _check_task(task)
    if task == 'sr':
        return [Degradation('sr', kernel=k, kernel_sigma=SR_GAUSS_SIGMA_EVAL if k == 'gauss'
                            else 0.0) for k in SR_KERNELS]
    if task == 'deblur':
        return [Degradation('deblur', blur_sigma=s) for s in (1.0, 2.0, 3.0)] + [
            Degradation('deblur', blur_sigma=1.0, motion_length=7.0, motion_angle=30.0)]
    return [Degradation('denoise', noise_sigma=s / 255) for s in (10.0, 25.0, 50.0)] + [
        Degradation('denoise', noise_sigma=5 / 255, noise_gain=0.02)]


def shift_image(image: np.ndarray, shift: tuple[float, float]) -> np.ndarray:
    """Shift an image by a sub-pixel amount: ``out(x, y) = image(x + dx, y + dy)``.

    Args:
        image: H x W x 3 or H x W uint8.
        shift: (dx, dy) px.

    Returns:
        uint8, same shape (bicubic, reflected border); a copy of ``image`` for a zero shift.
    """
    image = _check_image(image)
    dx, dy = (float(v) for v in shift)
    if dx == 0.0 and dy == 0.0:
        return image.copy()
    matrix = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    height, width = image.shape[:2]
    return cv2.warpAffine(np.ascontiguousarray(image), matrix, (width, height),
                          flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REFLECT)


def downscale(image: np.ndarray, kernel: str, scale: int = 4,
              kernel_sigma: float = 0.0) -> np.ndarray:
    """Downscale by an integer factor with one of ``SR_KERNELS`` (see the module docstring).

    Args:
        image: H x W x 3 or H x W uint8, H and W multiples of ``scale``.
        kernel: One of ``SR_KERNELS``.
        scale: The factor.
        kernel_sigma: ``gauss``: the blur sigma in HR px (> 0).

    Returns:
        H/scale x W/scale [x 3] uint8.

    Raises:
        ConfigError: On a bad image, sizes that are not multiples of ``scale``, an unknown
            kernel or a bad sigma.
    """
    image = _check_image(image)
    height, width = image.shape[:2]
    if scale < 1 or height % scale or width % scale:
        raise ConfigError(f'image {width}x{height} is not a multiple of the scale {scale}; '
                          'crop it with crop_to_multiple() first')
    size = (width // scale, height // scale)
    if kernel == 'bicubic_aa':
        return _resize(image, *size)
    if kernel == 'bilinear_aa':
        pil = Image.fromarray(np.ascontiguousarray(image))
        return np.asarray(pil.resize(size, Image.Resampling.BILINEAR)).copy()
    plain = {'bicubic': cv2.INTER_CUBIC, 'area': cv2.INTER_AREA, 'bilinear': cv2.INTER_LINEAR}
    if kernel in plain:
        return cv2.resize(np.ascontiguousarray(image), size, interpolation=plain[kernel])
    if kernel == 'gauss':
        blurred = gaussian_blur(image, kernel_sigma)
        return cv2.resize(blurred, size, interpolation=cv2.INTER_LINEAR)
    raise ConfigError(f'unknown SR kernel {kernel!r}; expected one of {", ".join(SR_KERNELS)}')


def grid_degradation(task: str, name: str) -> Degradation:
    """Return the entry of :func:`degradation_grid` called ``name`` (its ``Degradation.name``).

    Raises:
        ConfigError: No such entry.
    """
    grid = degradation_grid(task)
    for entry in grid:
        if entry.name == name:
            return entry
    raise ConfigError(f'no {task} grid degradation {name!r}; expected one of '
                      f'{", ".join(repr(e.name) for e in grid)}')


def motion_kernel(length: float, angle_deg: float) -> np.ndarray:
    """Return a normalised linear motion-blur kernel.

    Args:
        length: Length of the line in px (>= 1).
        angle_deg: Direction, degrees from the x axis (y pointing down).

    Returns:
        (n, n) float32, n odd >= length, summing to 1 and point-symmetric about the centre.
    """
    size = 2 * math.ceil(length / 2) + 1
    canvas = np.zeros((size * 8, size * 8), np.uint8)
    centre = size * 4 - 0.5
    half = max(length - 1.0, 0.0) / 2 * 8   # the 1 px wide line's round caps add 1 px
    dx, dy = math.cos(math.radians(angle_deg)) * half, math.sin(math.radians(angle_deg)) * half
    shift = 4  # 1/16 px sub-pixel precision of cv2.line
    points = [(int(round((centre + sx * dx) * 16)), int(round((centre + sx * dy) * 16)))
              for sx in (-1, 1)]
    cv2.line(canvas, points[0], points[1], 255, thickness=8, lineType=cv2.LINE_AA, shift=shift)
    kernel = cv2.resize(canvas.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)
    kernel = (kernel + kernel[::-1, ::-1]) / 2   # exact point symmetry: no net shift
    return (kernel / kernel.sum()).astype(np.float32)


def add_poisson_gaussian_noise(image: np.ndarray, sigma: float, gain: float,
                               rng: np.random.Generator) -> np.ndarray:
    """Add noise of variance ``sigma^2 + gain * x`` (x on the [0, 1] scale), clip, round.

    With ``gain = 0`` this is :func:`add_noise` (the same draws, the same result).

    Args:
        image: H x W x 3 or H x W uint8.
        sigma: Signal-independent std, [0, 1] scale.
        gain: Signal-dependent variance per unit intensity (>= 0).
        rng: Source of the noise (``standard_normal``, float32).

    Returns:
        uint8, same shape.
    """
    if gain == 0:
        return add_noise(image, sigma, rng)
    image = _check_image(image)
    if not 0 <= sigma <= 1 or gain < 0:
        raise ConfigError(f'need 0 <= sigma <= 1 and gain >= 0, got {sigma}, {gain}')
    noise = rng.standard_normal(image.shape, dtype=np.float32)
    x = image.astype(np.float32) / np.float32(255.0)
    std = np.sqrt(np.float32(sigma) ** 2 + np.float32(gain) * x)
    noisy = image.astype(np.float32) + noise * std * np.float32(255.0)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def apply_degradation(image: np.ndarray, degradation: Degradation, *,
                      rng: Optional[np.random.Generator] = None,
                      config: DegradeConfig = DegradeConfig()) -> np.ndarray:
    """Make the degraded input of one frame under a :class:`Degradation`.

    Args:
        image: H x W x 3 or H x W uint8, the clean (HR) frame.
        degradation: What to do.
        rng: Noise source (denoise only; default ``np.random.default_rng(0)``).
        config: Only its ``sr_scale`` is read.

    Returns:
        uint8: SR the ``sr_scale``-times downscaled (shifted) crop, else the input's size.
    """
    image = _check_image(image)
    d = degradation
    if d.task == 'sr':
        hr = crop_to_multiple(image, config.sr_scale)
        if any(d.shift):
            hr = shift_image(hr, d.shift)
        return downscale(hr, d.kernel, config.sr_scale, d.kernel_sigma)
    if d.task == 'deblur':
        out = gaussian_blur(image, d.blur_sigma) if d.blur_sigma > 0 else image.copy()
        if d.motion_length > 0:
            out = cv2.filter2D(out, -1, motion_kernel(d.motion_length, d.motion_angle),
                               borderType=cv2.BORDER_REFLECT)
        return out
    return add_poisson_gaussian_noise(image, d.noise_sigma, d.noise_gain,
                                      rng if rng is not None else np.random.default_rng(0))


def degradation_intrinsics(K: np.ndarray, degradation: Degradation, *,
                           config: DegradeConfig = DegradeConfig()) -> np.ndarray:
    """Return the intrinsics of an image degraded by ``degradation`` (HR intrinsics ``K``).

    SR: :func:`degraded_intrinsics` (``1 / sr_scale``, pixel-centre convention) with the
    principal point moved by the shift: ``cx' -= dx / sr_scale``, ``cy' -= dy / sr_scale``
    (LR pixel i sits at HR ``s i + (s - 1) / 2 + dx``). Every kernel keeps the pixel centres,
    so the kernel itself does not change K. Deblur and denoise: an unchanged copy.

    Args:
        K: 3x3 intrinsics of the HR image.
        degradation: The degradation.
        config: Only its ``sr_scale`` is read.

    Returns:
        3x3 float64.
    """
    out = degraded_intrinsics(K, degradation.task, config=config)
    if degradation.task == 'sr':
        out[0, 2] -= degradation.shift[0] / config.sr_scale
        out[1, 2] -= degradation.shift[1] / config.sr_scale
    return out
