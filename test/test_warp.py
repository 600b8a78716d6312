"""Known-answer tests of sparse_enhance.core.warp (blocked fill, backward warp)."""

import numpy as np
import pytest

from sparse_enhance.core.warp import backward_warp, block_winners, warp_blocks
from sparse_enhance.errors import ConfigError

SIZE = (12, 9)


@pytest.mark.parametrize('block', [1, 3, 5, 7])
def test_isolated_point_fills_its_block(block):
    uv = np.array([[6.0, 4.0]], np.float32)
    flow, valid, depth = warp_blocks(uv, np.array([[1.5, -2.0]], np.float32),
                                     np.array([4.0], np.float32), block, SIZE)
    r = block // 2
    expected = np.zeros((9, 12), bool)
    expected[4 - r:4 + r + 1, 6 - r:6 + r + 1] = True
    np.testing.assert_array_equal(valid, expected)
    np.testing.assert_allclose(flow[valid], np.tile([1.5, -2.0], (block * block, 1)))
    assert not flow[~valid].any() and not depth[~valid].any()
    np.testing.assert_allclose(depth[valid], 4.0)


def test_blocked_fill_keeps_the_nearer_point():
    uv = np.array([[4.0, 4.0], [6.0, 4.0]], np.float32)
    flows = np.array([[1.0, 0.0], [-1.0, 0.0]], np.float32)
    for near in (0, 1):
        depth = np.array([10.0, 10.0], np.float32)
        depth[near] = 2.0
        flow, valid, out_depth = warp_blocks(uv, flows, depth, 3, SIZE)
        # Column 5 lies in both 3x3 blocks: the nearer point's flow wins there.
        np.testing.assert_allclose(flow[3:6, 5], np.tile(flows[near], (3, 1)))
        np.testing.assert_allclose(out_depth[3:6, 5], 2.0)
        far = 1 - near
        np.testing.assert_allclose(flow[4, [3, 7][far]], flows[far])


def test_block_winners_valid_and_gather():
    uv = np.array([[0.0, 0.0], [11.0, 8.0]], np.float32)
    winners = block_winners(uv, np.array([1.0, 2.0], np.float32), 3, SIZE)
    assert winners.valid().sum() == 8   # two corner blocks, 2x2 pixels each inside
    ids = winners.gather(np.array([7, 9], np.int32), empty=-1)
    assert ids[0, 0] == 7 and ids[8, 11] == 9 and ids[4, 5] == -1


@pytest.mark.parametrize('block', [0, 2, 17])
def test_bad_block_size_raises(block):
    with pytest.raises(ConfigError, match='block size'):
        block_winners(np.zeros((1, 2), np.float32), np.ones(1, np.float32), block, SIZE)


def test_backward_warp_constant_shift():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (9, 12, 3), dtype=np.uint8)
    flow = np.zeros((9, 12, 2), np.float32)
    flow[..., 0] = 2.0    # frame t at p is frame k at p + (2, 0)
    warped, mask = backward_warp(image, flow, np.ones((9, 12), bool))
    np.testing.assert_array_equal(warped[:, :10], image[:, 2:])
    assert mask[:, :10].all() and not mask[:, 10:].any()
    assert not warped[:, 10:].any()


def test_backward_warp_bilinear_half_pixel():
    image = np.tile(np.arange(12, dtype=np.float32) * 10.0, (9, 1))
    flow = np.zeros((9, 12, 2), np.float32)
    flow[..., 0] = 0.5
    valid = np.ones((9, 12), bool)
    valid[0] = False
    warped, mask = backward_warp(image, flow, valid)
    np.testing.assert_allclose(warped[1:, :11], image[1:, :11] + 5.0, atol=0.01)
    assert not mask[0].any() and not warped[0].any()


def _reference_winners(col, row, depth, block, size):
    """Return the plain blocked z-buffer: float64 keys, np.minimum.at, cv2.erode."""
    import cv2
    from sparse_enhance.core.projection import decode_index, depth_keys, key_image
    width, height = size
    keys = key_image(col, row, depth_keys(depth), width, height)
    blocked = cv2.erode(keys, np.ones((block, block), np.uint8))
    return (np.minimum(decode_index(blocked), len(depth)),
            np.minimum(decode_index(keys), len(depth)))


