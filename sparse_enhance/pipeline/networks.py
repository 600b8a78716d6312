"""The Enhancer's networks: the task network, its single-frame fallback, the device.

Weights come from a named file, the shipped ``weights/<task>_ours_m.pt`` (and
``<task>_single.pt`` for the fallback) or, when none ship, an untrained network (its bicubic /
identity baseline).
"""

import logging
from pathlib import Path
from typing import Any

from sparse_enhance.errors import WeightsError
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig

_LOG = logging.getLogger(__name__)


def shipped_weights(task: str, mode: 'str | None' = None) -> Path:
    """Return the shipped weights of a task for a mode.

    ``weights/<task>_ours_m_t<slots>.pt`` where it ships for the mode's number of temporal
    frames (config.MODE_OFFSETS; denoise: ``denoise_ours_m_t4.pt``, 4 frames, for centered5),
    else ``weights/<task>_ours_m.pt``, the 2-frame weights of the default mode (centered).

    Args:
        task: One of TASKS.
        mode: The run's mode (None: the default mode's file).
    """
    from sparse_enhance.config import MODE_OFFSETS
    from sparse_enhance.nets.weights import weights_path
    path = weights_path(task, 'ours_m')
    if mode is None:
        return path
    other = path.with_name(f'{path.stem}_t{len(MODE_OFFSETS[mode])}{path.suffix}')
    return other if other.is_file() else path


def load_network(config: EnhancerConfig) -> tuple[Any, dict[str, Any]]:
    """Load the network of a config: its weights file, the shipped one, or an untrained net.

    Args:
        config: Enhancer config (task, weights).

    Returns:
        (net, metadata): a torch module in eval mode and the weights metadata
        (``{'untrained': True}`` when no weights were found).

    Raises:
        WeightsError: A named weights file is missing, corrupt, or for another task.
    """
    from sparse_enhance import nets
    path = Path(config.weights) if config.weights else shipped_weights(config.task, config.mode)
    if not path.is_file():
        if config.weights:
            raise WeightsError(f'weights file {path} not found')
        _LOG.warning('no shipped %s weights at %s: running the untrained network (its '
                     'bicubic / identity baseline)', config.task, path)
        from sparse_enhance.config import MODE_OFFSETS
        net = nets.build_net(config.task, num_temporal=len(MODE_OFFSETS[config.mode]))
        return net.eval(), {'untrained': True, 'task': config.task}
    from sparse_enhance.nets.weights import load_weights
    net, metadata = load_weights(path, expected_task=config.task)
    return net.eval(), {**metadata, 'file': path.name}


def load_fallback_network(config: EnhancerConfig) -> tuple[Any, dict[str, Any]]:
    """Load the single-frame network that enhances the frames without temporal data.

    The rule: ``fallback_weights`` when given; else, with the shipped task weights (``weights``
    empty), the shipped ``weights/<task>_single.pt``; else none, since a user ``weights``
    file may have been trained on another camera or degradation than the shipped
    single-frame network (its own network then runs the fallback frames, frame t in every
    temporal slot).

    Args:
        config: Enhancer config (task, weights, fallback_weights).

    Returns:
        (net, metadata): a torch module in eval mode and the weights metadata (with ``file``,
        the file name), or (None, {}) when there is none (a warning names a missing shipped
        file).

    Raises:
        WeightsError: A named fallback_weights file is missing, corrupt, or for another task.
    """
    from sparse_enhance.nets.weights import load_weights, weights_path
    variant = None  # a named file may hold any variant (the old rule: the task's own weights)
    if config.fallback_weights:
        path = Path(config.fallback_weights)
        if not path.is_file():
            raise WeightsError(f'fallback weights file {path} not found')
    elif config.weights:
        return None, {}
    else:
        path, variant = weights_path(config.task, 'single'), 'single'
        if not path.is_file():
            _LOG.warning('no shipped single-frame %s weights at %s: frames without temporal '
                         'data run the task network', config.task, path)
            return None, {}
    net, metadata = load_weights(path, expected_task=config.task, expected_variant=variant)
    return net.eval(), {**metadata, 'file': path.name}


def network_name(net: Any, metadata: dict[str, Any]) -> str:
    """Name a network for the results: its weights file, 'untrained <task>' or its class."""
    if metadata.get('untrained'):
        return f'untrained {metadata.get("task", "")}'.strip()
    return metadata.get('file') or type(net).__name__


def temporal_slots(net: Any) -> int:
    """Return how many temporal frames a network takes (its ``num_temporal``; default 2)."""
    return int(getattr(net, 'num_temporal', 2))


def select_device(requested: str) -> str:
    """Return the torch device to use: 'cuda' only when available (else 'cpu', warned)."""
    if requested == 'cuda':
        import torch
        if torch.cuda.is_available():
            return 'cuda'
        _LOG.warning('device cuda requested but CUDA is not available: using cpu')
    return 'cpu'
