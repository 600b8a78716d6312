"""CPU inference runtimes of the enhancement networks: eager PyTorch or a frozen torch.jit trace.

torch stays the source of truth: a trace is made from the loaded network itself, per input
shape, on first use. ``sparse-enhance bench nets`` times both (jit is the faster runtime for
most networks here); the ROS node picks one with its ``runtime`` parameter.
"""

from typing import Any, Dict, Tuple
import warnings

import torch

RUNTIMES = ('eager', 'jit')
#: The networks' inputs in their positional order (see sparse_enhance.nets).
INPUT_NAMES = ('current', 'warped', 'unwarped', 'mask', 'confidence', 'depth')


def trace(net: torch.nn.Module, args: Tuple[torch.Tensor, ...]) -> torch.nn.Module:
    """Return a frozen torch.jit trace of ``net`` for inputs shaped like ``args``.

    Args:
        net: An EnhancementNet in eval mode (not modified).
        args: One tensor per name of ``INPUT_NAMES``, in that order.

    Returns:
        The traced module; it is valid for these shapes only (shape checks become constants).
    """
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter('ignore', torch.jit.TracerWarning)
        warnings.simplefilter('ignore', DeprecationWarning)
        return torch.jit.freeze(torch.jit.trace(net.eval(), args, check_trace=False))


class TracedNet:
    """Call a network through one frozen trace per input shape, traced on first use.

    Args:
        net: An EnhancementNet in eval mode.
        max_shapes: Traces kept (the oldest is dropped beyond it).
    """

    def __init__(self, net: torch.nn.Module, max_shapes: int = 4) -> None:
        self.net = net
        self.max_shapes = max_shapes
        self._traces: Dict[Tuple, Any] = {}

    def __getattr__(self, name: str) -> Any:
        # inputs, num_temporal, upscale, ...: the wrapped network's attributes (only names
        # this object lacks reach here; before __init__ has set ``net`` there are none).
        net = self.__dict__.get('net')
        if net is None:
            raise AttributeError(name)
        return getattr(net, name)

    def __call__(self, current: torch.Tensor, **inputs: torch.Tensor) -> torch.Tensor:
        """Run the network on keyword inputs named as in ``INPUT_NAMES``."""
        args = (current,) + tuple(inputs[name] for name in INPUT_NAMES[1:])
        key = tuple(tuple(a.shape) for a in args) + (str(current.device),)
        traced = self._traces.get(key)
        if traced is None:
            if len(self._traces) >= self.max_shapes:
                del self._traces[next(iter(self._traces))]
            traced = self._traces[key] = trace(self.net, args)
        return traced(*args)


__all__ = ['INPUT_NAMES', 'RUNTIMES', 'TracedNet', 'trace']
