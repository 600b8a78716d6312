"""Tests of sparse_enhance.nets.weights: roundtrips and every kind of bad file."""

import numpy as np
import pytest
from sparse_enhance.errors import WeightsError
from sparse_enhance.nets import build_net, load_weights, save_weights, weights_path
from sparse_enhance.nets.weights import FORMAT, read_weights
import torch


TINY = {'features': 8}


def _net(task='denoise', variant='ours_m', seed=0, **kwargs):
    torch.manual_seed(seed)
    net = build_net(task, variant, **{**TINY, **kwargs})
    with torch.no_grad():
        net.tail.weight.normal_(0.0, 0.1)
    return net.eval()


def _save(path, net, task='denoise', variant='ours_m'):
    return save_weights(path, net, task=task, variant=variant, block_size=7, num_sweeps=5,
                        training_data=['synth seed 11'], val_psnr=30.5,
                        config={'lr': 1e-3, 'crop': [64, 64]})


def _inputs(height=12, width=16):
    gen = torch.Generator().manual_seed(0)
    return {'current': torch.rand(1, 3, height, width, generator=gen),
            'warped': torch.rand(1, 2, 3, height, width, generator=gen),
            'unwarped': torch.rand(1, 2, 3, height, width, generator=gen),
            'mask': torch.ones(1, 2, 1, height, width),
            'confidence': torch.rand(1, 2, 1, height, width, generator=gen)}


def test_roundtrip_gives_same_outputs_and_metadata(tmp_path):
    net = _net()
    path = _save(tmp_path / 'sub' / 'denoise_ours_m.pt', net)
    loaded, meta = load_weights(path, expected_task='denoise', expected_variant='ours_m')
    assert not loaded.training
    assert meta['task'] == 'denoise' and meta['variant'] == 'ours_m'
    assert meta['block_size'] == 7 and meta['num_sweeps'] == 5
    assert meta['training_data'] == ['synth seed 11'] and meta['val_psnr'] == 30.5
    assert meta['config'] == {'lr': 1e-3, 'crop': [64, 64]}
    with torch.no_grad():
        np.testing.assert_array_equal(net(**_inputs()).numpy(), loaded(**_inputs()).numpy())
    assert list(tmp_path.joinpath('sub').iterdir()) == [path]  # no temp file left behind


def test_load_into_given_net(tmp_path):
    path = _save(tmp_path / 'w.pt', _net(seed=0))
    other = _net(seed=1)
    loaded, _ = load_weights(path, net=other)
    assert loaded is other
    np.testing.assert_array_equal(other.tail.weight.detach().numpy(),
                                  _net(seed=0).tail.weight.detach().numpy())


def test_file_is_plain_and_weights_only_loadable(tmp_path):
    path = _save(tmp_path / 'w.pt', _net())
    payload = torch.load(path, weights_only=True)
    assert payload['format'] == FORMAT and payload['arch'] == 'DenoiseNet'
    assert payload['arch_kwargs'] == {'inputs': 'flow', 'features': 8}


def test_missing_file(tmp_path):
    with pytest.raises(WeightsError, match='no such weights file'):
        load_weights(tmp_path / 'nope.pt')


def test_corrupt_file(tmp_path):
    path = _save(tmp_path / 'w.pt', _net())
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(WeightsError, match='cannot read weights'):
        load_weights(path)
    path.write_bytes(b'not a zip at all')
    with pytest.raises(WeightsError, match='cannot read weights'):
        load_weights(path)


def test_foreign_format_and_version(tmp_path):
    path = tmp_path / 'w.pt'
    torch.save({'state_dict': {}}, path)
    with pytest.raises(WeightsError, match='not a sparse_enhance weights file'):
        load_weights(path)
    payload = read_weights(_save(tmp_path / 'good.pt', _net()))
    torch.save(dict(payload, version=99), path)
    with pytest.raises(WeightsError, match='unsupported weights version 99'):
        load_weights(path)


def test_task_and_variant_mismatch(tmp_path):
    path = _save(tmp_path / 'w.pt', _net())
    with pytest.raises(WeightsError, match="task 'denoise', expected 'sr'"):
        load_weights(path, expected_task='sr')
    with pytest.raises(WeightsError, match="variant 'ours_m', expected 'single'"):
        load_weights(path, expected_variant='single')


def test_arch_mismatch(tmp_path):
    path = _save(tmp_path / 'w.pt', _net())
    with pytest.raises(WeightsError, match='architecture mismatch: file DenoiseNet'):
        load_weights(path, net=_net('deblur'))
    with pytest.raises(WeightsError, match='architecture arguments mismatch'):
        load_weights(path, net=_net(features=12))


def test_state_dict_key_and_shape_mismatch(tmp_path):
    payload = read_weights(_save(tmp_path / 'good.pt', _net()))
    bad = tmp_path / 'bad.pt'
    state = dict(payload['state_dict'])
    state.pop('tail.bias')
    torch.save(dict(payload, state_dict=state), bad)
    with pytest.raises(WeightsError, match="missing key 'tail.bias'"):
        load_weights(bad)
    state = dict(payload['state_dict'], **{'tail.weight': torch.zeros(3, 8, 3, 3)})
    torch.save(dict(payload, state_dict=state), bad)
    with pytest.raises(WeightsError, match=r"shape mismatch for 'tail.weight': file \(3, 8"):
        load_weights(bad)
    state = dict(payload['state_dict'], extra=torch.zeros(1))
    torch.save(dict(payload, state_dict=state), bad)
    with pytest.raises(WeightsError, match="unexpected key 'extra'"):
        load_weights(bad)


def test_save_checks_task_and_arch(tmp_path):
    with pytest.raises(WeightsError, match="task 'sr' does not use architecture DenoiseNet"):
        _save(tmp_path / 'w.pt', _net(), task='sr')
    with pytest.raises(WeightsError, match='no arch recorded'):
        _save(tmp_path / 'w.pt', torch.nn.Conv2d(1, 1, 1))


def test_weights_path_naming(tmp_path):
    assert weights_path('sr', 'ours_m', tmp_path) == tmp_path / 'sr_ours_m.pt'
    assert weights_path('deblur', 'single').name == 'deblur_single.pt'
    assert weights_path('deblur', 'single').parent.name == 'weights'


def test_sr_num_blocks_roundtrips_and_one_block_keeps_the_old_keys(tmp_path):
    one = build_net('sr', 'ours_m', features=8)
    assert 'backend.reconstruct.conv1.weight' in one.state_dict()
    net = _net('sr', 'ours_m', num_blocks=3)
    assert 'backend.reconstruct.2.conv2.weight' in net.state_dict()
    path = save_weights(tmp_path / 'sr_ours_m.pt', net, task='sr', variant='ours_m',
                        block_size=3, num_sweeps=5, training_data=[], val_psnr=None)
    loaded, _ = load_weights(path, expected_task='sr', expected_variant='ours_m')
    assert loaded.num_blocks == 3
    with torch.no_grad():
        np.testing.assert_array_equal(net(**_inputs()).numpy(), loaded(**_inputs()).numpy())
    with pytest.raises(ValueError, match='num_blocks must be >= 1'):
        build_net('sr', 'single', num_blocks=0)
