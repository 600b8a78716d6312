"""``bench nets``: time every enhancement network on a KITTI-sized frame on this CPU.

Meant as the 'nets' target of ``sparse-enhance bench`` (``run_nets_bench(args)`` after
``add_nets_arguments(parser)``); also runs alone as ``python -m sparse_enhance.tools.bench_nets``.
For each task and method it prints the parameter count, the weights size and, for each CPU
runtime (eager NCHW, channels_last, torch.jit.trace + freeze on channels_last, OpenVINO), the
median, p90 and minimum latency per frame (the minimum is the least disturbed by other
processes on a shared machine), the median process CPU time per frame (all threads: about
threads x the latency on idle cores) and both medians as a ratio to the reference runtime
(jit when timed). The runtimes take turns run by run, so that the load of other processes on a
shared machine falls on each alike. torch stays the source of truth: jit and OpenVINO are made
from the torch network for this frame size (their one-off set-up time is printed too).

Back to back on idle cores is not how the node calls a network: once a frame period, beside
its front-end, its odometry and other processes. ``--gap-ms`` sleeps between the calls and
``--load`` keeps one core that busy from a child process of its own while the networks run,
so that the time the node sees can be approached here (docs/results.md, fourteenth session).
"""

import argparse
import contextlib
import json
import sys
from typing import Any, Callable, Iterator, Sequence

from sparse_enhance.config import RUNTIMES as CONFIG_RUNTIMES, TASKS

HELP = 'Time the enhancement networks on a KITTI-sized frame (median, p90 per runtime).'

#: Output size of a KITTI colour frame (H, W); SR works on the 4x-downscaled crop.
KITTI_HW = (375, 1242)
SR_LR_HW = (93, 310)

#: Methods timed: DIS-flow and Ours-S share Ours-M's architecture (only weights differ).
BENCH_VARIANTS = ('single', 'vefusion', 'ours_m')
#: The node's runtimes (config.RUNTIMES) and plain channels_last torch, for comparison.
RUNTIMES = ('eager', 'channels_last') + CONFIG_RUNTIMES[1:]


