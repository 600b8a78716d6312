"""Known answers of the photometric ego-motion refinement (sparse_enhance.core.refine)."""

import cv2
import numpy as np
import pytest

from sparse_enhance.core.geometry import rotation_exp
from sparse_enhance.core.refine import prepare_image, refine_egomotion, sample

W, H = 320, 120
K = np.array([[240.0, 0.0, 159.5], [0.0, 240.0, 59.5], [0.0, 0.0, 1.0]])
PLANE_M = 15.0


def _texture(rng: np.random.Generator, width: int = W, height: int = H) -> np.ndarray:
    gray = cv2.GaussianBlur(rng.uniform(0, 255, (height, width)).astype(np.float32), (0, 0),
                            1.5)
    gray = cv2.normalize(gray, None, 0, 255, cv2.NORM_MINMAX)
    return np.repeat(gray[..., None], 3, axis=2).astype(np.uint8)


def _plane_scene(omega: np.ndarray, t_kt: np.ndarray, *, gain: float = 1.0,
                 bias: float = 0.0, n: int = 6000):
    """Frame k, frame t as k seen through T_camk_camt, and points on a plane 15 m ahead.

    A fronto-parallel plane maps frame t to frame k by the homography
    K (R + t n^T / d) K^-1, so frame t is exact everywhere.
    """
    rng = np.random.default_rng(0)
    image_k = _texture(rng)
    R = rotation_exp(omega)
    homography = K @ (R + np.outer(t_kt, [0.0, 0.0, 1.0]) / PLANE_M) @ np.linalg.inv(K)
    image_t = cv2.warpPerspective(image_k, homography, (W, H),
                                  flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    image_t = np.clip(image_t.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)
    u = rng.uniform(0, W - 1, n)
    v = rng.uniform(0, H - 1, n)
    X = np.stack([(u - K[0, 2]) / K[0, 0] * PLANE_M, (v - K[1, 2]) / K[1, 1] * PLANE_M,
                  np.full(n, PLANE_M)])
    rows = np.vstack([X, u[None], v[None]]).astype(np.float32)
    T_true = np.eye(4)
    T_true[:3, :3] = R
    T_true[:3, 3] = t_kt
    return image_t, image_k, rows, T_true


def test_sample_reads_frame_pixels_and_their_derivatives_at_both_scales():
    for width in (200, 2400):     # the second is halved before sampling
        ramp = np.tile(np.arange(width, dtype=np.float32) * 0.2, (40, 1))
        prepared = prepare_image(ramp, sigma_px=0.0)
        assert prepared.scale == (1.0 if width == 200 else 0.5)
        u = np.array([10.0, 50.25, 120.5])
        got = sample(prepared, u, np.full(3, 20.0))
        np.testing.assert_allclose(got[:, 0], 0.2 * u, atol=1e-3)
        np.testing.assert_allclose(got[:, 1], 0.2, atol=1e-4)   # per frame pixel
        np.testing.assert_allclose(got[:, 2], 0.0, atol=1e-4)


def test_a_pure_rotation_error_is_recovered():
    omega = np.array([0.0015, -0.002, 0.001])
    image_t, image_k, rows, T_true = _plane_scene(omega, np.zeros(3))
    fit = refine_egomotion(prepare_image(image_t), prepare_image(image_k), rows,
                           np.ones(rows.shape[1], bool), np.eye(4), K, (W, H))
    assert fit.accepted and fit.cost_after < 0.2 * fit.cost_before
    np.testing.assert_allclose(fit.omega_rad, omega, atol=1e-4)
    np.testing.assert_allclose(fit.T_camk_camt, T_true, atol=1e-4)


def test_rotation_and_translation_scale_are_recovered_with_a_brightness_change():
    omega, t_kt = np.array([-0.001, 0.0015, 0.0]), np.array([0.0, 0.0, -1.5])
    image_t, image_k, rows, T_true = _plane_scene(omega, t_kt, gain=1.1, bias=-6.0)
    given = T_true.copy()
    given[:3, :3] = np.eye(3)
    given[:3, 3] = 1.2 * t_kt      # 20 % too long, and no rotation
    fit = refine_egomotion(prepare_image(image_t), prepare_image(image_k), rows,
                           np.ones(rows.shape[1], bool), given, K, (W, H), with_scale=True)
    assert fit.accepted
    np.testing.assert_allclose(fit.omega_rad, omega, atol=2.5e-4)   # 0.06 px
    assert fit.scale == pytest.approx(1 / 1.2 - 1, abs=0.01)
    np.testing.assert_allclose(fit.T_camk_camt[:3, 3], t_kt, atol=0.02)


def test_the_right_egomotion_stays_put():
    omega, t_kt = np.array([0.001, 0.0, -0.0005]), np.array([0.1, 0.0, -1.0])
    image_t, image_k, rows, T_true = _plane_scene(omega, t_kt)
    fit = refine_egomotion(prepare_image(image_t), prepare_image(image_k), rows,
                           np.ones(rows.shape[1], bool), T_true, K, (W, H))
    assert np.linalg.norm(fit.omega_rad) < 1.5e-4    # under 0.04 px here
    np.testing.assert_allclose(fit.T_camk_camt, T_true, atol=1e-4)


@pytest.mark.parametrize('case', ['few points', 'too large', 'flat image'])
def test_a_fit_it_cannot_trust_keeps_the_given_egomotion(case):
    omega = np.array([0.0, 0.001, 0.0])
    image_t, image_k, rows, _ = _plane_scene(omega, np.zeros(3))
    valid = np.ones(rows.shape[1], bool)
    if case == 'few points':
        valid[100:] = False
    if case == 'flat image':
        image_t = np.full_like(image_t, 128)
        image_k = np.full_like(image_k, 128)
    fit = refine_egomotion(prepare_image(image_t), prepare_image(image_k), rows, valid,
                           np.eye(4), K, (W, H),
                           max_rotation_rad=0.0005 if case == 'too large' else 0.01)
    assert not fit.accepted
    np.testing.assert_array_equal(fit.T_camk_camt, np.eye(4))


@pytest.mark.parametrize('with_scale', [False, True])
def test_the_kernel_fits_as_the_numpy_reference_does(with_scale):
    omega, t_kt = np.array([0.001, -0.0015, 0.0005]), np.array([0.05, 0.0, -1.0])
    image_t, image_k, rows, T_true = _plane_scene(omega, t_kt)
    given = T_true.copy()
    given[:3, :3] = np.eye(3)
    prepared_t, prepared_k = prepare_image(image_t), prepare_image(image_k)
    fits = [refine_egomotion(prepared_t, prepared_k, rows, np.ones(rows.shape[1], bool), given,
                             K, (W, H), with_scale=with_scale, kernel=kernel)
            for kernel in (True, False)]
    np.testing.assert_allclose(fits[0].T_camk_camt, fits[1].T_camk_camt, atol=1e-9)
    assert fits[0].cost_before == pytest.approx(fits[1].cost_before, rel=1e-9)
    assert fits[0].cost_after == pytest.approx(fits[1].cost_after, rel=1e-9)
    assert fits[0].accepted and fits[1].accepted


def test_float64_and_tiny_frames_are_taken_or_refused_without_error():
    omega = np.array([0.0, 0.001, 0.0])
    image_t, image_k, rows, _ = _plane_scene(omega, np.zeros(3))
    fit = refine_egomotion(prepare_image(image_t.astype(np.float64)),
                           prepare_image(image_k.astype(np.float64)), rows,
                           np.ones(rows.shape[1], bool), np.eye(4), K, (W, H))
    assert fit.accepted
    np.testing.assert_allclose(fit.omega_rad, omega, atol=1e-4)
    tiny = prepare_image(np.zeros((1, 1, 3), np.uint8))
    fit = refine_egomotion(tiny, tiny, rows, np.ones(rows.shape[1], bool), np.eye(4), K, (1, 1),
                           min_points=1)
    assert not fit.accepted


def test_a_singular_fit_is_refused_not_raised(monkeypatch):
    omega = np.array([0.0, 0.001, 0.0])
    image_t, image_k, rows, _ = _plane_scene(omega, np.zeros(3))
    # No texture in frame k: no gradient to fit the rotation on; what is left changes nothing.
    fit = refine_egomotion(prepare_image(image_t), prepare_image(np.zeros_like(image_k)), rows,
                           np.ones(rows.shape[1], bool), np.eye(4), K, (W, H))
    np.testing.assert_allclose(fit.T_camk_camt, np.eye(4), atol=1e-9)

    def singular(*_):
        raise np.linalg.LinAlgError('Singular matrix')

    monkeypatch.setattr(np.linalg, 'solve', singular)
    fit = refine_egomotion(prepare_image(image_t), prepare_image(image_k), rows,
                           np.ones(rows.shape[1], bool), np.eye(4), K, (W, H))
    assert not fit.accepted
    np.testing.assert_array_equal(fit.T_camk_camt, np.eye(4))
