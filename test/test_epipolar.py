"""Tests of sparse_enhance.core.epipolar: the fill's search along epipolar lines, known answers."""

import cv2
import numpy as np
import pytest
from sparse_enhance.core.epipolar import (epipolar_inverse_depth, search_fill, SEARCH_RHO,
                                          SEARCH_SCALE)
from sparse_enhance.core.fill import FILL_SCALE

K = np.array([[200.0, 0.0, 159.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])
SIZE = (320, 120)


def _texture(seed=0):
    rng = np.random.default_rng(seed)
    noise = rng.normal(128, 60, (SIZE[1], SIZE[0])).astype(np.float32)
    return np.clip(cv2.GaussianBlur(noise, (0, 0), 1.5) * 2 - 128, 0, 255).astype(np.uint8)


def _pose(translation):
    T = np.eye(4)
    T[:3, 3] = translation
    return T


def _seen_from(image_t, T, rho):
    # Frame k of a fronto-parallel plane at inverse depth rho: p_k ~ K (p / z + t rho), the
    # plane's homography K (I + t n^T rho) K^-1 with n = (0, 0, 1).
    H = K @ (np.eye(3) + np.outer(T[:3, 3], [0.0, 0.0, rho])) @ np.linalg.inv(K)
    return cv2.warpPerspective(image_t, H, SIZE, flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)


# The camera moves forward and sideways, back for t-1 and on for t+1: every cell has parallax.
POSES = [_pose([-0.2, 0.0, -0.4]), _pose([0.2, 0.0, 0.4])]


@pytest.mark.parametrize('rho', [0.125, -0.05])
def test_the_search_finds_the_inverse_depth_of_a_textured_plane(rho):
    # A plane 8 m away (and one whose effective inverse depth is negative: a vehicle that
    # outruns the camera along its own translation); the search against rho = 0 (the fill
    # above the band) finds it within a fraction of its step on the interior cells.
    image_t = _texture()
    frames = [(_seen_from(image_t, T, rho), T) for T in POSES]
    wc, hc = SIZE[0] // SEARCH_SCALE, SIZE[1] // SEARCH_SCALE
    found, taken = epipolar_inverse_depth(image_t, frames, K, np.zeros((hc, wc), np.float32))
    inner = (slice(2, -2), slice(3, -3))
    step = SEARCH_RHO[1] - SEARCH_RHO[0]
    assert np.median(np.abs(found[inner] - rho)) < 0.25 * step
    assert taken[inner].mean() > 0.95
    # Against the right inverse depth itself, nothing is taken.
    _, again = epipolar_inverse_depth(image_t, frames, K, np.full((hc, wc), rho, np.float32))
    assert again[inner].mean() < 0.05


def test_a_flat_image_takes_nothing():
    # Every hypothesis matches a flat sky: the cell keeps its own inverse depth.
    flat = np.full((SIZE[1], SIZE[0]), 200, np.uint8)
    _, taken = epipolar_inverse_depth(flat, [(flat, T) for T in POSES], K,
                                      np.zeros((15, 40), np.float32))
    assert not taken.any()


def test_search_fill_refills_the_lidar_pixels_whose_flow_is_wrong():
    # The LiDAR says 4 m (rho 0.25) on the left half; the scene is 8 m away (a vehicle the
    # static-world flow misses looks so): those LiDAR pixels are refilled with the searched
    # inverse depth, the right half (LiDAR right, 8 m) keeps its LiDAR.
    rho = 0.125
    image_t = _texture(1)
    frames = [(cv2.cvtColor(_seen_from(image_t, T, rho), cv2.COLOR_GRAY2RGB), T)
              for T in POSES]
    depth = np.full((SIZE[1], SIZE[0]), 8.0, np.float32)
    depth[:, :SIZE[0] // 2] = 4.0
    depth[:20] = 0.0      # above the band: no LiDAR, the fill's rho 0 there ('rotation')
    searched = search_fill(depth, cv2.cvtColor(image_t, cv2.COLOR_GRAY2RGB), frames, K,
                           'rotation')
    left, right = searched.refill[30:-16, 24:140], searched.refill[30:-16, 180:-24]
    assert left.mean() > 0.95 and right.mean() < 0.05
    assert not searched.refill[:20].any()      # no LiDAR there: nothing to refill
    np.testing.assert_array_equal(searched.depth, np.where(searched.refill, 0.0, depth))
    valid = np.ones_like(searched.refill)
    np.testing.assert_array_equal(searched.lidar_mask(valid), ~searched.refill)
    # The fill's grid: the searched inverse depth on the refilled cells and above the band.
    hc, wc = searched.dense.shape
    assert (wc, hc) == (SIZE[0] // FILL_SCALE, SIZE[1] // FILL_SCALE)
    assert np.median(np.abs(searched.dense[8:-4, 6:35] - rho)) < 0.01
    assert np.median(np.abs(searched.dense[1:4, 6:-6] - rho)) < 0.01
    assert 0.0 < searched.taken < 1.0


def test_search_fill_without_temporal_frames_is_the_plain_fill():
    from sparse_enhance.core.fill import dense_inverse_depth
    depth = np.full((SIZE[1], SIZE[0]), 8.0, np.float32)
    depth[:20] = 0.0
    searched = search_fill(depth, _texture(), [], K, 'rotation')
    np.testing.assert_array_equal(searched.dense, dense_inverse_depth(depth, FILL_SCALE,
                                                                      'rotation'))
    assert not searched.refill.any() and searched.taken == 0.0


def test_bad_inputs_raise():
    image = _texture()
    own = np.zeros((15, 40), np.float32)
    with pytest.raises(ValueError, match='window'):
        epipolar_inverse_depth(image, [(image, POSES[0])], K, own, window=2)
    with pytest.raises(ValueError, match='uint8'):
        epipolar_inverse_depth(image.astype(np.float32), [(image, POSES[0])], K, own)
    with pytest.raises(ValueError, match='frame k'):
        epipolar_inverse_depth(image, [(image[:50], POSES[0])], K, own)
    with pytest.raises(ValueError, match='even steps'):
        epipolar_inverse_depth(image, [(image, POSES[0])], K, own, rhos=(0.0, 0.1, 0.3))


def test_no_search_without_parallax():
    # A car at a standstill (and a pure rotation): no hypothesis moves any point, so nothing
    # is searched and the fill is the plain one; a translation of 0.2 m moves the corners by
    # pixels.
    from sparse_enhance.core.epipolar import parallax
    from sparse_enhance.core.fill import dense_inverse_depth
    from sparse_enhance.core.geometry import euler_to_matrix
    rotation = np.eye(4)
    rotation[:3, :3] = euler_to_matrix(*np.radians([0.5, 1.0, 0.0]))
    assert parallax(np.eye(4), K, SIZE) == 0.0
    assert parallax(rotation, K, SIZE) < 1e-6
    # A corner (160, 60) px from the centre, 0.2 m along the axis, rho -0.1 .. 0.4: the
    # corner's distance from the centre scales by 1 / (1 + 0.2 rho).
    assert parallax(_pose([0.0, 0.0, 0.2]), K, SIZE) == pytest.approx(
        np.hypot(160, 60) * abs(1 / (1 + 0.2 * 0.4) - 1 / (1 - 0.2 * 0.1)), rel=0.05)
    image = _texture()
    depth = np.full((SIZE[1], SIZE[0]), 8.0, np.float32)
    still = search_fill(depth, image, [(_seen_from(image, POSES[0], 0.3), np.eye(4)),
                                       (image, rotation)], K, 'rotation')
    assert not still.refill.any() and still.taken == 0.0
    np.testing.assert_array_equal(still.dense, dense_inverse_depth(depth, FILL_SCALE,
                                                                   'rotation'))


def test_standstill_transforms_keep_the_static_world_and_default_to_the_optical_axis():
    from sparse_enhance.core.epipolar import standstill_transforms, STANDSTILL_STEP_M
    from sparse_enhance.core.fill import inverse_depth_flow
    from sparse_enhance.core.geometry import euler_to_matrix
    # A creep of 1 cm a frame with a little rotation: every static point lands where it did,
    # its inverse depth scaled by a / (a + step).
    transforms = []
    for offset, angles in ((-1, [0.02, -0.01, 0.0]), (1, [-0.01, 0.03, 0.01])):
        T = _pose([0.0, 0.0, -0.01 * offset])
        T[:3, :3] = euler_to_matrix(*np.radians(angles))
        transforms.append(T)
    virtual, scale = standstill_transforms(transforms, [-1, 1])
    assert scale == pytest.approx(0.01 / (0.01 + STANDSTILL_STEP_M))
    rho = np.random.default_rng(0).uniform(0.0, 0.5, (SIZE[1], SIZE[0])).astype(np.float32)
    for T, V in zip(transforms, virtual):
        np.testing.assert_array_equal(V[:3, :3], T[:3, :3])
        np.testing.assert_allclose(inverse_depth_flow(rho * np.float32(scale), V, K),
                                   inverse_depth_flow(rho, T, K), atol=1e-4)
    # A dead stop: the optical axis forward (points come nearer camera t+1), scale 0.
    virtual, scale = standstill_transforms([np.eye(4), np.eye(4)], [-1, 1])
    assert scale == 0.0
    np.testing.assert_allclose(virtual[0][:3, 3], [0.0, 0.0, STANDSTILL_STEP_M])
    np.testing.assert_allclose(virtual[1][:3, 3], [0.0, 0.0, -STANDSTILL_STEP_M])


def test_at_a_standstill_the_search_follows_traffic_along_the_lane():
    # The car stands (both ego-motions the identity); on the left a vehicle drives away along
    # the lane (as a plane at effective inverse depth -0.05 seen along the virtual
    # translation), the right stands. With the frames' time offsets the search takes the
    # vehicle's cells (their LiDAR refilled) and leaves the rest; without them it is skipped.
    from sparse_enhance.core.epipolar import standstill_transforms
    from sparse_enhance.core.fill import inverse_depth_flow
    rho_vehicle = -0.05
    image_t = _texture(2)
    virtual, _ = standstill_transforms([np.eye(4), np.eye(4)], [-1, 1])
    frames = []
    for V in virtual:
        image_k = image_t.copy()
        image_k[:, :SIZE[0] // 2] = _seen_from(image_t, V, rho_vehicle)[:, :SIZE[0] // 2]
        frames.append((image_k, np.eye(4)))
    depth = np.full((SIZE[1], SIZE[0]), 8.0, np.float32)
    searched = search_fill(depth, image_t, frames, K, 'rotation', offsets=[-1, 1])
    assert searched.standstill
    left, right = searched.refill[16:-16, 24:130], searched.refill[16:-16, 180:-24]
    assert left.mean() > 0.9 and right.mean() < 0.05
    assert np.median(np.abs(searched.dense[4:-4, 6:32] - rho_vehicle)) < 0.01
    assert np.median(np.abs(searched.dense[4:-4, 46:-6])) < 1e-6   # static: rho 0, as the LiDAR
    # The fill's Eq. 1 with the returned ego-motions moves the vehicle where it went.
    for V, T in zip(virtual, searched.transforms):
        np.testing.assert_array_equal(T, V)
    flow = inverse_depth_flow(searched.dense, searched.transforms[1], K, (FILL_SCALE,) * 2)
    truth = inverse_depth_flow(np.full_like(searched.dense, rho_vehicle), virtual[1], K,
                               (FILL_SCALE,) * 2)
    assert np.median(np.abs(flow[4:-4, 6:32] - truth[4:-4, 6:32])) < 0.1
    skipped = search_fill(depth, image_t, frames, K, 'rotation')
    assert skipped.standstill and not skipped.refill.any() and skipped.taken == 0.0
