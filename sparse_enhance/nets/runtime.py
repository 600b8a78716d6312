"""CPU inference runtimes of the enhancement networks: eager PyTorch, torch.jit or OpenVINO.

torch stays the source of truth: a jit trace or an OpenVINO model is made from the loaded
network itself, per input shape, on first use (the node's warm-up), and kept in memory.
``sparse-enhance bench nets`` times the runtimes side by side; the ROS node picks one with its
``runtime`` parameter. OpenVINO (``openvino``) converts the module with its PyTorch front-end
(a TorchScript trace, no ONNX file) into a static-shape graph that its CPU plugin compiles with
fused convolutions and in-place concatenations, in float32 (``INFERENCE_PRECISION_HINT``: on
CPUs with AMX or AVX512-BF16 its default would be bfloat16, which changes the output).
``openvino_bf16`` asks for that bfloat16 arithmetic on purpose: outputs within a few 8-bit
levels of float32's (PSNR on held-out real frames within 0.003 dB, docs/results.md) for about
0.6x the CPU time on such a CPU; elsewhere it runs float32.

No runtime keeps state between calls: the recurrent back-ends (SR, deblur) carry their hidden
state over the T temporal frames within one call (blocks.RecurrentBackend), so one trace or
compiled graph per shape reproduces the network exactly.
"""

import os
import threading
from typing import Any, Optional
import warnings

import numpy as np
from sparse_enhance.config import RUNTIMES
from sparse_enhance.nets.blocks import graph_export
import torch

#: Inference precisions of the OpenVINO runtimes.
OPENVINO_PRECISIONS = ('f32', 'bf16')
#: The OpenVINO runtimes (of config.RUNTIMES) and their inference precisions.
OPENVINO_RUNTIMES = {'openvino': 'f32', 'openvino_bf16': 'bf16'}
#: The networks' inputs in their positional order (see sparse_enhance.nets).
INPUT_NAMES = ('current', 'warped', 'unwarped', 'mask', 'confidence', 'depth')


def trace(net: torch.nn.Module, args: tuple[torch.Tensor, ...]) -> torch.nn.Module:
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


_FORK_HOOK = []


def _collect_before_fork() -> None:
    """Run once per process with OpenVINO: free unreachable models before any fork.

    A forked child (flake8's checker pool, multiprocessing workers) that garbage-collects an
    OpenVINO CompiledModel it inherited waits forever on the parent's executor threads, which
    the child does not have (seen: the test suite hung in flake8's pool). Collecting in the
    parent first leaves the child no such garbage.
    """
    if not _FORK_HOOK:
        import gc
        os.register_at_fork(before=gc.collect)
        _FORK_HOOK.append(True)


def _check_precision(precision: str) -> None:
    if precision not in OPENVINO_PRECISIONS:
        raise ValueError(f'precision must be one of {OPENVINO_PRECISIONS}, got {precision!r}')


def compile_openvino(net: torch.nn.Module, args: tuple[torch.Tensor, ...],
                     threads: Optional[int] = None, precision: str = 'f32') -> Any:
    """Convert ``net`` to OpenVINO for inputs shaped like ``args`` and compile it for the CPU.

    Args:
        net: An EnhancementNet in eval mode on the CPU (not modified).
        args: One float32 CPU tensor per name of ``INPUT_NAMES``, in that order.
        threads: Inference threads (default: torch's intra-op threads, the machine's cores).
        precision: OpenVINO's inference precision: ``'f32'`` (outputs equal eager's within
            float32 rounding) or ``'bf16'`` (bfloat16 arithmetic where the CPU has it, AVX-512
            BF16 or AMX, float32 elsewhere; float32 inputs and output).

    Returns:
        The ``openvino.CompiledModel``: inputs named as ``INPUT_NAMES``, static shapes (those
        of ``args``), float32 in and out, one output (B, 3, H, W).

    Raises:
        ValueError: Unknown precision.
    """
    _check_precision(precision)
    _collect_before_fork()
    # convert_model sends usage telemetry unless opted out; a robot's node must not phone home.
    os.environ.setdefault('OPENVINO_TELEMETRY_OPTOUT', '1')
    import openvino
    threads = torch.get_num_threads() if threads is None else threads
    with torch.no_grad(), warnings.catch_warnings(), graph_export():
        warnings.simplefilter('ignore', torch.jit.TracerWarning)
        warnings.simplefilter('ignore', DeprecationWarning)
        model = openvino.convert_model(net.eval(), example_input=args,
                                       input=[tuple(a.shape) for a in args])
    for port, name in zip(model.inputs, INPUT_NAMES):
        port.get_tensor().set_names({name})
    config = {'INFERENCE_PRECISION_HINT': precision, 'PERFORMANCE_HINT': 'LATENCY',
              'NUM_STREAMS': 1, 'INFERENCE_NUM_THREADS': int(threads)}
    return openvino.Core().compile_model(model, 'CPU', config)