def add_nets_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of the nets benchmark to a parser."""
    parser.add_argument('--tasks', nargs='+', default=list(TASKS),
                        choices=TASKS, help='tasks to time')
    parser.add_argument('--variants', nargs='+', default=list(BENCH_VARIANTS),
                        choices=['single', 'vefusion', 'dis', 'ours_s', 'ours_m'],
                        help='methods to time (dis / ours_s have the ours_m architecture)')
    parser.add_argument('--runtimes', nargs='+', default=list(RUNTIMES), choices=RUNTIMES,
                        help='CPU runtimes to compare')
    parser.add_argument('--runs', type=int, default=20, help='timed runs per net (default 20)')
    parser.add_argument('--warmup', type=int, default=3, help='untimed runs first (default 3)')
    parser.add_argument('--threads', type=int, default=2,
                        help='torch intra-op threads (default 2, this machine)')
    parser.add_argument('--budget-ms', type=float, default=40.0,
                        help='budget of the network per frame in ms (default 40, issue 11)')
    parser.add_argument('--json', type=str, default=None, help='also write the results here')
    parser.add_argument('--gap-ms', type=float, default=0.0,
                        help='sleep this long between calls, as a node calls once a frame '
                        '(default 0: back to back)')
    parser.add_argument('--load', type=float, default=0.0,
                        help='keep one core this busy (0..1) from a child process while timing '
                        '(default 0)')
    parser.add_argument('--weights-dir', default=None,
                        help='time the architecture of <task>_<variant>.pt here (default: the '
                        'shipped weights; the default architecture where none exists)')


def _inputs(task: str, batch: int = 1, num_temporal: int = 2
            ) -> 'tuple[dict[str, object], list[object]]':
    """Random network inputs of a KITTI frame, assembled as the Enhancer assembles them.

    Returns the quantised inputs (``nets.inputs.NetworkInputs``, uint8 frames and a quantised
    confidence: what the OpenVINO runtimes take as they are) and their tensors through
    ``nets.inputs.input_tensors``, with the node's dtypes and memory layout (image channels
    innermost, as the frames come), which is what the first convolutions' speed depends on.
    """
    import numpy as np

    from sparse_enhance.nets.inputs import frame_prior, input_tensors, quantize_inputs
    height, width = SR_LR_HW if task == 'sr' else KITTI_HW
    rng = np.random.default_rng(0)

    def frames(*shape: int) -> np.ndarray:
        return rng.integers(0, 256, size=(*shape, height, width, 3), dtype=np.uint8)

    def item() -> Any:
        current = frames(1)[0]
        return quantize_inputs(current, frames(num_temporal), frames(num_temporal),
                               rng.random((num_temporal, height, width)) > 0.3,
                               rng.random((num_temporal, height, width)),
                               rng.random((height, width)).astype(np.float32) * 80.0,
                               prior=frame_prior(task, current))

    items = [item() for _ in range(batch)]
    return input_tensors(items), items


def prepare(net: 'object', inputs: dict[str, 'object'], runtime: str,
            threads: int, quantized: 'object') -> 'Callable[[], object]':
    """Make a network callable under one runtime for one frame size.

    The torch runtimes run the network on the float tensors; the OpenVINO runtimes, as the
    Enhancer runs them, from the quantised inputs to the uint8 image
    (``OpenVINONet.run_quantized``: the float conversion is inside the compiled graph).

    Args:
        net: An EnhancementNet in eval mode (copied, not modified).
        inputs: Keyword inputs of the network (see sparse_enhance.nets).
        runtime: 'eager' (NCHW), 'channels_last' (what build_net gives), 'jit'
            (torch.jit.trace + freeze on channels_last), 'openvino' (OpenVINO CPU, float32) or
            'openvino_bf16' (its bfloat16 arithmetic).
        threads: Inference threads of OpenVINO (torch's are set globally).
        quantized: The ``NetworkInputs`` of one frame that ``inputs`` were made from.

    Returns:
        A function of no arguments that runs the network once on ``inputs``.
    """
    import copy

    import torch

    from sparse_enhance.nets.runtime import INPUT_NAMES, OPENVINO_RUNTIMES, OpenVINONet, trace
    model = copy.deepcopy(net).eval()
    args = tuple(inputs[n] for n in INPUT_NAMES)
    # build_net gives channels_last; 'eager' measures the plain NCHW layout for comparison.
    layout = torch.contiguous_format if runtime == 'eager' else torch.channels_last
    model = model.to(memory_format=layout)
    if runtime == 'jit':
        model = trace(model, args)    # for this one frame size
    elif runtime in OPENVINO_RUNTIMES:
        wrapped = OpenVINONet(model, threads=threads, precision=OPENVINO_RUNTIMES[runtime])
        wrapped.run_quantized(quantized)    # converts and compiles for this frame size
        return lambda: wrapped.run_quantized(quantized)
    return lambda: model(*args)


def time_runtimes(runs: 'dict[str, Callable[[], object]]', count: int,
                  warmup: int, gap_s: float = 0.0) -> dict[str, dict[str, list[float]]]:
    """Time several runtimes of one network, taking turns run by run.

    Args:
        runs: Runtime name -> function that runs the network once (see prepare).
        count: Timed runs of each.
        warmup: Untimed runs of each before.
        gap_s: Sleep after each run (untimed), s.

    Returns:
        Runtime name -> {'wall': latencies in ms, 'cpu': process CPU times in ms (all
        threads; unlike wall time they hardly grow when other processes share the cores)}.
    """
    import time

    import torch
    times: dict[str, dict[str, list[float]]] = {k: {'wall': [], 'cpu': []} for k in runs}
    with torch.inference_mode():
        for i in range(warmup + count):
            for name, run in runs.items():
                start, cpu_start = time.perf_counter(), time.process_time()
                run()
                if i >= warmup:
                    times[name]['wall'].append((time.perf_counter() - start) * 1e3)
                    times[name]['cpu'].append((time.process_time() - cpu_start) * 1e3)
                if gap_s > 0:
                    time.sleep(gap_s)
    return times


def _busy(stop: Any, duty: float, period_s: float = 0.1) -> None:
    """Spin ``duty`` of every period until ``stop`` is set (a child process's target)."""
    import time
    while not stop.is_set():
        start = time.perf_counter()
        while time.perf_counter() - start < duty * period_s:
            pass
        stop.wait((1.0 - duty) * period_s)


@contextlib.contextmanager
def background_load(duty: float) -> Iterator[Any]:
    """Keep one core ``duty`` busy (0..1) from a child process within the context.

    Yields the process (None for a duty of 0); it is stopped and joined on exit.

    Raises:
        ValueError: A duty outside [0, 1].
    """
    if not 0.0 <= duty <= 1.0:
        raise ValueError(f'load must be in [0, 1], got {duty}')
    if duty == 0.0:
        yield None
        return
    import multiprocessing
    ctx = multiprocessing.get_context('spawn')   # no fork of OpenVINO's or OpenCV's threads
    stop = ctx.Event()
    proc = ctx.Process(target=_busy, args=(stop, duty), daemon=True)
    proc.start()
    try:
        yield proc
    finally:
        stop.set()
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.terminate()
            proc.join()


def _reference(runtimes: Sequence[str]) -> str:
    return 'jit' if 'jit' in runtimes else runtimes[0]


def run_nets_bench(args: argparse.Namespace) -> int:
    """Run the nets benchmark and print one table row per (task, method, runtime).

    Args:
        args: Parsed options of add_nets_arguments.

    Returns:
        0 (the benchmark reports, it does not judge; rows over budget are marked).
    """
    import time

    import numpy as np
    import torch

    from sparse_enhance.nets import build_net, count_parameters, load_weights, weights_path

    torch.set_num_threads(args.threads)
    runtimes = list(dict.fromkeys(args.runtimes))
    ref = _reference(runtimes)
    results = []
    gap_ms, load = float(getattr(args, 'gap_ms', 0.0)), float(getattr(args, 'load', 0.0))
    print(f'torch {torch.__version__}, {torch.get_num_threads()} threads, {args.runs} runs '
          f'after {args.warmup} warm-up, runtimes in turn; KITTI frame {KITTI_HW[1]}x'
          f'{KITTI_HW[0]} (SR: {SR_LR_HW[1]}x{SR_LR_HW[0]} -> {4 * SR_LR_HW[1]}x'
          f'{4 * SR_LR_HW[0]}); x{ref}: median wall / cpu as a ratio to those of {ref}'
          + (f'; {gap_ms:g} ms between calls' if gap_ms else '')
          + (f'; one core {100 * load:.0f} % busy beside them' if load else ''))
    print(f'{"task":8s} {"method":9s} {"params":>8s} {"MB":>5s} {"runtime":14s} '
          f'{"median ms":>9s} {"p90 ms":>7s} {"min ms":>7s} {"cpu ms":>7s} '
          f'{"x" + ref + " wall":>10s} {"cpu":>5s} {"setup s":>7s}')
    for task in args.tasks:
        by_slots: dict[int, Any] = {}
        for variant in args.variants:
            # The shipped architecture (its arch_kwargs, e.g. SR num_blocks) where weights exist.
            path = weights_path(task, variant, getattr(args, 'weights_dir', None))
            net = (load_weights(path, task, variant)[0] if path.is_file()
                   else build_net(task, variant)).eval()
            slots = int(getattr(net, 'num_temporal', 2))
            if slots not in by_slots:   # inputs for the network's temporal slots
                by_slots[slots] = _inputs(task, num_temporal=slots)
            inputs, quantized = by_slots[slots]
            params = count_parameters(net)
            size_mb = sum(t.numel() * t.element_size() for t in net.state_dict().values()) / 1e6
            runs, setup = {}, {}
            for runtime in runtimes:
                start = time.perf_counter()
                runs[runtime] = prepare(net, inputs, runtime, args.threads, quantized[0])
                setup[runtime] = time.perf_counter() - start
            with background_load(load):
                times = time_runtimes(runs, args.runs, args.warmup, gap_ms / 1e3)
            ref_wall = float(np.median(times[ref]['wall']))
            ref_cpu = float(np.median(times[ref]['cpu']))
            for runtime in runtimes:
                wall, cpu = np.array(times[runtime]['wall']), np.array(times[runtime]['cpu'])
                median, p90 = float(np.median(wall)), float(np.percentile(wall, 90))
                fastest, cpu_ms = float(wall.min()), float(np.median(cpu))
                flag = '' if median <= args.budget_ms else f'  > {args.budget_ms:g} ms budget'
                print(f'{task:8s} {variant:9s} {params:8d} {size_mb:5.2f} {runtime:14s} '
                      f'{median:9.1f} {p90:7.1f} {fastest:7.1f} {cpu_ms:7.1f} '
                      f'{median / ref_wall:10.2f} {cpu_ms / ref_cpu:5.2f} '
                      f'{setup[runtime]:7.2f}{flag}', flush=True)
                results.append({'task': task, 'variant': variant, 'params': params,
                                'size_mb': size_mb, 'runtime': runtime, 'median_ms': median,
                                'p90_ms': p90, 'min_ms': fastest, 'cpu_ms': cpu_ms,
                                'reference': ref, 'wall_ratio': median / ref_wall,
                                'cpu_ratio': cpu_ms / ref_cpu, 'setup_s': setup[runtime],
                                'runs': args.runs, 'threads': args.threads,
                                'gap_ms': gap_ms, 'load': load})
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(results, f, indent=2)
    return 0


def main(argv: 'Sequence[str] | None' = None) -> int:
    """Run the nets benchmark standalone (``python -m sparse_enhance.tools.bench_nets``)."""
    parser = argparse.ArgumentParser(prog='bench nets', description=HELP)
    add_nets_arguments(parser)
    return run_nets_bench(parser.parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
