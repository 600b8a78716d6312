"""Tests of the network runtimes (sparse_enhance/nets/runtime.py): outputs equal eager's."""

import dataclasses

import numpy as np
import pytest
from sparse_enhance.nets import build_net, load_weights, weights_path
from sparse_enhance.nets.inputs import quantize_inputs
from sparse_enhance.nets.runtime import (INPUT_NAMES, OpenVINONet, quantized_arrays,
                                         run_image, TracedNet, uint8_image, wrap)
import torch

#: Odd sizes: the deblur / denoise nets reflect-pad to their unshuffle factor 4 inside.
H, W = 22, 37


def _perturbed(task, variant, **kwargs):
    torch.manual_seed(0)
    net = build_net(task, variant, features=8, **kwargs).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))      # not the identity of a fresh net
    return net


def _inputs(seed, h=H, w=W, temporal=2):
    gen = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.rand(*shape, generator=gen)

    return {'current': rand(1, 3, h, w), 'warped': rand(1, temporal, 3, h, w),
            'unwarped': rand(1, temporal, 3, h, w),
            'mask': (rand(1, temporal, 1, h, w) > 0.3).float(),
            'confidence': rand(1, temporal, 1, h, w), 'depth': rand(1, 1, h, w)}


def _assert_equal(net, run, inputs, atol=1e-4):
    with torch.inference_mode():
        expected = net(**inputs)
        got = run(**inputs)
    assert got.shape == expected.shape and got.dtype == torch.float32
    np.testing.assert_allclose(got.numpy(), expected.numpy(), atol=atol, rtol=0)


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
@pytest.mark.parametrize('variant', ['ours_m', 'vefusion', 'single'])
def test_openvino_gives_the_eager_output(task, variant):
    net = _perturbed(task, variant)
    run = wrap(net, 'openvino')
    assert isinstance(run, OpenVINONet) and run.inputs == net.inputs
    _assert_equal(net, run, _inputs(1))


@pytest.mark.parametrize('task', ['sr', 'deblur'])
def test_openvino_keeps_no_state_between_calls_of_the_recurrent_nets(task):
    # The hidden state runs over the temporal frames within one call: a converted graph that
    # kept any of it would give a different output for the same input after another input.
    net = _perturbed(task, 'ours_m')
    run = OpenVINONet(net)
    a, b = _inputs(1), _inputs(2)
    for inputs in (a, b, a):
        _assert_equal(net, run, inputs)
    assert len(run._traces) == 1                     # one shape, converted once


def test_openvino_converts_once_per_shape_and_drops_the_oldest():
    net = _perturbed('denoise', 'ours_m')
    run = OpenVINONet(net, max_shapes=2)
    for h in (20, 24, 20, 28):
        _assert_equal(net, run, _inputs(h, h=h))
    assert [key[0] for key in run._traces] == [(1, 3, 24, W), (1, 3, 28, W)]  # first in, out


def test_openvino_with_more_temporal_frames():
    net = _perturbed('deblur', 'ours_m', num_temporal=3)
    _assert_equal(net, OpenVINONet(net, threads=1), _inputs(3, temporal=3))


def test_openvino_bf16_keeps_the_eager_output_of_the_4_frame_denoise_weights():
    from sparse_enhance.pipeline.networks import shipped_weights
    net, _ = load_weights(shipped_weights('denoise', 'centered5'), 'denoise', 'ours_m')
    assert net.num_temporal == 4
    run = wrap(net, 'openvino_bf16')
    inputs = _inputs(4, h=64, w=96, temporal=4)
    with torch.inference_mode():
        diff = (run(**inputs) - net(**inputs)).abs()
    assert float(diff.max()) < 8 / 255 and float(diff.mean()) < 0.5 / 255


def test_openvino_gives_the_eager_output_of_shipped_weights():
    net, _ = load_weights(weights_path('deblur', 'ours_m'), 'deblur', 'ours_m')
    _assert_equal(net, wrap(net, 'openvino'), _inputs(4, h=64, w=96))


