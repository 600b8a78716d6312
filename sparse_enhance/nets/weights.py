"""Weights files: save a network with its metadata, load it back and check it fits.

A weights file is ``torch.save`` of a plain dict (loadable with ``weights_only=True``)::

    {'format': 'sparse_enhance-weights', 'version': 1,
     'arch': 'SRNet', 'arch_kwargs': {'inputs': 'flow', 'features': 24, ...},
     'metadata': {'task': 'sr', 'variant': 'ours_m', 'block_size': 3, 'num_sweeps': 5,
                  'training_data': [...], 'val_psnr': 27.1, 'config': {...}},
     'state_dict': {name: tensor, ...}}

Shipped files live in ``sparse_enhance/weights/<task>_<variant>.pt``.
"""

import os
from pathlib import Path
import tempfile
from typing import Any, Optional, Sequence

from sparse_enhance.errors import WeightsError
from sparse_enhance.nets.blocks import EnhancementNet
from sparse_enhance.nets.registry import ARCHS, build_arch, TASK_ARCH
import torch


FORMAT = 'sparse_enhance-weights'
VERSION = 1

#: Folder of the weights shipped with the package.
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / 'weights'


def weights_path(task: str, variant: str, directory: 'Path | str | None' = None) -> Path:
    """Return where the weights of one task and method live: ``<dir>/<task>_<variant>.pt``.

    Args:
        task: 'sr', 'deblur' or 'denoise'.
        variant: 'single', 'vefusion', 'dis', 'ours_s' or 'ours_m'.
        directory: Folder (default: the package's shipped weights folder).

    Returns:
        The file path (it may not exist).
    """
    return Path(directory or WEIGHTS_DIR) / f'{task}_{variant}.pt'


def _plain(value: Any) -> Any:
    """Convert metadata to the plain types torch.load(weights_only=True) accepts."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, 'item'):
        return value.item()
    raise TypeError(f'metadata value of type {type(value).__name__} cannot be stored')


def save_weights(path: 'Path | str', net: EnhancementNet, *, task: str, variant: str,
                 block_size: int, num_sweeps: int, training_data: Sequence[str],
                 val_psnr: Optional[float], config: Optional[dict[str, Any]] = None,
                 extra: Optional[dict[str, Any]] = None) -> Path:
    """Write a network's weights and metadata atomically (temporary file + os.replace).

    Args:
        path: Output file (its folder is created).
        net: A network built by nets.build_net / build_arch (it carries arch and arch_kwargs).
        task: 'sr', 'deblur' or 'denoise'.
        variant: The method ('single', 'vefusion', 'dis', 'ours_s', 'ours_m').
        block_size: Block size b of the blocked warp the net was trained with.
        num_sweeps: LiDAR sweeps of the depth front-end it was trained with.
        training_data: Descriptions of the training data (drive folders, synth seeds).
        val_psnr: Validation PSNR in dB at the end of training (None if not measured).
        config: The training configuration, as a plain dict.
        extra: Further plain metadata (epochs, steps, ...).

    Returns:
        The written path.

    Raises:
        WeightsError: The net does not record its architecture, or the task does not match it.
    """
    arch = getattr(net, 'arch', None)
    arch_kwargs = getattr(net, 'arch_kwargs', None)
    if arch not in ARCHS or arch_kwargs is None:
        raise WeightsError('network was not built by build_net/build_arch (no arch recorded)')
    if TASK_ARCH.get(task) != arch:
        raise WeightsError(f'task {task!r} does not use architecture {arch}')
    metadata = {'task': task, 'variant': variant, 'block_size': int(block_size),
                'num_sweeps': int(num_sweeps), 'training_data': list(training_data),
                'val_psnr': None if val_psnr is None else float(val_psnr),
                'config': config or {}, **(extra or {})}
    payload = {
        'format': FORMAT, 'version': VERSION, 'arch': arch, 'arch_kwargs': _plain(arch_kwargs),
        'metadata': _plain(metadata),
        'state_dict': {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()},
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            torch.save(payload, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_weights(path: 'Path | str') -> dict[str, Any]:
    """Read and check the envelope of a weights file, without building a network.

    Args:
        path: The weights file.

    Returns:
        The payload dict (format, version, arch, arch_kwargs, metadata, state_dict).

    Raises:
        WeightsError: Missing or unreadable file, not a sparse_enhance weights file, or an
            unsupported version.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f'{path}: no such weights file')
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise WeightsError(f'{path}: cannot read weights ({type(exc).__name__}: {exc})') from exc
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise WeightsError(f'{path}: not a sparse_enhance weights file (format != {FORMAT!r})')
    if payload.get('version') != VERSION:
        raise WeightsError(f'{path}: unsupported weights version {payload.get("version")!r}')
    for key in ('arch', 'arch_kwargs', 'metadata', 'state_dict'):
        if key not in payload:
            raise WeightsError(f'{path}: weights file lacks {key!r}')
    return payload


