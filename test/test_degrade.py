"""Tests of the task degradations (sparse_enhance.data.degrade)."""

import math

import numpy as np
import pytest

from sparse_enhance.data import degrade
from sparse_enhance.data.degrade import DegradeConfig
from sparse_enhance.errors import ConfigError

KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])


def _sampled_gaussian(sigma: float) -> np.ndarray:
    """Return the documented kernel: exp(-i^2 / 2 sigma^2), |i| <= ceil(3 sigma), normalised."""
    radius = math.ceil(3 * sigma)
    i = np.arange(-radius, radius + 1, dtype=np.float64)
    weights = np.exp(-i**2 / (2 * sigma**2))
    return weights / weights.sum()


def _random_image(shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=shape, dtype=np.uint8)


# --- crop and bicubic resampling -------------------------------------------------------------

def test_crop_to_multiple_kitti_size() -> None:
    image = _random_image((375, 1242, 3))
    cropped = degrade.crop_to_multiple(image)
    assert cropped.shape == (372, 1240, 3)
    np.testing.assert_array_equal(cropped, image[:372, :1240])
    cropped[0, 0] = ~cropped[0, 0]
    assert not np.array_equal(cropped[0, 0], image[0, 0])
    np.testing.assert_array_equal(degrade.crop_to_multiple(image[:8, :12]), image[:8, :12])
    assert degrade.crop_to_multiple(image[:, :, 0], 8).shape == (368, 1240)
    with pytest.raises(ConfigError, match='smaller than the multiple 4'):
        degrade.crop_to_multiple(image[:3, :10])


@pytest.mark.parametrize('shape', [(16, 24, 3), (16, 24)])
def test_downscale_constant_is_constant(shape: tuple[int, ...]) -> None:
    image = np.full(shape, 173, np.uint8)
    small = degrade.downscale_bicubic(image, 4)
    assert small.shape == (4, 6) + shape[2:] and small.dtype == np.uint8
    np.testing.assert_array_equal(small, 173)
    big = degrade.upscale_bicubic(small, 4)
    assert big.shape == shape
    np.testing.assert_array_equal(big, 173)


@pytest.mark.parametrize('axis', [0, 1])
def test_downscale_linear_ramp_known_values(axis: int) -> None:
    """The ramp runs along image axis ``axis`` (0: rows, 1: columns)."""
    # I(x) = 2x: each LR pixel covers HR pixels 4j..4j+3 and, with a symmetric normalised kernel,
    # takes the ramp's value at the block centre 4j + 1.5, i.e. 8j + 3 (exact in uint8).
    ramp = (2 * np.arange(96)).astype(np.uint8)
    image = np.repeat(np.tile(ramp, (8, 1))[:, :, None], 3, axis=2)
    if axis == 0:
        image = image.transpose(1, 0, 2).copy()
    small = degrade.downscale_bicubic(image, 4)
    profile = small[:, :, 1].mean(axis=1 - axis)
    j = np.arange(24)
    np.testing.assert_allclose(profile, 8 * j + 3, rtol=0, atol=0.5)
    np.testing.assert_allclose(small.mean(), image.mean(), rtol=0, atol=0.5)
    # Bicubic upscale reproduces a linear ramp away from the borders.
    back = degrade.upscale_bicubic(small, 4)[:, :, 0].mean(axis=1 - axis)
    np.testing.assert_allclose(back[8:-8], 2 * np.arange(96)[8:-8], rtol=0, atol=0.5)


def test_downscale_is_antialiased() -> None:
    # A 1-px checkerboard is pure aliasing for point sampling; antialiased bicubic gives grey.
    checker = (np.indices((32, 32)).sum(axis=0) % 2 * 255).astype(np.uint8)
    small = degrade.downscale_bicubic(checker, 4)
    assert np.abs(small[1:-1, 1:-1].astype(int) - 128).max() <= 2


def test_downscale_needs_multiples() -> None:
    with pytest.raises(ConfigError, match='not a multiple of the scale 4'):
        degrade.downscale_bicubic(np.zeros((375, 1242, 3), np.uint8), 4)


# --- blur -----------------------------------------------------------------------------------