@pytest.mark.parametrize('task', ['deblur', 'denoise', 'sr'])
def test_openvino_bf16_stays_within_a_few_levels_of_the_shipped_weights_eager_output(task):
    # bfloat16 keeps 8 bits of mantissa: not equal, but close (exact on a CPU without it).
    net, _ = load_weights(weights_path(task, 'ours_m'), task, 'ours_m')
    run = wrap(net, 'openvino_bf16')
    assert isinstance(run, OpenVINONet) and run.precision == 'bf16'
    inputs = _inputs(4, h=64, w=96)
    with torch.inference_mode():
        diff = (run(**inputs) - net(**inputs)).abs()
    assert float(diff.max()) < 8 / 255 and float(diff.mean()) < 0.5 / 255


def _quantized(seed, h=H, w=W, temporal=2, scale=1):
    rng = np.random.default_rng(seed)
    mask = rng.random((temporal, h, w)) > 0.3
    depth = np.where(rng.random((h, w)) > 0.8, rng.uniform(2, 70, (h, w)), 0).astype(np.float32)
    return quantize_inputs(rng.integers(0, 256, (h, w, 3), np.uint8),
                           rng.integers(0, 256, (temporal, h, w, 3), np.uint8),
                           rng.integers(0, 256, (temporal, h, w, 3), np.uint8), mask,
                           rng.random((temporal, h, w)).astype(np.float32) * mask, depth)


@pytest.mark.parametrize('task', ['sr', 'deblur', 'denoise'])
@pytest.mark.parametrize('variant', ['ours_m', 'vefusion', 'single'])
def test_openvino_on_quantized_inputs_gives_the_image_of_the_float_path(task, variant):
    # The uint8 -> float conversion and the layouts move into the compiled graph: the
    # image equals the eager network's on input_tensors (at most one level apart where a
    # value sits on a rounding edge).
    net = _perturbed(task, variant)
    run = wrap(net, 'openvino')
    inputs = _quantized(6)
    expected = run_image(net, inputs)
    got = run_image(run, inputs)
    assert got.dtype == np.uint8 and got.shape == expected.shape
    diff = np.abs(got.astype(int) - expected)
    assert diff.max() <= 1 and diff.mean() < 0.01
    assert len(run._quantized) == 1 and not run._traces     # no float-path model made
    # A second frame of that shape: compiled once, its planar images in the same buffers.
    second = _quantized(7)
    diff = np.abs(run_image(run, second).astype(int) - run_image(net, second))
    assert diff.max() <= 1 and diff.mean() < 0.01
    assert len(run._quantized) == 1
    # With a frame prior (deblur) both paths read it as frame t.
    prior = dataclasses.replace(second, prior=(255 - second.current).astype(np.uint8))
    diff = np.abs(run_image(run, prior).astype(int) - run_image(net, prior))
    assert diff.max() <= 1 and diff.mean() < 0.01
    assert not np.array_equal(run_image(net, prior), run_image(net, second))


def test_quantized_arrays_are_in_the_compiled_layout():
    inputs = _quantized(8)
    arrays = quantized_arrays(inputs)
    # The images planar (channels first), the rest views.
    assert arrays['current'].shape == (1, 3, H, W) and arrays['warped'].shape == (1, 2, 3, H, W)
    np.testing.assert_array_equal(arrays['current'][0], inputs.current.transpose(2, 0, 1))
    for name in ('warped', 'unwarped'):
        np.testing.assert_array_equal(arrays[name][0], getattr(inputs, name).transpose(0, 3, 1, 2))
    assert arrays['mask'].dtype == np.uint8 and arrays['mask'].shape == (1, 2, 1, H, W)
    assert arrays['confidence'].shape == (1, 2, 1, H, W) and arrays['depth'].shape == (1, 1, H, W)
    assert np.shares_memory(arrays['confidence'], inputs.confidence)
    np.testing.assert_array_equal(arrays['mask'][0, :, 0], inputs.mask)
    # Into given buffers of the right shapes (reused), new arrays for others.
    # A frame prior (the deblur task's) is what goes in as the current frame.
    with_prior = dataclasses.replace(inputs, prior=(255 - inputs.current).astype(np.uint8))
    np.testing.assert_array_equal(quantized_arrays(with_prior)['current'][0],
                                  with_prior.prior.transpose(2, 0, 1))
    buffers = {'warped': np.zeros((1, 2, 3, H, W), np.uint8), 'current': np.zeros((1, 3, 2, 2))}
    again = quantized_arrays(_quantized(9), buffers)
    assert again['warped'] is buffers['warped'] and again['current'] is not buffers['current']
    np.testing.assert_array_equal(again['warped'][0], _quantized(9).warped.transpose(0, 3, 1, 2))