class _PerShapeNet:
    """Call a network through one compiled form per input shape, made on first use.

    Args:
        net: An EnhancementNet in eval mode.
        max_shapes: Compiled forms kept (the oldest is dropped beyond it).
    """

    def __init__(self, net: torch.nn.Module, max_shapes: int = 4) -> None:
        self.net = net
        self.max_shapes = max_shapes
        self._traces: dict[tuple, Any] = {}

    def __getattr__(self, name: str) -> Any:
        # inputs, num_temporal, upscale, ...: the wrapped network's attributes (only names
        # this object lacks reach here; before __init__ has set ``net`` there are none).
        net = self.__dict__.get('net')
        if net is None:
            raise AttributeError(name)
        return getattr(net, name)

    def _compile(self, args: tuple[torch.Tensor, ...]) -> Any:
        raise NotImplementedError

    def _run(self, compiled: Any, args: tuple[torch.Tensor, ...]) -> torch.Tensor:
        raise NotImplementedError

    def __call__(self, current: torch.Tensor, **inputs: torch.Tensor) -> torch.Tensor:
        """Run the network on keyword inputs named as in ``INPUT_NAMES``."""
        args = (current,) + tuple(inputs[name] for name in INPUT_NAMES[1:])
        key = tuple(tuple(a.shape) for a in args) + (str(current.device),)
        compiled = self._traces.get(key)
        if compiled is None:
            if len(self._traces) >= self.max_shapes:
                del self._traces[next(iter(self._traces))]
            compiled = self._traces[key] = self._compile(args)
        return self._run(compiled, args)


class TracedNet(_PerShapeNet):
    """Call a network through one frozen torch.jit trace per input shape, traced on first use.

    Args:
        net: An EnhancementNet in eval mode.
        max_shapes: Traces kept (the oldest is dropped beyond it).
    """

    def _compile(self, args: tuple[torch.Tensor, ...]) -> Any:
        return trace(self.net, args)

    def _run(self, compiled: Any, args: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return compiled(*args)


class OpenVINONet(_PerShapeNet):
    """Call a network through OpenVINO's CPU plugin, one compiled model per input shape.

    Inputs are float32 CPU tensors (B, ...) as the torch network takes them; the output is a
    new float32 CPU tensor, the network's output (at precision 'f32' equal to eager's within
    float32 rounding, see test_runtime.py). Calls are serialised (one infer request per shape).

    Args:
        net: An EnhancementNet in eval mode on the CPU.
        max_shapes: Compiled models kept (the oldest is dropped beyond it).
        threads: Inference threads (default: torch's intra-op threads at compile time).
        precision: ``'f32'`` or ``'bf16'`` (see :func:`compile_openvino`).
    """

    def __init__(self, net: torch.nn.Module, max_shapes: int = 4,
                 threads: Optional[int] = None, precision: str = 'f32') -> None:
        super().__init__(net, max_shapes)
        _check_precision(precision)
        self.threads = threads
        self.precision = precision
        self._lock = threading.Lock()

    def _compile(self, args: tuple[torch.Tensor, ...]) -> Any:
        compiled = compile_openvino(self.net, args, self.threads, self.precision)
        return compiled, compiled.create_infer_request()

    def _run(self, compiled: Any, args: tuple[torch.Tensor, ...]) -> torch.Tensor:
        _, request = compiled
        arrays = [np.ascontiguousarray(a.detach().numpy(), dtype=np.float32) for a in args]
        with self._lock:
            request.infer(arrays, share_inputs=True)
            out = np.array(request.get_output_tensor(0).data, copy=True)
        return torch.from_numpy(out)


def wrap(net: torch.nn.Module, runtime: str) -> Any:
    """Return ``net`` called through one runtime.

    Args:
        net: An EnhancementNet in eval mode.
        runtime: One of ``RUNTIMES``.

    Returns:
        ``net`` itself ('eager'), a TracedNet ('jit') or an OpenVINONet ('openvino' float32,
        'openvino_bf16' bfloat16 arithmetic where the CPU has it); each is called as the
        network is, with the inputs of ``INPUT_NAMES`` as keywords.

    Raises:
        ValueError: Unknown runtime.
    """
    if runtime == 'eager':
        return net
    if runtime == 'jit':
        return TracedNet(net)
    if runtime in OPENVINO_RUNTIMES:
        return OpenVINONet(net, precision=OPENVINO_RUNTIMES[runtime])
    raise ValueError(f'runtime must be one of {RUNTIMES}, got {runtime!r}')


__all__ = ['INPUT_NAMES', 'OPENVINO_PRECISIONS', 'OPENVINO_RUNTIMES', 'OpenVINONet', 'RUNTIMES',
           'TracedNet', 'compile_openvino', 'trace', 'wrap']