@pytest.mark.parametrize('sigma', [1.0, 1.37, 2.0, 3.0])
def test_blur_impulse_response(sigma: float) -> None:
    size = 61
    impulse = np.zeros((size, size), np.float32)
    impulse[30, 30] = 1.0
    response = degrade.gaussian_blur(impulse, sigma).astype(np.float64)
    radius = math.ceil(3 * sigma)
    assert degrade.blur_kernel_size(sigma) == 2 * radius + 1
    assert response.sum() == pytest.approx(1.0, abs=1e-5)
    outside = np.ones_like(response, bool)
    outside[30 - radius:31 + radius, 30 - radius:31 + radius] = False
    assert np.all(response[outside] == 0.0)
    offsets = np.arange(size) - 30.0
    var_x = (response.sum(axis=0) * offsets**2).sum()
    var_y = (response.sum(axis=1) * offsets**2).sum()
    expected = (_sampled_gaussian(sigma) * np.arange(-radius, radius + 1) ** 2).sum()
    np.testing.assert_allclose([var_x, var_y], expected, rtol=1e-4)
    # Truncation at 3 sigma removes a little of the tail variance.
    assert 0.96 * sigma**2 < expected <= sigma**2


def test_blur_matches_explicit_reflect_convolution() -> None:
    rng = np.random.default_rng(0)
    image = rng.random((12, 10, 3), dtype=np.float32)
    sigma = 1.5
    kernel = _sampled_gaussian(sigma)
    radius = kernel.size // 2
    # cv2.BORDER_REFLECT repeats the edge pixel (fedcba|abcdef): numpy's 'symmetric'.
    padded = np.pad(image.astype(np.float64), ((radius, radius), (radius, radius), (0, 0)),
                    mode='symmetric')
    windows = np.lib.stride_tricks.sliding_window_view(padded, (kernel.size, kernel.size),
                                                       axis=(0, 1))
    expected = np.einsum('hwcij,i,j->hwc', windows, kernel, kernel)
    np.testing.assert_allclose(degrade.gaussian_blur(image, sigma), expected, rtol=0, atol=1e-5)


def test_blur_uint8_keeps_constant_and_dtype() -> None:
    image = np.full((20, 30, 3), 77, np.uint8)
    blurred = degrade.gaussian_blur(image, 2.0)
    assert blurred.dtype == np.uint8 and blurred.shape == image.shape
    np.testing.assert_array_equal(blurred, 77)
    with pytest.raises(ConfigError, match='blur sigma must be > 0'):
        degrade.gaussian_blur(image, 0.0)


# --- noise ----------------------------------------------------------------------------------

@pytest.mark.parametrize('sigma', [5 / 255, 20 / 255, 40 / 255])
def test_noise_residual_statistics(sigma: float) -> None:
    image = np.full((256, 256, 3), 128, np.uint8)
    noisy = degrade.add_noise(image, sigma, np.random.default_rng(0))
    assert noisy.dtype == np.uint8 and noisy.shape == image.shape
    residual = noisy.astype(np.float64) - 128.0
    # Rounding to integers adds a uniform error of variance 1/12.
    expected_std = math.sqrt((sigma * 255) ** 2 + 1 / 12)
    assert residual.std() == pytest.approx(expected_std, rel=0.02)
    assert abs(residual.mean()) < 0.2
    np.testing.assert_array_equal(residual, np.rint(residual))


def test_noise_is_clipped_and_zero_sigma_is_identity() -> None:
    image = np.full((64, 64), 250, np.uint8)
    noisy = degrade.add_noise(image, 40 / 255, np.random.default_rng(0))
    assert noisy.max() == 255 and noisy.min() < 250
    assert (noisy == 255).mean() > 0.4
    np.testing.assert_array_equal(degrade.add_noise(image, 0.0, np.random.default_rng(0)), image)
    with pytest.raises(ConfigError, match=r'noise sigma must be in \[0, 1\]'):
        degrade.add_noise(image, 20.0, np.random.default_rng(0))


# --- intrinsics -----------------------------------------------------------------------------

