"""Tests of sparse_enhance.nets: shapes, zero-init residual, determinism, input checks."""

import numpy as np
import pytest
from sparse_enhance.nets import build_net, count_parameters, VARIANTS
from sparse_enhance.nets.blocks import (BicubicPhases, BilinearPhases, graph_export,
                                        pack_padded, patch_embed, SHARPEN_GAIN, UnsharpBand)
from sparse_enhance.nets.input_modes import split_inputs
import torch
import torch.nn.functional as F


TINY = {'features': 8}


def _inputs(batch=2, num_temporal=2, height=13, width=18, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return {
        'current': torch.rand(batch, 3, height, width, generator=gen),
        'warped': torch.rand(batch, num_temporal, 3, height, width, generator=gen),
        'unwarped': torch.rand(batch, num_temporal, 3, height, width, generator=gen),
        'mask': (torch.rand(batch, num_temporal, 1, height, width, generator=gen) > 0.5).float(),
        'confidence': torch.rand(batch, num_temporal, 1, height, width, generator=gen),
        'depth': torch.rand(batch, 1, height, width, generator=gen),
    }


def _randomise_tail(net, seed=1):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        net.tail.weight.copy_(torch.randn(net.tail.weight.shape, generator=gen) * 0.1)


@pytest.mark.parametrize('task,factor', [('sr', 4), ('deblur', 1), ('denoise', 1)])
@pytest.mark.parametrize('variant', list(VARIANTS))
def test_output_shape_and_range(task, factor, variant):
    torch.manual_seed(0)
    net = build_net(task, variant, **TINY).eval()
    _randomise_tail(net)
    inputs = _inputs()
    with torch.no_grad():
        out = net(**inputs)
    assert out.shape == (2, 3, 13 * factor, 18 * factor)
    assert out.dtype == torch.float32
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
@pytest.mark.parametrize('variant', ['single', 'vefusion', 'ours_m'])
def test_untrained_net_returns_its_baseline(task, variant):
    torch.manual_seed(0)
    net = build_net(task, variant, **TINY).eval()
    inputs = _inputs(height=15, width=21)
    with torch.no_grad():
        out = net(**inputs)
    current = inputs['current']
    if task == 'sr':
        expected = F.interpolate(current, scale_factor=4, mode='bicubic',
                                 align_corners=False).clamp(0, 1)
    else:
        expected = current
    np.testing.assert_allclose(out.numpy(), expected.numpy(), atol=1e-5, rtol=0)


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
def test_same_seed_same_net_and_output(task):
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        net = build_net(task, 'ours_m', **TINY).eval()
        _randomise_tail(net)
        with torch.no_grad():
            outs.append(net(**_inputs()).numpy())
    np.testing.assert_array_equal(outs[0], outs[1])
    torch.manual_seed(4)
    other = build_net(task, 'ours_m', **TINY).eval()
    _randomise_tail(other)
    with torch.no_grad():
        assert not np.allclose(other(**_inputs()).numpy(), outs[0])


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
def test_flow_net_uses_warped_frames_and_single_ignores_them(task):
    torch.manual_seed(0)
    inputs = _inputs()
    changed = dict(inputs, warped=torch.zeros_like(inputs['warped']),
                   unwarped=torch.zeros_like(inputs['unwarped']))
    for variant, should_change in (('ours_m', True), ('single', False)):
        net = build_net(task, variant, **TINY).eval()
        _randomise_tail(net)
        with torch.no_grad():
            diff = (net(**inputs) - net(**changed)).abs().max().item()
        assert (diff > 1e-4) == should_change, (variant, diff)


def test_vefusion_uses_depth():
    torch.manual_seed(0)
    net = build_net('denoise', 'vefusion', **TINY).eval()
    _randomise_tail(net)
    inputs = _inputs()
    with torch.no_grad():
        a = net(**inputs)
        b = net(**dict(inputs, depth=torch.zeros_like(inputs['depth'])))
    assert (a - b).abs().max().item() > 1e-4


def test_parameter_counts_about_equal():
    for task in ('sr', 'deblur', 'denoise'):
        counts = [count_parameters(build_net(task, v)) for v in ('single', 'vefusion', 'ours_m')]
        # "About the same" (paper): within 15 %; the widest spread is deblur's, 10.2 %
        # (46k single vs 51k ours: the temporal branch is a larger share of the 2-layer RDBs).
        assert max(counts) / min(counts) < 1.15, (task, counts)
        assert max(counts) < 1_250_000  # <= 5 MB of float32


@pytest.mark.parametrize('factor', [2, 4])
def test_bicubic_phases_equal_torch_bicubic(factor):
    x = torch.rand(2, 3, 7, 9, generator=torch.Generator().manual_seed(0))
    out = torch.nn.PixelShuffle(factor)(BicubicPhases(factor)(x))
    ref = F.interpolate(x, scale_factor=factor, mode='bicubic', align_corners=False)
    np.testing.assert_allclose(out.numpy(), ref.numpy(), atol=1e-6, rtol=0)


@pytest.mark.parametrize('factor', [2, 4])
def test_bilinear_phases_equal_torch_bilinear(factor):
    # Random values: a wrong phase offset or border rule shows at every pixel or at the border.
    x = torch.randn(2, 2, 6, 11, generator=torch.Generator().manual_seed(3))
    out = torch.nn.PixelShuffle(factor)(BilinearPhases(factor, 2)(x))
    ref = F.interpolate(x, scale_factor=factor, mode='bilinear', align_corners=False)
    assert out.shape == ref.shape == (2, 2, 6 * factor, 11 * factor)
    np.testing.assert_allclose(out.numpy(), ref.numpy(), atol=1e-6, rtol=0)


def test_pack_padded_equals_cat_and_reflect_pad():
    gen = torch.Generator().manual_seed(0)
    a, b = torch.rand(2, 3, 7, 9, generator=gen), torch.rand(2, 1, 7, 9, generator=gen)
    packed = pack_padded([a, b], 4)
    ref = F.pad(torch.cat([a, b], dim=1), (0, 3, 0, 1), mode='reflect')
    np.testing.assert_array_equal(packed.numpy(), ref.numpy())
    assert packed.is_contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize('height, width', [(7, 9), (8, 12), (22, 37), (3, 5), (4, 4)])
def test_patch_embed_equals_the_strided_conv_of_the_padded_concatenation(height, width):
    gen = torch.Generator().manual_seed(1)
    parts = [torch.rand(2, c, height, width, generator=gen) for c in (3, 1, 2)]
    weight, bias = torch.randn(5, 6, 4, 4, generator=gen), torch.randn(5, generator=gen)
    pad = ((-width) % 4, (-height) % 4)
    ref = F.conv2d(F.pad(torch.cat(parts, 1), (0, pad[0], 0, pad[1]), mode='reflect'),
                   weight, bias, stride=4)
    out = patch_embed(parts, weight, bias, 4)
    assert out.shape == ref.shape == (2, 5, -(-height // 4), -(-width // 4))
    np.testing.assert_allclose(out.numpy(), ref.numpy(), atol=1e-5, rtol=0)


@pytest.mark.parametrize('task', ['deblur', 'denoise'])
@pytest.mark.parametrize('layout', ['frames', 'nchw'])
def test_the_fast_full_resolution_path_gives_the_reference_expressions_output(task, layout):
    # Eager torch sums on channels-innermost views and embeds the parts unconcatenated; the
    # graph export keeps cat + pad + the NCHW blend. Both inputs' layouts give the same output.
    torch.manual_seed(0)
    net = build_net(task, 'ours_m', **TINY).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    inputs = _inputs(height=22, width=37)
    if layout == 'frames':     # as nets.inputs.image_tensor gives them: channels innermost
        for key in ('current', 'warped', 'unwarped'):
            inputs[key] = inputs[key].movedim(-3, -1).contiguous().movedim(-1, -3)
    with torch.inference_mode():
        fast = net(**inputs)
        with graph_export():
            ref = net(**inputs)
    np.testing.assert_allclose(fast.numpy(), ref.numpy(), atol=1e-6, rtol=0)
    assert float((fast - inputs['current']).abs().max()) > 1e-3     # the blend did something


def test_missing_or_misshaped_inputs_raise():
    net = build_net('sr', 'ours_m', **TINY)
    inputs = _inputs()
    with pytest.raises(ValueError, match='warped is required'):
        net(**dict(inputs, warped=None))
    with pytest.raises(ValueError, match='mask must have shape'):
        net(**dict(inputs, mask=inputs['mask'][:, :1]))
    with pytest.raises(ValueError, match='unknown variant'):
        build_net('sr', 'rbpn')
    with pytest.raises(ValueError, match='unknown task'):
        build_net('inpaint')
    with pytest.raises(ValueError, match='input mode'):
        split_inputs('optical', 2, **_inputs())


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    net = build_net('deblur', 'ours_m', **TINY).train()
    _randomise_tail(net)
    loss = net(**_inputs()).mean()
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.abs().sum()]
    assert missing == []


def _check_constant_blend(net: torch.nn.Module, gate: str) -> None:
    """Check out = F_t + sum_k a_k g_k (WF_k - F_t) for constant blend weights a = (0.25, 0.5)."""
    with torch.no_grad():
        net.tail.bias[-2:] = torch.tensor([0.25, 0.5])
    inputs = _inputs(height=16, width=20)
    with torch.no_grad():
        out = net(**inputs)
    cur, warped, g = inputs['current'], inputs['warped'], inputs[gate]
    expected = cur + 0.25 * g[:, 0] * (warped[:, 0] - cur) + 0.5 * g[:, 1] * (warped[:, 1] - cur)
    np.testing.assert_allclose(out.numpy(), expected.clamp(0, 1).numpy(), atol=1e-5, rtol=0)


def test_temporal_blend_adds_masked_warped_frames():
    torch.manual_seed(0)
    net = build_net('denoise', 'ours_m', **TINY).eval()
    assert net.temporal_blend and not build_net('denoise', 'single', **TINY).temporal_blend
    _check_constant_blend(net, 'mask')


def test_confidence_gate_blends_by_confidence():
    torch.manual_seed(0)
    _check_constant_blend(build_net('deblur', 'ours_m', blend_gate='confidence', **TINY).eval(),
                          'confidence')
    with pytest.raises(ValueError, match='blend_gate'):
        build_net('denoise', 'ours_m', blend_gate='depth', **TINY)


@pytest.mark.parametrize('height, width', [(16, 23), (3, 9)])
def test_unsharp_band_is_the_frame_minus_cv2s_gaussian(height, width):
    import cv2
    x = np.random.default_rng(0).random((height, width, 3), dtype=np.float32)
    band = UnsharpBand()(torch.from_numpy(x).permute(2, 0, 1)[None])[0].permute(1, 2, 0)
    border = cv2.BORDER_REFLECT_101 if min(height, width) > 3 else cv2.BORDER_REPLICATE
    ref = x - cv2.GaussianBlur(x, (7, 7), 1.0, borderType=border)
    np.testing.assert_allclose(band.numpy(), ref, atol=1e-6, rtol=0)
    flat = torch.full((1, 3, 8, 8), 0.3)
    assert float(UnsharpBand()(flat).abs().max()) < 1e-6     # a flat frame has no high band


def test_sharpen_adds_a_gated_unsharp_mask_and_starts_at_none():
    torch.manual_seed(0)
    net = build_net('deblur', 'single', sharpen=True, **TINY).eval()
    plain = build_net('deblur', 'single', **TINY).eval()
    assert net.sharpen is not None and plain.sharpen is None
    assert build_net('sr', 'single', **TINY).sharpen is None      # upscale 1 only
    inputs = _inputs(height=16, width=20)
    with torch.no_grad():
        np.testing.assert_array_equal(net(**inputs).numpy(), inputs['current'].numpy())
        net.sharpen_gate.bias.fill_(0.05)                        # amount 0.05 * gain everywhere
        out = net(**inputs)
        cur = inputs['current']
        ref = (cur + 0.05 * SHARPEN_GAIN * UnsharpBand()(cur)).clamp(0, 1)
        np.testing.assert_allclose(out.numpy(), ref.numpy(), atol=1e-5, rtol=0)
        with graph_export():
            np.testing.assert_allclose(net(**inputs).numpy(), out.numpy(), atol=1e-6, rtol=0)
    net.train()
    net(**inputs).mean().backward()
    assert float(net.sharpen_gate.weight.grad.abs().sum()) > 0