def test_uint8_image_rounds_and_clips_as_the_torch_expression():
    x = np.array([[[-0.2, 0.0, 0.5 / 255], [0.5, 1.0, 1.3]]], np.float32)
    np.testing.assert_array_equal(uint8_image(x), [[[0, 0, 1], [128, 255, 255]]])
    rand = np.random.default_rng(0).random((5, 7, 3), dtype=np.float32)
    expected = (torch.from_numpy(rand).clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).numpy()
    np.testing.assert_array_equal(uint8_image(rand), expected)


def test_openvino_rejects_an_unknown_precision():
    with pytest.raises(ValueError, match='precision must be one of'):
        OpenVINONet(_perturbed('sr', 'single'), precision='int8')


def test_wrap_picks_the_runtime():
    net = _perturbed('sr', 'single')
    assert wrap(net, 'eager') is net
    assert isinstance(wrap(net, 'jit'), TracedNet)
    assert wrap(net, 'openvino').precision == 'f32'
    with pytest.raises(ValueError, match='runtime must be one of'):
        wrap(net, 'onnx')
    assert INPUT_NAMES[0] == 'current'


def test_openvino_conversion_opts_out_of_telemetry(monkeypatch):
    monkeypatch.delenv('OPENVINO_TELEMETRY_OPTOUT', raising=False)
    net = _perturbed('sr', 'single')
    OpenVINONet(net)(**_inputs(5, h=8, w=8))
    import os
    assert os.environ['OPENVINO_TELEMETRY_OPTOUT'] == '1'


def test_pack_padded_of_the_graph_export_equals_the_buffer():
    from sparse_enhance.nets.blocks import graph_export, pack_padded
    gen = torch.Generator().manual_seed(6)
    parts = [torch.rand(2, c, 9, 14, generator=gen) for c in (3, 1, 4)]
    for multiple in (1, 4):
        buffer = pack_padded(parts, multiple)
        with graph_export():
            graph = pack_padded(parts, multiple)
        assert graph.shape == buffer.shape == (2, 8, 9 + (-9) % multiple, 14 + (-14) % multiple)
        assert torch.equal(graph, buffer)
    with pytest.raises(RuntimeError), graph_export():
        raise RuntimeError
    assert pack_padded(parts, 4).stride()[1] == 1          # back to the channels_last buffer


def test_a_fork_after_openvino_does_not_inherit_its_garbage():
    import gc
    import multiprocessing
    from sparse_enhance.nets import build_net
    from sparse_enhance.nets.runtime import wrap
    net = build_net('denoise', 'single', features=8).eval()
    ov = wrap(net, 'openvino')
    x = torch.zeros((1, 3, 16, 16))
    masks = torch.zeros((1, 2, 1, 16, 16))
    frames = torch.zeros((1, 2, 3, 16, 16))
    ov(x, warped=frames, unwarped=frames, mask=masks, confidence=masks,
       depth=torch.zeros((1, 1, 16, 16)))
    cycle = [ov]
    cycle.append(cycle)          # unreachable garbage once dropped, holding a compiled model
    del ov, cycle
    gc.disable()                 # as between two automatic collections
    try:
        ctx = multiprocessing.get_context('fork')
        child = ctx.Process(target=gc.collect)
        child.start()
        child.join(timeout=60)
        hung = child.is_alive()
        if hung:
            child.kill()
    finally:
        gc.enable()
    assert not hung and child.exitcode == 0