def test_scale_intrinsics_known_values_and_roundtrip() -> None:
    lr = degrade.scale_intrinsics(KITTI_K, 0.25)
    np.testing.assert_allclose(lr, [[180.384425, 0.0, 152.014825],
                                    [0.0, 180.384425, 42.8385],
                                    [0.0, 0.0, 1.0]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(degrade.scale_intrinsics(lr, 4.0), KITTI_K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(degrade.scale_intrinsics(degrade.scale_intrinsics(KITTI_K, 0.5),
                                                        0.5), lr, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(degrade.degraded_intrinsics(KITTI_K, 'sr'), lr)
    np.testing.assert_array_equal(degrade.degraded_intrinsics(KITTI_K, 'deblur'), KITTI_K)
    with pytest.raises(ConfigError, match='3x3 intrinsics'):
        degrade.scale_intrinsics(np.eye(4), 0.25)


def test_scale_intrinsics_pixel_centres() -> None:
    # The LR pixel 0 covers HR pixels 0..3, so its centre is the HR coordinate 1.5.
    lr = degrade.scale_intrinsics(KITTI_K, 0.25)
    point = np.linalg.solve(KITTI_K, [1.5, 5.5, 1.0]) * 12.0
    uv = lr @ point
    np.testing.assert_allclose(uv[:2] / uv[2], [0.0, 1.0], rtol=0, atol=1e-12)


# --- degrade / target_for -------------------------------------------------------------------

def test_degrade_sr_shapes_and_target() -> None:
    image = _random_image((375, 1242, 3))
    low = degrade.degrade(image, 'sr')
    assert low.shape == (93, 310, 3) and low.dtype == np.uint8
    np.testing.assert_array_equal(low, degrade.downscale_bicubic(image[:372, :1240], 4))
    target = degrade.target_for(image, 'sr')
    np.testing.assert_array_equal(target, image[:372, :1240])
    assert degrade.upscale_bicubic(low).shape == target.shape
    assert degrade.degrade(image[:, :, 0], 'sr').shape == (93, 310)
    config = DegradeConfig(sr_scale=2)
    assert degrade.degrade(image, 'sr', config=config).shape == (187, 621, 3)
    assert degrade.target_for(image, 'sr', config=config).shape == (374, 1242, 3)


@pytest.mark.parametrize('task', ['deblur', 'denoise'])
def test_target_is_the_clean_frame(task: str) -> None:
    image = _random_image((10, 14, 3))
    target = degrade.target_for(image, task)
    np.testing.assert_array_equal(target, image)
    assert target is not image
    assert degrade.degrade(image, task).shape == image.shape


def test_degrade_eval_is_deterministic_with_documented_sigmas() -> None:
    image = _random_image((40, 60, 3))
    # Per-frame blur (default): the frame's rng draws sigma from U[1.5, 2.5].
    sigma = np.random.default_rng(3).uniform(1.5, 2.5)
    np.testing.assert_array_equal(degrade.degrade(image, 'deblur', rng=np.random.default_rng(3)),
                                  degrade.gaussian_blur(image, sigma))
    fixed = degrade.DegradeConfig(blur_per_frame=False)
    np.testing.assert_array_equal(degrade.degrade(image, 'deblur', config=fixed),
                                  degrade.gaussian_blur(image, 2.0))
    np.testing.assert_array_equal(
        degrade.degrade(image, 'denoise'),
        degrade.add_noise(image, 20 / 255, np.random.default_rng(0)))
    np.testing.assert_array_equal(degrade.degrade(image, 'denoise'),
                                  degrade.degrade(image, 'denoise'))
    other = degrade.degrade(image, 'denoise', rng=np.random.default_rng(1))
    assert not np.array_equal(other, degrade.degrade(image, 'denoise'))


def test_per_frame_blur_gives_the_frames_of_a_sample_different_sigmas() -> None:
    from sparse_enhance.data.training import _degrade_triple
    image = _random_image((40, 60, 3))
    frames = [image, image, image]
    per_frame = _degrade_triple(frames, 'deblur', np.random.default_rng(0))
    fixed = _degrade_triple(frames, 'deblur', np.random.default_rng(0), blur='fixed')
    assert not np.array_equal(per_frame[0], per_frame[1])
    assert np.array_equal(fixed[0], fixed[1]) and np.array_equal(fixed[1], fixed[2])
    evaluation = _degrade_triple(frames, 'deblur', np.random.default_rng(0), evaluation=True)
    assert not np.array_equal(evaluation[0], evaluation[2])


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_degrade_train_draws_sigma_then_noise(seed: int) -> None:
    image = _random_image((40, 60, 3), seed)
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(1.0, 3.0)
    np.testing.assert_array_equal(
        degrade.degrade(image, 'deblur', rng=np.random.default_rng(seed), train=True),
        degrade.gaussian_blur(image, sigma))
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(5 / 255, 40 / 255)
    expected = degrade.add_noise(image, sigma, rng)
    np.testing.assert_array_equal(
        degrade.degrade(image, 'denoise', rng=np.random.default_rng(seed), train=True), expected)


def test_degrade_train_sigma_spans_the_range() -> None:
    image = np.full((64, 64), 128, np.uint8)
    rng = np.random.default_rng(0)
    stds = [(degrade.degrade(image, 'denoise', rng=rng, train=True).astype(float) - 128).std()
            for _ in range(40)]
    assert 5.0 * 0.95 < min(stds) < 12.0 and 33.0 < max(stds) < 40.0 * 1.05


@pytest.mark.parametrize('image, task, kwargs, match', [
    (np.zeros((8, 8, 3), np.uint8), 'inpaint', {}, "unknown task 'inpaint'"),
    (np.zeros((8, 8, 4), np.uint8), 'deblur', {}, r'H x W x 3, got shape \(8, 8, 4\)'),
    (np.zeros((8,), np.uint8), 'sr', {}, r'got shape \(8,\)'),
    (np.zeros((8, 8, 3), np.float64), 'denoise', {}, 'must be uint8, got float64'),
    (np.zeros((0, 8, 3), np.uint8), 'deblur', {}, 'image is empty'),
    (np.zeros((8, 8, 3), np.uint8), 'deblur', {'train': True}, 'train=True needs an rng'),
])
def test_degrade_errors(image: np.ndarray, task: str, kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        degrade.degrade(image, task, **kwargs)


@pytest.mark.parametrize('kwargs, match', [
    ({'sr_scale': 1}, 'sr_scale must be an integer >= 2'),
    ({'sr_scale': 2.5}, 'sr_scale must be an integer >= 2'),
    ({'blur_sigma_train': (3.0, 1.0)}, 'blur_sigma_train must be'),
    ({'noise_sigma_train': (0.0, 0.1)}, 'noise_sigma_train must be'),
    ({'noise_sigma_eval': 0.0}, 'noise_sigma_eval must be > 0'),
])
def test_config_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        DegradeConfig(**kwargs)


def test_default_config_matches_the_documented_parameters() -> None:
    config = DegradeConfig()
    assert degrade.TASKS == ('sr', 'deblur', 'denoise')
    assert config.sr_scale == 4
    assert config.blur_sigma_train == (1.0, 3.0) and config.blur_sigma_eval == 2.0
    assert config.noise_sigma_train == (5 / 255, 40 / 255)
    assert config.noise_sigma_eval == 20 / 255
    assert degrade.blur_kernel_size(config.blur_sigma_eval) == 13


# --- degradation family (issue 9) ------------------------------------------------------------

def test_sr_kernel_list_is_what_the_names_say() -> None:
    assert degrade.SR_KERNELS == ('bicubic', 'bicubic_aa', 'area', 'bilinear', 'bilinear_aa',
                                  'gauss')
    grid = degrade.degradation_grid('sr')
    assert [d.kernel for d in grid] == list(degrade.SR_KERNELS)
    assert all(d.shift == (0.0, 0.0) for d in grid)
    assert [d.kernel_sigma for d in grid] == [0.0] * 5 + [1.6]
    for d in grid:
        assert degrade.grid_degradation('sr', d.name) == d
    with pytest.raises(ConfigError, match='no sr grid degradation'):
        degrade.grid_degradation('sr', 'lanczos')


@pytest.mark.parametrize('kernel', degrade.SR_KERNELS)
def test_every_kernel_keeps_a_constant(kernel: str) -> None:
    image = np.full((16, 24, 3), 91, np.uint8)
    d = degrade.Degradation('sr', kernel=kernel, kernel_sigma=1.6 if kernel == 'gauss' else 0.0,
                            shift=(0.3, -0.2))
    small = degrade.apply_degradation(image, d)
    assert small.shape == (4, 6, 3) and small.dtype == np.uint8
    np.testing.assert_array_equal(small, 91)


def test_area_is_the_block_mean_and_bilinear_the_centre_mean() -> None:
    image = _random_image((16, 24, 3))
    hr = image.astype(np.float64)
    area = degrade.downscale(image, 'area')
    np.testing.assert_allclose(area, hr.reshape(4, 4, 6, 4, 3).mean(axis=(1, 3)), atol=0.5)
    # Without antialiasing, LR centre 4 i + 1.5 lies halfway between HR pixels 4 i + 1, + 2.
    bilinear = degrade.downscale(image, 'bilinear')
    centre = (hr[1::4, 1::4] + hr[1::4, 2::4] + hr[2::4, 1::4] + hr[2::4, 2::4]) / 4
    np.testing.assert_allclose(bilinear, centre, atol=0.5)


@pytest.mark.parametrize('axis', [0, 1])
@pytest.mark.parametrize('kernel', degrade.SR_KERNELS)
def test_every_kernel_keeps_the_pixel_centres(kernel: str, axis: int) -> None:
    """On a ramp I = 2x every symmetric kernel gives 8 j + 3 (the LR centre 4 j + 1.5)."""
    ramp = (2 * np.arange(96)).astype(np.uint8)
    image = np.repeat(np.tile(ramp, (96, 1))[:, :, None], 3, axis=2)
    if axis == 0:
        image = np.ascontiguousarray(image.transpose(1, 0, 2))
    small = degrade.downscale(image, kernel, kernel_sigma=1.0).astype(np.float64)
    expected = 8.0 * np.arange(24) + 3.0
    line = small[6:-6, 6:-6, 0].mean(axis=1 - axis)   # away from the borders
    np.testing.assert_allclose(line, expected[6:-6], atol=0.51)


def test_aliased_kernels_differ_from_antialiased_ones() -> None:
    """Period-2 and period-3 stripes: antialiased kernels average them, aliased ones do not."""
    def interior_std(image: np.ndarray, kernel: str) -> float:
        return float(degrade.downscale(image, kernel)[2:-2, 2:-2].std())

    stripes = np.repeat(((np.arange(96) % 2) * 255).astype(np.uint8)[None, :], 32, axis=0)
    assert interior_std(stripes, 'area') < 1 and interior_std(stripes, 'bicubic_aa') < 1
    # Period 3: plain bicubic samples it at 4 i + 1.5 and aliases it to a period of 3 LR px.
    period3 = np.repeat((np.arange(96) % 3 == 0).astype(np.uint8)[None, :] * 255, 32, axis=0)
    assert interior_std(period3, 'bicubic') > 5 * interior_std(period3, 'bicubic_aa')
    assert interior_std(period3, 'bilinear') > 5 * interior_std(period3, 'bilinear_aa')


def test_zero_shift_and_bicubic_aa_equal_the_fixed_protocol() -> None:
    image = _random_image((40, 64, 3))
    d = degrade.Degradation('sr', kernel='bicubic_aa')
    np.testing.assert_array_equal(degrade.apply_degradation(image, d),
                                  degrade.degrade(image, 'sr'))
    np.testing.assert_array_equal(degrade.shift_image(image, (0.0, 0.0)), image)
    np.testing.assert_array_equal(degrade.degradation_intrinsics(KITTI_K, d),
                                  degrade.degraded_intrinsics(KITTI_K, 'sr'))


def test_integer_shift_moves_the_image_and_the_principal_point() -> None:
    image = _random_image((40, 64, 3))
    shifted = degrade.shift_image(image, (4.0, -4.0))
    # out(x, y) = image(x + 4, y - 4): an integer shift resamples nothing.
    np.testing.assert_array_equal(shifted[4:, :-4], image[:-4, 4:])
    d = degrade.Degradation('sr', kernel='area', shift=(4.0, -4.0))
    small = degrade.apply_degradation(image, d)
    plain = degrade.downscale(image, 'area')
    # An LR pixel i of the shifted image is the plain LR pixel i + 1 (x), i - 1 (y).
    np.testing.assert_array_equal(small[1:, :-1], plain[:-1, 1:])
    K = degrade.degradation_intrinsics(KITTI_K, d)
    K0 = degrade.degraded_intrinsics(KITTI_K, 'sr')
    np.testing.assert_allclose(K[:, 2] - K0[:, 2], [-1.0, 1.0, 0.0])
    np.testing.assert_array_equal(K[:2, :2], K0[:2, :2])


def test_sub_pixel_shift_intrinsics_project_a_point_where_the_image_has_it() -> None:
    """A bright dot at HR (x, y) lands at the LR position K' predicts, for any shift."""
    K = np.array([[100.0, 0.0, 40.3], [0.0, 100.0, 30.7], [0.0, 0.0, 1.0]])
    image = np.zeros((64, 96), np.uint8)
    yy, xx = np.mgrid[0:64, 0:96]
    x0, y0 = 52.0, 21.0
    image[:] = np.clip(250 * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 3.0 ** 2)),
                       0, 255).astype(np.uint8)
    point = np.linalg.solve(K, [x0, y0, 1.0])   # the ray of HR pixel (x0, y0)
    for shift in [(0.0, 0.0), (0.5, -0.5), (-0.3, 0.2)]:
        d = degrade.Degradation('sr', kernel='area', shift=shift)
        small = degrade.apply_degradation(image, d).astype(np.float64)
        w = small / small.sum()
        ys, xs = np.mgrid[0:small.shape[0], 0:small.shape[1]]
        uv = degrade.degradation_intrinsics(K, d) @ point
        np.testing.assert_allclose([(w * xs).sum(), (w * ys).sum()], uv[:2], atol=0.03)


def test_motion_kernel_is_a_normalised_centred_line() -> None:
    k = degrade.motion_kernel(7.0, 0.0)
    assert k.shape == (9, 9) and k.dtype == np.float32
    np.testing.assert_allclose(k.sum(), 1.0, rtol=1e-6)
    idx = np.indices(k.shape)
    np.testing.assert_allclose([(k * idx[0]).sum(), (k * idx[1]).sum()], [4.0, 4.0], atol=1e-5)
    assert k[4].sum() > 0.8                   # horizontal: (mostly) the middle row
    vertical = degrade.motion_kernel(7.0, 90.0)
    np.testing.assert_allclose(vertical, k.T, atol=0.005)   # cv2.line rasterisation
    # The line spans the length: second moment of a uniform segment of length L is L^2 / 12.
    var = (k * (idx[1] - 4.0) ** 2).sum()
    assert 7.0 ** 2 / 12 - 1 < var < 7.0 ** 2 / 12 + 1


def test_poisson_gaussian_noise_variance_follows_the_signal() -> None:
    rng = np.random.default_rng(0)
    dark, bright = np.full((200, 200), 40, np.uint8), np.full((200, 200), 150, np.uint8)
    for image in (dark, bright):
        noisy = degrade.add_poisson_gaussian_noise(image, 5 / 255, 0.02, rng)
        var = (noisy.astype(np.float64) / 255 - image[0, 0] / 255).var()
        expected = (5 / 255) ** 2 + 0.02 * image[0, 0] / 255
        np.testing.assert_allclose(var, expected, rtol=0.05)
    image = _random_image((8, 8, 3))
    np.testing.assert_array_equal(
        degrade.add_poisson_gaussian_noise(image, 0.1, 0.0, np.random.default_rng(3)),
        degrade.add_noise(image, 0.1, np.random.default_rng(3)))


@pytest.mark.parametrize('task', degrade.TASKS)
def test_family_sampler_is_seeded_and_spans_its_ranges(task: str) -> None:
    draws = [degrade.sample_degradations(task, np.random.default_rng(s), 3) for s in range(300)]
    again = [degrade.sample_degradations(task, np.random.default_rng(s), 3) for s in range(300)]
    assert draws == again
    firsts = [d[0] for d in draws]
    if task == 'sr':
        assert {d.kernel for d in firsts} == set(degrade.SR_KERNELS)
        assert all(d == f for d, f in zip((x[1] for x in draws), firsts))   # one per sample
        shifts = np.array([d.shift for d in firsts])
        assert np.abs(shifts).max() <= 0.5 and np.abs(shifts).max() > 0.45
        sigmas = [d.kernel_sigma for d in firsts if d.kernel == 'gauss']
        assert 0.8 <= min(sigmas) and max(sigmas) <= 2.4
    elif task == 'deblur':
        # Each frame its own blur, or (about half the samples) frame t's for every frame.
        steady = [len({d.blur_sigma for d in x}) == 1 for x in draws]
        assert all(s or len({d.blur_sigma for d in x}) == 3 for s, x in zip(steady, draws))
        assert 0.4 < np.mean(steady) < 0.6
        # Frame t's draw does not depend on that choice (drawn after it).
        assert all(x[0] == degrade.sample_degradation(task, np.random.default_rng(s))
                   for s, x in enumerate(draws))
        sigmas = [d.blur_sigma for x in draws for d in x]
        assert 0.5 <= min(sigmas) < 0.6 and 2.9 < max(sigmas) <= 3.0
        motion = np.mean([d.motion_length > 0 for x in draws for d in x])
        assert 0.25 < motion < 0.42
    else:
        assert all(x[0] == x[1] == x[2] for x in draws)    # one sensor gain per sample
        sigmas = [d.noise_sigma * 255 for d in firsts]
        assert min(sigmas) < 2 and 48 < max(sigmas) <= 50
        assert 0.4 < np.mean([d.noise_gain > 0 for d in firsts]) < 0.6


def test_degradation_validation() -> None:
    with pytest.raises(ConfigError, match='unknown SR kernel'):
        degrade.Degradation('sr', kernel='lanczos')
    with pytest.raises(ConfigError, match='needs kernel_sigma'):
        degrade.Degradation('sr', kernel='gauss')
    with pytest.raises(ConfigError, match='unknown task'):
        degrade.Degradation('inpaint')