@pytest.mark.parametrize('block', [1, 3, 7])
def test_winners_kernel_matches_the_plain_blocked_zbuffer(block):
    from sparse_enhance.core.warp import winners_from_pixels
    rng = np.random.default_rng(block)
    size = (40, 30)
    n = 300
    col = rng.integers(0, 40, n).astype(np.int32)
    row = rng.integers(8, 25, n).astype(np.int32)
    depth = rng.choice([2.0, 2.0004, 5.0, 9.5], n).astype(np.float32)   # ties on depth_mm
    blocked, single = winners_from_pixels(col, row, depth, block, size, single=True)
    ref_blocked, ref_single = _reference_winners(col, row, depth, block, size)
    np.testing.assert_array_equal(blocked.expand(blocked.index, n), ref_blocked)
    np.testing.assert_array_equal(single.expand(single.index, n), ref_single)
    assert (ref_blocked < n).any() and (ref_blocked == n).any()


def test_warp_frame_matches_warp_blocks_and_cv2_remap():
    import cv2
    from sparse_enhance.core.warp import warp_frame
    rng = np.random.default_rng(5)
    width, height = 50, 32
    uv = np.stack([rng.uniform(-0.5, width - 0.5, 400), rng.uniform(10, 25, 400)], 1)
    uv = uv.astype(np.float32)
    flows = rng.uniform(-4, 4, (400, 2)).astype(np.float32)
    ok = rng.random(400) < 0.8
    flows[~ok] = 0.0
    depth = rng.uniform(1, 20, 400).astype(np.float32)
    image = rng.integers(0, 256, (height, width, 4), np.uint8)
    winners = block_winners(uv, depth, 3, (width, height))
    flow = np.empty((height, width, 2), np.float32)
    valid = np.empty((height, width), bool)
    warped = warp_frame(winners, np.concatenate([flows, [[0, 0]]]).astype(np.float32),
                        np.concatenate([ok, [False]]), image, flow, valid)
    ref_flow, covered, _ = warp_blocks(uv, flows, depth, 3, (width, height))
    np.testing.assert_array_equal(flow, ref_flow)
    np.testing.assert_array_equal(valid, winners.gather(np.concatenate([ok, [False]])[:-1],
                                                        empty=False))
    grid = np.stack(np.meshgrid(np.arange(width), np.arange(height)), -1).astype(np.float32)
    ref = cv2.remap(image, grid + ref_flow, None, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_array_equal(warped, ref)
    assert covered.any() and not covered.all() and valid.any()
    # Without the dense flow (flow=None): the same warp and validity, nothing else written.
    valid_only = np.zeros((height, width), bool)
    without = warp_frame(winners, np.concatenate([flows, [[0, 0]]]).astype(np.float32),
                         np.concatenate([ok, [False]]), image, None, valid_only)
    np.testing.assert_array_equal(without, warped)
    np.testing.assert_array_equal(valid_only, valid)


def test_warp_frame_optional_outputs_and_no_image():
    from sparse_enhance.core.warp import warp_frame
    rng = np.random.default_rng(6)
    width, height = 40, 30
    uv = np.stack([rng.uniform(0, width - 1, 200), rng.uniform(8, 20, 200)], 1)
    flows = rng.uniform(-3, 3, (200, 2)).astype(np.float32)
    ok = rng.random(200) < 0.7
    depth = rng.uniform(1, 30, 200).astype(np.float32)
    winners = block_winners(uv, depth, 5, (width, height))
    assert winners.row0 > 0 and winners.row0 + winners.index.shape[0] < height
    flow = np.full((height, width, 2), 7.0, np.float32)     # stale values must go
    valid = np.ones((height, width), bool)
    out_depth = np.full((height, width), 7.0, np.float32)
    valid_float = np.full((height, width), 7.0, np.float32)
    assert warp_frame(winners, np.concatenate([flows, [[0, 0]]]).astype(np.float32),
                      np.concatenate([ok, [False]]), None, flow, valid,
                      depth_table=np.concatenate([depth, [0]]).astype(np.float32),
                      depth=out_depth, valid_float=valid_float) is None
    ref_flow, _, ref_depth = warp_blocks(uv, flows, depth, 5, (width, height))
    ref_valid = winners.gather(ok, empty=False)
    np.testing.assert_array_equal(flow, ref_flow)
    np.testing.assert_array_equal(valid, ref_valid)
    np.testing.assert_array_equal(out_depth, ref_depth)
    np.testing.assert_array_equal(valid_float, ref_valid.astype(np.float32))
    # Neither an image nor a flow: the validity (and the optional outputs) alone.
    valid[:] = True
    out_depth[:] = 7.0
    assert warp_frame(winners, np.concatenate([flows, [[0, 0]]]).astype(np.float32),
                      np.concatenate([ok, [False]]), None, None, valid,
                      depth_table=np.concatenate([depth, [0]]).astype(np.float32),
                      depth=out_depth) is None
    np.testing.assert_array_equal(valid, ref_valid)
    np.testing.assert_array_equal(out_depth, ref_depth)


@pytest.mark.parametrize('with_image', [True, False])
def test_warp_frame_sample_out_is_flow_to_map_of_the_flow_bit_for_bit(with_image):
    # The whole image's sampling map without the dense flow (the feedback's): p + flow in
    # the band, p above and below it, and the warp read from it the same.
    from sparse_enhance.core.warp import flow_to_map, warp_frame
    rng = np.random.default_rng(8)
    width, height = 40, 30
    uv = np.stack([rng.uniform(0, width - 1, 200), rng.uniform(8, 20, 200)], 1)
    table = np.concatenate([rng.uniform(-3, 3, (200, 2)), [[0, 0]]]).astype(np.float32)
    ok = np.concatenate([rng.random(200) < 0.7, [False]])
    winners = block_winners(uv, rng.uniform(1, 30, 200).astype(np.float32), 3,
                            (width, height))
    assert winners.row0 > 0 and winners.row0 + winners.index.shape[0] < height
    image = rng.integers(0, 256, (height, width, 4), np.uint8) if with_image else None
    flow = np.empty((height, width, 2), np.float32)
    reference = warp_frame(winners, table, ok, image, flow, np.empty((height, width), bool))
    sample = np.full((height, width, 2), 7.0, np.float32)    # stale values must go
    warped = warp_frame(winners, table, ok, image, None, np.empty((height, width), bool),
                        sample_out=sample)
    np.testing.assert_array_equal(sample, flow_to_map(flow))
    assert sample[0, 3].tolist() == [3.0, 0.0] and (flow != 0).any()
    if with_image:
        np.testing.assert_array_equal(warped, reference)
    else:
        assert warped is None
    with pytest.raises(ValueError, match='sample_out'):
        warp_frame(winners, table, ok, image, None, np.empty((height, width), bool),
                   sample_out=np.empty((height, width, 2), np.float64))


def test_a_block_that_spreads_depth_gives_each_pixel_its_own_rotation_flow():
    # A pure rotation's flow depends on the pixel, not on the depth: spreading the point's
    # depth over its block gives every pixel its exact flow, where spreading the point's
    # flow is off by the flow's change across the block.
    from sparse_enhance.core.fill import inverse_depth_flow
    from sparse_enhance.core.geometry import euler_to_matrix
    from sparse_enhance.core.warp import warp_frame, winners_from_pixels
    width, height = 40, 30
    K = np.array([[30.0, 0.0, 19.5], [0.0, 30.0, 14.5], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(*np.radians([2.0, 3.0, 1.0]))
    col, row = np.array([10, 30]), np.array([8, 20])
    depth = np.array([5.0, 12.0], np.float32)
    winners, _ = winners_from_pixels(col, row, depth, 7, (width, height))
    truth = inverse_depth_flow(np.zeros((height, width), np.float32), T, K)  # any depth
    point = truth[row, col]           # each point's own flow
    flow_table = np.zeros((3, 2), np.float32)
    flow_table[:2] = point
    valid_table = np.array([True, True, False])
    depth_table = np.array([5.0, 12.0, 0.0], np.float32)
    outputs = {}
    for name, eq1 in (('flow', None), ('depth', (K @ T[:3, :3] @ np.linalg.inv(K),
                                                 np.zeros(3), 0.5))):
        flow = np.empty((height, width, 2), np.float32)
        valid = np.empty((height, width), bool)
        warp_frame(winners, flow_table, valid_table, None, flow, valid,
                   depth_table=depth_table, pixel_eq1=eq1)
        outputs[name] = flow, valid
    flow, valid = outputs['depth']
    np.testing.assert_array_equal(valid, outputs['flow'][1])
    assert valid.sum() == 2 * 49
    np.testing.assert_allclose(flow[valid], truth[valid], atol=1e-4)
    assert not flow[~valid].any()
    copied = np.abs(outputs['flow'][0][valid] - truth[valid]).max()
    assert copied > 0.05          # the copied flow misses at the block's edges
    with pytest.raises(ValueError, match='depth_table'):
        warp_frame(winners, flow_table, valid_table, None, flow, valid,
                   pixel_eq1=(np.eye(3), np.zeros(3), 0.5))
