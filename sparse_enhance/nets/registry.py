"""The explicit registry of task networks: task -> class, built from a name and keyword args."""

from typing import Any

from sparse_enhance.config import TASKS
from sparse_enhance.nets.blocks import EnhancementNet
from sparse_enhance.nets.deblur import DeblurNet
from sparse_enhance.nets.denoise import DenoiseNet
from sparse_enhance.nets.input_modes import VARIANTS
from sparse_enhance.nets.sr import SRNet
import torch

#: Architecture name (stored in weights files) -> class.
ARCHS: dict[str, type[EnhancementNet]] = {
    'SRNet': SRNet,
    'DeblurNet': DeblurNet,
    'DenoiseNet': DenoiseNet,
}

#: Task -> architecture name.
TASK_ARCH: dict[str, str] = dict(zip(TASKS, ('SRNet', 'DeblurNet', 'DenoiseNet')))

#: LiDAR sweeps merged by the depth front-end per variant (0: the variant uses no LiDAR flow).
DEFAULT_NUM_SWEEPS: dict[str, int] = {'single': 0, 'vefusion': 5, 'dis': 0, 'ours_s': 1,
                                      'ours_m': 5}


def build_arch(arch: str, arch_kwargs: dict[str, Any]) -> EnhancementNet:
    """Build a network from its architecture name and keyword arguments (as weights store them).

    Args:
        arch: A key of ARCHS.
        arch_kwargs: Constructor keyword arguments of that class.

    Returns:
        The freshly initialised network in channels_last memory format (faster on a CPU,
        for inference and training, and the layout cuDNN prefers); ``net.arch`` and
        ``net.arch_kwargs`` record how it was built.

    Raises:
        ValueError: Unknown architecture or invalid keyword arguments.
    """
    if arch not in ARCHS:
        raise ValueError(f'unknown architecture {arch!r}; known: {sorted(ARCHS)}')
    try:
        net = ARCHS[arch](**arch_kwargs)
    except TypeError as exc:
        raise ValueError(f'bad arguments for {arch}: {exc}') from exc
    net = net.to(memory_format=torch.channels_last)
    net.arch = arch
    net.arch_kwargs = dict(arch_kwargs)
    return net


def build_net(task: str, variant: str = 'ours_m', **arch_kwargs: Any) -> EnhancementNet:
    """Build the network of one task and method.

    Args:
        task: 'sr', 'deblur' or 'denoise'.
        variant: A key of VARIANTS ('single', 'vefusion', 'dis', 'ours_s', 'ours_m'); it sets
            the input mode.
        **arch_kwargs: Further constructor arguments (features, num_temporal, ...).

    Returns:
        The freshly initialised network (zero residual: it returns its baseline).

    Raises:
        ValueError: Unknown task or variant, or invalid keyword arguments.
    """
    if task not in TASK_ARCH:
        raise ValueError(f'unknown task {task!r}; known: {list(TASKS)}')
    if variant not in VARIANTS:
        raise ValueError(f'unknown variant {variant!r}; known: {list(VARIANTS)}')
    return build_arch(TASK_ARCH[task], {'inputs': VARIANTS[variant], **arch_kwargs})


def count_parameters(net: EnhancementNet) -> int:
    """Return the number of trainable parameters of a network."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)
