"""``bench nets``: time every enhancement network on a KITTI-sized frame on this CPU.

Meant as the 'nets' target of ``sparse-enhance bench`` (``run_nets_bench(args)`` after
``add_nets_arguments(parser)``); also runs alone as ``python -m sparse_enhance.tools.bench_nets``.
For each task and method it prints the parameter count, the weights size and the median, p90
and minimum latency per frame (the minimum is the least disturbed by other processes on a
shared machine) and the median process CPU time per frame (all threads: about threads x the
latency on idle cores) of each CPU runtime: eager, channels_last, and torch.jit.trace + freeze
(on channels_last). torch stays the source of truth; the fastest runtime is reported.
"""

import argparse
import json
import sys
from typing import Dict, List, Sequence

HELP = 'Time the enhancement networks on a KITTI-sized frame (median, p90 per runtime).'

#: Output size of a KITTI colour frame (H, W); SR works on the 4x-downscaled crop.
KITTI_HW = (375, 1242)
SR_LR_HW = (93, 310)

#: Methods timed: DIS-flow and Ours-S share Ours-M's architecture (only weights differ).
BENCH_VARIANTS = ('single', 'vefusion', 'ours_m')
RUNTIMES = ('eager', 'channels_last', 'jit')


def add_nets_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of the nets benchmark to a parser."""
    parser.add_argument('--tasks', nargs='+', default=['sr', 'deblur', 'denoise'],
                        choices=['sr', 'deblur', 'denoise'], help='tasks to time')
    parser.add_argument('--variants', nargs='+', default=list(BENCH_VARIANTS),
                        choices=['single', 'vefusion', 'dis', 'ours_s', 'ours_m'],
                        help='methods to time (dis / ours_s have the ours_m architecture)')
    parser.add_argument('--runtimes', nargs='+', default=list(RUNTIMES), choices=RUNTIMES,
                        help='CPU runtimes to compare')
    parser.add_argument('--runs', type=int, default=20, help='timed runs per net (default 20)')
    parser.add_argument('--warmup', type=int, default=3, help='untimed runs first (default 3)')
    parser.add_argument('--threads', type=int, default=2,
                        help='torch intra-op threads (default 2, this machine)')
    parser.add_argument('--budget-ms', type=float, default=60.0,
                        help='real-time budget per frame in ms (default 60)')
    parser.add_argument('--json', type=str, default=None, help='also write the results here')
    parser.add_argument('--weights-dir', default=None,
                        help='time the architecture of <task>_<variant>.pt here (default: the '
                        'shipped weights; the default architecture where none exists)')


def _inputs(task: str, batch: int = 1, num_temporal: int = 2) -> Dict[str, 'object']:
    import torch
    height, width = SR_LR_HW if task == 'sr' else KITTI_HW
    gen = torch.Generator().manual_seed(0)

    def rand(*shape: int) -> 'torch.Tensor':
        return torch.rand(*shape, generator=gen)

    return {
        'current': rand(batch, 3, height, width),
        'warped': rand(batch, num_temporal, 3, height, width),
        'unwarped': rand(batch, num_temporal, 3, height, width),
        'mask': (rand(batch, num_temporal, 1, height, width) > 0.3).float(),
        'confidence': rand(batch, num_temporal, 1, height, width),
        'depth': rand(batch, 1, height, width),
    }


def time_net(net: 'object', inputs: Dict[str, 'object'], runtime: str, runs: int,
             warmup: int, cpu_times: 'List[float] | None' = None) -> List[float]:
    """Time one network under one runtime.

    Args:
        net: An EnhancementNet in eval mode.
        inputs: Keyword inputs of the network (see sparse_enhance.nets).
        runtime: 'eager' (NCHW), 'channels_last' (what build_net gives) or 'jit'
            (torch.jit.trace + freeze on channels_last).
        runs: Timed runs.
        warmup: Untimed runs before.
        cpu_times: If given, the process CPU time (all threads) of each run in ms is appended;
            unlike wall time it hardly grows when other processes share the cores.

    Returns:
        The ``runs`` latencies in milliseconds.
    """
    import copy
    import time

    import torch
    model = copy.deepcopy(net).eval()
    from sparse_enhance.nets.runtime import INPUT_NAMES
    args = tuple(inputs[n] for n in INPUT_NAMES)
    with torch.inference_mode():
        # build_net gives channels_last; 'eager' measures the plain NCHW layout for comparison.
        layout = torch.contiguous_format if runtime == 'eager' else torch.channels_last
        model = model.to(memory_format=layout)
        if runtime == 'jit':
            from sparse_enhance.nets.runtime import trace
            model = trace(model, args)    # for this one frame size
        for _ in range(warmup):
            model(*args)
        times = []
        for _ in range(runs):
            start, cpu_start = time.perf_counter(), time.process_time()
            model(*args)
            times.append((time.perf_counter() - start) * 1e3)
            if cpu_times is not None:
                cpu_times.append((time.process_time() - cpu_start) * 1e3)
    return times


def run_nets_bench(args: argparse.Namespace) -> int:
    """Run the nets benchmark and print one table row per (task, method, runtime).

    Args:
        args: Parsed options of add_nets_arguments.

    Returns:
        0 (the benchmark reports, it does not judge; rows over budget are marked).
    """
    import numpy as np
    import torch

    from sparse_enhance.nets import build_net, count_parameters, load_weights, weights_path

    torch.set_num_threads(args.threads)
    results = []
    print(f'torch {torch.__version__}, {torch.get_num_threads()} threads, {args.runs} runs '
          f'after {args.warmup} warm-up; KITTI frame {KITTI_HW[1]}x{KITTI_HW[0]} '
          f'(SR: {SR_LR_HW[1]}x{SR_LR_HW[0]} -> {4 * SR_LR_HW[1]}x{4 * SR_LR_HW[0]})')
    print(f'{"task":8s} {"method":9s} {"params":>8s} {"MB":>5s} {"runtime":14s} '
          f'{"median ms":>9s} {"p90 ms":>7s} {"min ms":>7s} {"cpu ms":>7s}')
    for task in args.tasks:
        inputs = _inputs(task)
        for variant in args.variants:
            # The shipped architecture (its arch_kwargs, e.g. SR num_blocks) where weights exist.
            path = weights_path(task, variant, getattr(args, 'weights_dir', None))
            net = (load_weights(path, task, variant)[0] if path.is_file()
                   else build_net(task, variant)).eval()
            params = count_parameters(net)
            size_mb = sum(t.numel() * t.element_size() for t in net.state_dict().values()) / 1e6
            for runtime in args.runtimes:
                cpu: List[float] = []
                times = np.array(time_net(net, inputs, runtime, args.runs, args.warmup, cpu))
                cpu_ms = float(np.median(cpu))
                median, p90 = float(np.median(times)), float(np.percentile(times, 90))
                fastest = float(times.min())
                flag = '' if median <= args.budget_ms else f'  > {args.budget_ms:g} ms budget'
                print(f'{task:8s} {variant:9s} {params:8d} {size_mb:5.2f} {runtime:14s} '
                      f'{median:9.1f} {p90:7.1f} {fastest:7.1f} {cpu_ms:7.1f}{flag}', flush=True)
                results.append({'task': task, 'variant': variant, 'params': params,
                                'size_mb': size_mb, 'runtime': runtime, 'median_ms': median,
                                'p90_ms': p90, 'min_ms': fastest, 'cpu_ms': cpu_ms,
                                'runs': args.runs,
                                'threads': args.threads})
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
