"""Tests of sparse_enhance.core.fill: known answers of the dense fill of the depth flow."""

import numpy as np
import pytest
from sparse_enhance.core.fill import (coarse_inverse_depth, dense_inverse_depth, densify,
                                      fill_flow, FillInput, inverse_depth_flow,
                                      propagate_inverse_depth)
from sparse_enhance.core.geometry import euler_to_matrix

K = np.array([[200.0, 0.0, 79.5], [0.0, 200.0, 29.5], [0.0, 0.0, 1.0]])
SIZE = (160, 60)  # (width, height)


def _pose(rotation_deg=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(*np.radians(rotation_deg))
    T[:3, 3] = translation
    return T


def _homography_flow(T, size=SIZE):
    width, height = size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    H = K @ T[:3, :3] @ np.linalg.inv(K)
    p = H @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    return np.stack([p[0] / p[2] - u.ravel(), p[1] / p[2] - v.ravel()], 1).reshape(
        height, width, 2)


def test_identity_pose_gives_zero_flow():
    rho = np.random.default_rng(0).uniform(0.0, 1.0, (5, 7)).astype(np.float32)
    np.testing.assert_array_equal(inverse_depth_flow(rho, np.eye(4), K), 0.0)


def test_rotation_only_fill_is_the_homography():
    T = _pose((0.4, -0.6, 0.3), (0.0, 0.0, 0.0))
    depth = np.zeros(SIZE[::-1], np.float32)
    filled = fill_flow(depth, T, K, mode='rotation', scale=4)
    expected = _homography_flow(T)
    inside = filled.mask
    assert inside.mean() > 0.8
    # The flow is computed per 4x4 cell and bilinearly upsampled: a projective map is
    # almost linear over a few pixels; the outer half cell is held constant (0.03 px here).
    np.testing.assert_allclose(filled.flow[inside], expected[inside], atol=0.03, rtol=0)
    inner = np.zeros_like(inside)
    inner[2:-2, 2:-2] = True
    inner &= inside
    np.testing.assert_allclose(filled.flow[inner], expected[inner], atol=2e-3, rtol=0)


def test_plane_flow_is_analytic():
    # A fronto-parallel plane at z = 10 m: flow = K t / z for a pure translation t.
    T = _pose(translation=(0.3, -0.1, 0.0))
    rho = np.full((SIZE[1], SIZE[0]), 0.1, np.float32)
    flow = inverse_depth_flow(rho, T, K)
    np.testing.assert_allclose(flow[..., 0], 200.0 * 0.3 / 10.0, atol=1e-5)
    np.testing.assert_allclose(flow[..., 1], 200.0 * -0.1 / 10.0, atol=1e-5)


def test_column_fill_continues_the_plane_upwards():
    # Lower half covered by the plane at 10 m, upper half empty: the column fill gives the
    # upper half the plane's depth, so its flow is the plane's.
    T = _pose((0.2, 0.1, -0.1), (0.2, 0.05, 0.5))
    height, width = SIZE[1], SIZE[0]
    depth = np.zeros((height, width), np.float32)
    depth[32:] = 10.0
    filled = fill_flow(depth, T, K, mode='column', scale=4)
    full = inverse_depth_flow(np.full((height, width), 0.1, np.float32), T, K)
    assert filled.mask[:32].mean() > 0.8 and not filled.mask[32:].any()
    sel = filled.mask.copy()
    np.testing.assert_allclose(filled.flow[sel], full[sel], atol=0.1, rtol=0)
    sel[:2] = sel[:, :2] = sel[:, -2:] = False
    np.testing.assert_allclose(filled.flow[sel], full[sel], atol=5e-3, rtol=0)


def test_coarse_inverse_depth_averages_covered_pixels():
    depth = np.zeros((4, 8), np.float32)
    depth[0, 0], depth[1, 1] = 2.0, 6.0    # cell (0, 0): 1 / mean(2, 6)
    depth[2:, 4:] = 5.0                    # cell (1, 1): all 1/5
    rho, known = coarse_inverse_depth(depth, 2)
    assert rho.shape == (2, 4)
    np.testing.assert_array_equal(known, [[True, False, False, False],
                                          [False, False, True, True]])
    np.testing.assert_allclose(rho[0, 0], 0.25, rtol=1e-6)
    np.testing.assert_allclose(rho[1, 2:], 0.2, rtol=1e-6)
    assert rho[~known].max() == 0.0


@pytest.mark.parametrize('mode,expected', [
    ('column', [[0.5, 0.0], [0.5, 0.0], [0.2, 0.0], [0.2, 0.0]]),
    ('rotation', [[0.0, 0.0], [0.5, 0.0], [0.5, 0.0], [0.2, 0.0]]),
])
def test_propagate_inverse_depth(mode, expected):
    rho = np.array([[9, 9], [0.5, 9], [9, 9], [0.2, 9]], np.float32)
    known = np.array([[0, 0], [1, 0], [0, 0], [1, 0]], bool)
    np.testing.assert_allclose(propagate_inverse_depth(rho, known, mode), expected)
    with pytest.raises(ValueError, match='mode'):
        propagate_inverse_depth(rho, known, 'nearest')


def test_densify_fills_only_empty_pixels_and_leaves_its_input():
    rng = np.random.default_rng(0)
    height, width = SIZE[1], SIZE[0]
    T = _pose((0.0, 1.0, 0.0))
    # Frame k: a smooth random image; frame t: frame k seen through the rotation.
    base = rng.uniform(0, 255, (height // 6, width // 6, 3)).astype(np.float32)
    import cv2
    image_k = cv2.resize(base, (width, height), interpolation=cv2.INTER_CUBIC).clip(
        0, 255).astype(np.uint8)
    flow = _homography_flow(T).astype(np.float32)
    grid = np.stack(np.meshgrid(np.arange(width), np.arange(height)), -1).astype(np.float32)
    image_t = cv2.remap(image_k, grid + flow, None, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
    depth = np.zeros((height, width), np.float32)
    depth[40:] = 20.0
    mask = depth > 0
    warped = np.full((height, width, 3), 7, np.uint8)
    confidence = mask.astype(np.float32)
    before = warped.copy(), mask.copy(), confidence.copy()
    out = densify(FillInput(image_t, image_k, warped, mask, confidence, depth, T, K),
                  fill_confidence=0.4)
    for given, copy in zip((warped, mask, confidence), before):
        np.testing.assert_array_equal(given, copy)
    warped, mask, confidence, filled = out.warped, out.mask, out.confidence, out.filled
    assert not (filled & (depth > 0)).any() and filled[:40].mean() > 0.7
    np.testing.assert_array_equal(warped[40:], before[0][40:])
    np.testing.assert_array_equal(confidence[40:], 1.0)
    np.testing.assert_array_equal(mask, before[1] | filled)
    assert confidence[filled].max() <= 0.4 + 1e-6
    # Where the filled flow is the true one, the filled warp matches frame t.
    inner = filled.copy()
    inner[:, :8] = inner[:, -8:] = False
    inner[:2] = False
    diff = np.abs(warped[inner].astype(float) - image_t[inner].astype(float))
    assert diff.mean() < 2.0
    assert np.median(confidence[inner]) > 0.35


def test_densify_with_a_shared_coarse_depth_in_place_gives_the_copies_values():
    # The Enhancer computes frame t's coarse inverse depth once for both temporal frames and
    # densifies into its slot buffers: the same values as the plain call.
    rng = np.random.default_rng(1)
    height, width = SIZE[1], SIZE[0]
    image_t = rng.integers(0, 256, (height, width, 3), np.uint8)
    image_k = rng.integers(0, 256, (height, width, 3), np.uint8)
    depth = np.where(rng.random((height, width)) > 0.5, rng.uniform(5, 40, (height, width)),
                     0).astype(np.float32)
    depth[:30] = 0
    mask = depth > 0
    T = _pose((0.0, 1.0, 0.0), (0.1, 0.0, 0.5))
    frame = FillInput(image_t, image_k, rng.integers(0, 256, (height, width, 3), np.uint8),
                      mask, rng.random((height, width)).astype(np.float32) * mask, depth, T, K)
    plain = densify(frame, mode='column')
    dense = dense_inverse_depth(depth, 4, 'column')
    np.testing.assert_array_equal(fill_flow(depth, T, K, mode='column', dense=dense).flow,
                                  fill_flow(depth, T, K, mode='column').flow)
    warped, confidence = frame.warped.copy(), frame.confidence.copy()
    done = densify(FillInput(image_t, image_k, warped, mask, confidence, depth, T, K),
                   mode='column', dense=dense, in_place=True)
    assert done.warped is warped and done.confidence is confidence
    for key in ('warped', 'mask', 'confidence', 'filled'):
        np.testing.assert_array_equal(getattr(done, key), getattr(plain, key))
    assert done.filled.any()
    with pytest.raises(ValueError, match='in_place'):
        densify(FillInput(image_t, image_k, warped[:, ::2], mask, confidence, depth, T, K),
                in_place=True)
    with pytest.raises(ValueError, match='grid'):
        fill_flow(depth, T, K, dense=dense[:-1])


def _legacy_key(spec, drive):
    # The cache key of a sample made before the fill, the family, the refinement and the
    # block spread existed: their fields left out.
    import dataclasses
    import hashlib
    import json
    from sparse_enhance.data.training import SAMPLE_VERSION
    legacy = {k: v for k, v in dataclasses.asdict(spec).items()
              if k not in ('fill', 'fill_confidence', 'fill_search', 'blur', 'degradation',
                           'copies', 'refine', 'block_spread')}
    text = json.dumps({'v': SAMPLE_VERSION, 'drive': str(drive.resolve()), **legacy},
                      sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def test_sample_spec_fill_keeps_old_cache_keys_and_only_fills_depth_flow(tmp_path):
    from sparse_enhance.data.training import fill_settings, SampleSpec
    spec = SampleSpec('denoise')
    # 'blur' only enters deblur keys (SampleSpec.key drops it for the other tasks).
    # 'degradation' and 'copies' came with the degradation family: fixed-protocol keys leave
    # them out, as they leave the fill out.
    assert spec.key(tmp_path) == _legacy_key(spec, tmp_path)
    assert SampleSpec('denoise', fill='rotation').key(tmp_path) != spec.key(tmp_path)
    assert fill_settings({'variant': 'ours_m', 'fill': 'column', 'fill_confidence': 0.3}) == {
        'fill': 'column', 'fill_confidence': 0.3, 'fill_search': False}
    # The epipolar search: only with a fill, its own key, none for the samples before it.
    assert fill_settings({'variant': 'ours_m', 'fill': 'rotation', 'fill_search': True})[
        'fill_search'] is True
    assert fill_settings({'variant': 'ours_m', 'fill_search': True})['fill_search'] is False
    filled = SampleSpec('denoise', fill='rotation')
    assert SampleSpec('denoise', fill='rotation', fill_search=True).key(tmp_path) != \
        filled.key(tmp_path)
    assert SampleSpec('denoise', fill_search=True).key(tmp_path) == spec.key(tmp_path)
    assert fill_settings({'variant': 'dis', 'fill': 'column'})['fill'] == 'none'
    assert fill_settings({})['fill'] == 'none'
    # The block spread: the task's by default (SR depth, the others the paper's flow); flow
    # samples keep the keys of the samples made before the spread existed.
    assert spec.block_spread == 'flow'
    sr, sr_flow = SampleSpec('sr'), SampleSpec('sr', block_spread='flow')
    assert sr.block_spread == 'depth' and sr.key(tmp_path) != sr_flow.key(tmp_path)
    assert sr_flow.key(tmp_path) == _legacy_key(sr_flow, tmp_path)


def test_sample_spec_refine_keeps_old_cache_keys_and_only_refines_depth_flow(tmp_path):
    import dataclasses
    import hashlib
    import json
    from sparse_enhance.data.training import (FILL_VERSION, refine_setting, SAMPLE_VERSION,
                                              SampleSpec)
    from sparse_enhance.errors import ConfigError
    # A filled spec keeps the key it had before the refinement existed.
    filled = SampleSpec('denoise', fill='rotation')
    legacy = {k: v for k, v in dataclasses.asdict(filled).items()
              if k not in ('blur', 'degradation', 'copies', 'refine', 'fill_search',
                           'block_spread')}
    text = json.dumps({'v': SAMPLE_VERSION, 'drive': str(tmp_path.resolve()), **legacy,
                       'fill_version': FILL_VERSION}, sort_keys=True)
    assert filled.key(tmp_path) == hashlib.sha1(text.encode()).hexdigest()[:16]
    assert SampleSpec('deblur', refine='rotation').key(tmp_path) != \
        SampleSpec('deblur').key(tmp_path)
    assert refine_setting({'variant': 'ours_m', 'refine': 'rotation'}) == 'rotation'
    assert refine_setting({'variant': 'dis', 'refine': 'rotation'}) == 'none'
    assert refine_setting({'variant': 'ours_m'}) == 'none'
    with pytest.raises(ConfigError, match='refine'):
        SampleSpec('deblur', refine='yes')


def _random_fill_case(seed, size):
    # Random frames, a LiDAR band from row 24 with holes, a random warp and confidence.
    rng = np.random.default_rng(seed)
    width, height = size
    T = _pose((0.3, -0.8, 0.2), (0.1, 0.0, 0.4))
    image_t = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    image_k = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    depth = np.zeros((height, width), np.float32)
    depth[24:] = rng.uniform(5.0, 30.0, (height - 24, width))
    depth[24:][rng.random((height - 24, width)) < 0.1] = 0.0    # holes inside the band
    warped = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    confidence = rng.uniform(0.0, 1.0, (height, width)).astype(np.float32)
    return image_t, image_k, warped, depth > 0, confidence, depth, T


@pytest.mark.parametrize('mode, size, scale', [
    ('rotation', SIZE, 4), ('column', SIZE, 4), ('rotation', (158, 61), 4),  # fractional cells
    ('column', SIZE, 1)])                                                    # no coarse grid
def test_densify_equals_the_direct_definition_bit_for_bit(mode, size, scale):
    # densify's kernels upsample the coarse flow and the mask themselves, remap mostly filled
    # rows whole and the holes of the band as a list, and build the photometric cue in uint8:
    # the results must be exactly those of fill_flow (cv2.resize), one remap of frame k at
    # p + flow and flow.photometric_confidence (what the weights trained on).
    import cv2
    from sparse_enhance.core.flow import photometric_confidence
    height, width = size[1], size[0]
    image_t, image_k, warped, mask, confidence, depth, T = _random_fill_case(3, size)
    ref_warped, ref_confidence = warped.copy(), confidence.copy()
    out = densify(FillInput(image_t, image_k, warped, mask, confidence, depth, T, K),
                  mode=mode, scale=scale, fill_confidence=0.5)
    warped, confidence, filled = out.warped, out.confidence, out.filled
    assert filled[:24].mean() > 0.5 and filled[24:].any()
    reference = fill_flow(depth, T, K, mode=mode, scale=scale)
    np.testing.assert_array_equal(filled, reference.mask & ~mask)
    np.testing.assert_array_equal(out.mask, mask | filled)
    flow = reference.flow
    grid = np.stack(np.meshgrid(np.arange(width), np.arange(height)), -1).astype(np.float32)
    full = cv2.remap(image_k, flow + grid, None, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    ref_warped[filled] = full[filled]
    np.testing.assert_array_equal(warped, ref_warped)
    rows = np.flatnonzero(filled.any(axis=1))
    band = slice(rows[0], rows[-1] + 1)
    cue = photometric_confidence(image_t[band], ref_warped[band], filled[band]) * np.float32(0.5)
    ref_confidence[band][filled[band]] = cue[filled[band]]
    np.testing.assert_array_equal(confidence, ref_confidence)


def test_densify_writes_the_filled_pixels_sampling_points_into_sample_out():
    # The feedback warps the previous output with the slot's whole map: the fill's sampling
    # points must be fill_flow's p + flow (within float32 rounding: the kernel adds in its own
    # order), the LiDAR pixels' entries untouched, and a remap of frame k with the map must
    # give densify's warp on every filled pixel bit for bit.
    import cv2
    width, height = SIZE
    image_t, image_k, warped, mask, confidence, depth, T = _random_fill_case(5, SIZE)
    sample = np.full((height, width, 2), -7.0, np.float32)
    out = densify(FillInput(image_t, image_k, warped, mask, confidence, depth, T, K),
                  mode='column', scale=4, sample_out=sample)
    filled = out.filled
    assert filled[:24].mean() > 0.5 and filled[24:].any()
    grid = np.stack(np.meshgrid(np.arange(width), np.arange(height)), -1).astype(np.float32)
    expected = fill_flow(depth, T, K, mode='column', scale=4).flow + grid
    np.testing.assert_allclose(sample[filled], expected[filled], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(sample[~filled], -7.0)
    rewarped = cv2.remap(image_k, sample, None, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_array_equal(rewarped[filled], out.warped[filled])
    with pytest.raises(ValueError, match='sample_out'):
        densify(FillInput(image_t, image_k, warped, mask, confidence, depth, T, K),
                sample_out=np.zeros((height, width, 2), np.float64))
