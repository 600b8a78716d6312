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

The Enhancer runs every runtime through :func:`run_image`, from one frame's quantised inputs
(nets/inputs.py) to the uint8 image: eager and jit on the float tensors of ``input_tensors``,
OpenVINO on the quantised arrays (``OpenVINONet.run_quantized``: the uint8 -> float conversion
is preprocessing inside the compiled graph, and the output comes channels-innermost), which in
the node took the network stage of deblurring from 68 to 54 ms a frame (docs/results.md). The
images go in planar (channels first, split by OpenCV): OpenVINO's CPU plugin ran their layout
change in its reference transpose, several times slower.

No runtime keeps state between calls: the recurrent back-ends (SR, deblur) carry their hidden
state over the T temporal frames within one call (blocks.RecurrentBackend), so one trace or
compiled graph per shape reproduces the network exactly.
"""

import os
import threading
from typing import Any, Optional
import warnings

import cv2
import numpy as np
from sparse_enhance.config import RUNTIMES
from sparse_enhance.nets.blocks import graph_export
from sparse_enhance.nets.inputs import CONFIDENCE_SCALE, input_tensors, NetworkInputs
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


def _convert_openvino(net: torch.nn.Module, args: tuple[torch.Tensor, ...]) -> Any:
    """Convert ``net`` to an ``openvino.Model`` for inputs shaped like ``args``, inputs named."""
    _collect_before_fork()
    # convert_model sends usage telemetry unless opted out; a robot's node must not phone home.
    os.environ.setdefault('OPENVINO_TELEMETRY_OPTOUT', '1')
    import openvino
    with torch.no_grad(), warnings.catch_warnings(), graph_export():
        warnings.simplefilter('ignore', torch.jit.TracerWarning)
        warnings.simplefilter('ignore', DeprecationWarning)
        model = openvino.convert_model(net.eval(), example_input=args,
                                       input=[tuple(a.shape) for a in args])
    for port, name in zip(model.inputs, INPUT_NAMES):
        port.get_tensor().set_names({name})
    return model


def _compile_model(model: Any, threads: Optional[int], precision: str) -> Any:
    import openvino
    threads = torch.get_num_threads() if threads is None else threads
    # TBB's auto partitioner splits each node's work dynamically (the default splits it
    # statically, so a node waits for a thread that another thread of the node's process, or
    # another process, holds off its core): the same outputs bit for bit, 5-10 % less time a
    # frame in calls 100 ms apart beside other work (docs/results.md, fourteenth session).
    config = {'INFERENCE_PRECISION_HINT': precision, 'PERFORMANCE_HINT': 'LATENCY',
              'NUM_STREAMS': 1, 'INFERENCE_NUM_THREADS': int(threads),
              'TBB_PARTITIONER': 'AUTO'}
    return openvino.Core().compile_model(model, 'CPU', config)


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
    return _compile_model(_convert_openvino(net, args), threads, precision)


#: The quantised inputs that are images (channels innermost; fed planar, :func:`quantized_arrays`).
_IMAGE_INPUTS = ('current', 'warped', 'unwarped')
#: Divisors of the quantised inputs (nets/inputs.py: images / 255, confidence / 255).
_QUANTIZED_SCALES = {'current': 255.0, 'warped': 255.0, 'unwarped': 255.0,
                     'confidence': float(CONFIDENCE_SCALE)}


def compile_openvino_quantized(net: torch.nn.Module, inputs: NetworkInputs,
                               threads: Optional[int] = None, precision: str = 'f32') -> Any:
    """Compile ``net`` for one frame's quantised inputs (:class:`NetworkInputs`) as they are.

    The float32 conversion that :func:`~sparse_enhance.nets.inputs.input_tensors` does in
    torch (uint8 -> float / 255) becomes OpenVINO preprocessing inside the compiled graph, and
    the output is channels-innermost: no full-resolution float copy of the inputs is made
    outside it. The images come planar (:func:`quantized_arrays`). The values the network
    sees are those of ``input_tensors`` (within float32 rounding of the division).

    Args:
        net: An EnhancementNet in eval mode on the CPU (not modified).
        inputs: A frame's inputs of the shapes to compile for.
        threads: Inference threads (default: torch's intra-op threads).
        precision: ``'f32'`` or ``'bf16'`` (see :func:`compile_openvino`).

    Returns:
        The ``openvino.CompiledModel``: inputs as :func:`quantized_arrays` gives them, one
        float32 output (1, H', W', 3).
    """
    _check_precision(precision)
    import openvino
    from openvino.preprocess import PrePostProcessor
    tensors = input_tensors(inputs)
    model = _convert_openvino(net, tuple(tensors[name] for name in INPUT_NAMES))
    ppp = PrePostProcessor(model)
    types = {'current': openvino.Type.u8, 'warped': openvino.Type.u8,
             'unwarped': openvino.Type.u8, 'mask': openvino.Type.u8,
             'confidence': openvino.Type.u8, 'depth': openvino.Type.f16}
    for port in model.inputs:
        name = port.get_any_name()
        stage = ppp.input(name)
        stage.tensor().set_element_type(types[name])
        steps = stage.preprocess().convert_element_type(openvino.Type.f32)
        if name in _QUANTIZED_SCALES:
            steps.scale(_QUANTIZED_SCALES[name])
    ppp.output(0).postprocess().convert_layout([0, 2, 3, 1])
    return _compile_model(ppp.build(), threads, precision)


def quantized_arrays(inputs: NetworkInputs,
                     buffers: Optional[dict[str, np.ndarray]] = None) -> dict[str, np.ndarray]:
    """Return one frame's inputs batched as :func:`compile_openvino_quantized` takes them.

    The images planar: (1, 3, h, w) / (1, T, 3, h, w) uint8, their channels split by
    ``cv2.split`` (a fraction of the time numpy's or OpenVINO's transpose takes) into
    ``buffers`` where given (arrays of those shapes, reused), else into new arrays; the rest
    views, no copies: (1, T, 1, h, w) uint8 mask (0 / 1) and confidence (x 255), (1, 1, h, w)
    float16 depth.
    """
    def batch(array: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(array)[None]

    arrays = {'mask': batch(inputs.mask).view(np.uint8)[:, :, None],
              'confidence': batch(inputs.confidence)[:, :, None],
              'depth': batch(inputs.depth)[:, None]}
    for name in _IMAGE_INPUTS:
        images = (inputs.network_current if name == 'current'    # (h, w, 3) or (T, h, w, 3)
                  else getattr(inputs, name))
        images = np.ascontiguousarray(images)
        shape = (1,) + images.shape[:-3] + (3,) + images.shape[-3:-1]
        out = buffers.get(name) if buffers is not None else None
        if out is None or out.shape != shape:
            out = np.empty(shape, np.uint8)
        planes = out.reshape(-1, 3, *shape[-2:])
        for k, image in enumerate(images.reshape(-1, *images.shape[-3:])):
            cv2.split(image, list(planes[k]))
        arrays[name] = out
    return arrays


def uint8_image(image: np.ndarray) -> np.ndarray:
    """Return an (H, W, 3) float image in [0, 1] as uint8.

    ``clip(x, 0, 1) x 255 + 0.5`` truncated, in float32: the values of the torch expression
    the eager path uses.
    """
    out = np.clip(image, np.float32(0.0), np.float32(1.0), dtype=np.float32)
    out *= np.float32(255.0)
    out += np.float32(0.5)
    return out.astype(np.uint8)


def run_image(run: Any, inputs: NetworkInputs, device: Any = 'cpu') -> np.ndarray:
    """Run a network, or a runtime's wrapper of it, on one frame's quantised inputs.

    An :class:`OpenVINONet` takes the quantised arrays as they are
    (:meth:`OpenVINONet.run_quantized`); any other callable gets the float32 tensors of
    :func:`~sparse_enhance.nets.inputs.input_tensors` on ``device``.

    Returns:
        The enhanced (H', W', 3) uint8 frame.
    """
    if isinstance(run, OpenVINONet):
        return run.run_quantized(inputs)
    with torch.inference_mode():
        kwargs = input_tensors(inputs, device)
        out = run(kwargs.pop('current'), **kwargs)
        return uint8_image(out[0].permute(1, 2, 0).cpu().numpy())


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
        return self._run(self._cached(self._traces, key, lambda: self._compile(args)), args)

    def _cached(self, cache: dict, key: tuple, make: Any) -> Any:
        """Return ``cache[key]``, made by ``make()`` on first use.

        Beyond ``max_shapes`` entries the oldest is dropped.
        """
        compiled = cache.get(key)
        if compiled is None:
            if len(cache) >= self.max_shapes:
                del cache[next(iter(cache))]
            compiled = cache[key] = make()
        return compiled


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
        self._quantized: dict[tuple, Any] = {}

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

    def run_quantized(self, inputs: NetworkInputs) -> np.ndarray:
        """Enhance one frame from its quantised inputs; returns the (H', W', 3) uint8 frame.

        Through a model compiled per shape by :func:`compile_openvino_quantized` (the float
        conversion inside the graph): the image :func:`run_image` gives through the float
        tensors, within float32 rounding, at less CPU time.
        """
        def make() -> tuple:
            model = compile_openvino_quantized(self.net, inputs, self.threads, self.precision)
            # The planar images of this shape's first frame: the buffers of every later one.
            planar = quantized_arrays(inputs)
            return (model.create_infer_request(),
                    [port.get_any_name() for port in model.inputs],
                    {name: planar[name] for name in _IMAGE_INPUTS})

        shapes = tuple(np.shape(getattr(inputs, name)) for name in INPUT_NAMES)
        request, names, buffers = self._cached(self._quantized, shapes, make)
        with self._lock:
            # The planar images go into this shape's buffers (one frame at a time).
            arrays = quantized_arrays(inputs, buffers)
            request.infer({name: arrays[name] for name in names}, share_inputs=True)
            return uint8_image(request.get_output_tensor(0).data[0])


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
           'TracedNet', 'compile_openvino', 'compile_openvino_quantized', 'quantized_arrays',
           'run_image', 'trace', 'uint8_image', 'wrap']