def check_state_dict(net: EnhancementNet, state_dict: dict[str, torch.Tensor],
                     source: str = 'weights') -> None:
    """Check that a state dict has exactly the keys and shapes of a network.

    Args:
        net: The network.
        state_dict: The tensors to load.
        source: Name used in the error message (the file).

    Raises:
        WeightsError: A key is missing or unexpected, or a shape differs (names the first one).
    """
    own = net.state_dict()
    for key, tensor in own.items():
        if key not in state_dict:
            raise WeightsError(f'{source}: missing key {key!r} for {type(net).__name__}')
        if tuple(state_dict[key].shape) != tuple(tensor.shape):
            raise WeightsError(f'{source}: shape mismatch for {key!r}: file '
                               f'{tuple(state_dict[key].shape)}, network {tuple(tensor.shape)}')
    for key in state_dict:
        if key not in own:
            raise WeightsError(f'{source}: unexpected key {key!r} for {type(net).__name__}')


def load_weights(path: 'Path | str', expected_task: Optional[str] = None,
                 expected_variant: Optional[str] = None, *, net: Optional[EnhancementNet] = None,
                 device: 'str | torch.device' = 'cpu') -> tuple[EnhancementNet, dict[str, Any]]:
    """Load a weights file into a network (built from the file, or the one given) in eval mode.

    Args:
        path: The weights file.
        expected_task: If given, the file's task must be this one.
        expected_variant: If given, the file's variant must be this one.
        net: Load into this network instead of building one; its architecture and keyword
            arguments must equal the file's.
        device: Where to put the network.

    Returns:
        (network in eval mode, metadata dict).

    Raises:
        WeightsError: Unreadable or foreign file, task / variant / architecture mismatch, or a
            state_dict key or shape mismatch.
    """
    payload = read_weights(path)
    metadata = payload['metadata']
    arch, arch_kwargs = payload['arch'], payload['arch_kwargs']
    if expected_task is not None and metadata.get('task') != expected_task:
        raise WeightsError(f'{path}: weights are for task {metadata.get("task")!r}, '
                           f'expected {expected_task!r}')
    if expected_variant is not None and metadata.get('variant') != expected_variant:
        raise WeightsError(f'{path}: weights are for variant {metadata.get("variant")!r}, '
                           f'expected {expected_variant!r}')
    if net is None:
        try:
            net = build_arch(arch, arch_kwargs)
        except ValueError as exc:
            raise WeightsError(f'{path}: {exc}') from exc
    else:
        if getattr(net, 'arch', type(net).__name__) != arch:
            raise WeightsError(f'{path}: architecture mismatch: file {arch}, network '
                               f'{getattr(net, "arch", type(net).__name__)}')
        own_kwargs = getattr(net, 'arch_kwargs', None)
        if own_kwargs is not None and _plain(own_kwargs) != arch_kwargs:
            raise WeightsError(f'{path}: architecture arguments mismatch: file {arch_kwargs}, '
                               f'network {_plain(own_kwargs)}')
    check_state_dict(net, payload['state_dict'], str(path))
    net.load_state_dict(payload['state_dict'])
    return net.to(device).eval(), metadata
