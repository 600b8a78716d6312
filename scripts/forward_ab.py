"""Time the networks' forward of an earlier revision against today's, interleaved in one process.

Usage: ``python scripts/forward_ab.py REV [TASK ...] [--runs N]`` (e.g. ``041ce7d``, the
forward before the per-part patch embeddings and the channels-innermost blend). Loads
``sparse_enhance/nets/blocks.py`` of REV (``git show``) as a module, binds its
``EnhancementNet.forward`` and ``TemporalFrontEnd.forward`` to a second copy of each shipped
Ours-M network and runs both copies on the same inputs (assembled as the Enhancer does,
``bench nets``), alternately, eager torch, 2 threads. Prints the largest output difference and
the process CPU time per frame (minimum and median over the runs) of each, and their ratio.
"""

import argparse
import subprocess
import sys
import time
import types

import numpy as np
import torch

from sparse_enhance.nets import load_weights, weights_path
from sparse_enhance.tools.bench_nets import _inputs


def _old_blocks(rev: str) -> types.ModuleType:
    source = subprocess.run(['git', 'show', f'{rev}:sparse_enhance/nets/blocks.py'],
                            check=True, capture_output=True, text=True).stdout
    # The input modes' module was renamed after some revisions.
    source = source.replace('sparse_enhance.nets.baselines', 'sparse_enhance.nets.input_modes')
    module = types.ModuleType(f'blocks_{rev}')
    exec(compile(source, f'{rev}:blocks.py', 'exec'), module.__dict__)
    return module


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('rev')
    parser.add_argument('tasks', nargs='*', default=['deblur', 'denoise', 'sr'])
    parser.add_argument('--runs', type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(2)
    old_blocks = _old_blocks(args.rev)
    for task in args.tasks:
        path = weights_path(task, 'ours_m')
        new = load_weights(path, task, 'ours_m')[0].eval().to(memory_format=torch.channels_last)
        old = load_weights(path, task, 'ours_m')[0].eval().to(memory_format=torch.channels_last)
        old.forward = types.MethodType(old_blocks.EnhancementNet.forward, old)
        old.front.forward = types.MethodType(old_blocks.TemporalFrontEnd.forward, old.front)
        inputs = _inputs(task)
        cpu = {'old': [], 'new': []}
        with torch.inference_mode():
            diff = float((old(**inputs) - new(**inputs)).abs().max())
            for i in range(args.runs + 3):
                for name, net in (('old', old), ('new', new)):
                    start = time.process_time()
                    net(**inputs)
                    if i >= 3:
                        cpu[name].append((time.process_time() - start) * 1e3)
        o, n = np.array(cpu['old']), np.array(cpu['new'])
        print(f'{task:8s} ours_m  max |new - old| {diff:.1e}  CPU ms per frame: {args.rev} min '
              f'{o.min():.1f} median {np.median(o):.1f}, now min {n.min():.1f} median '
              f'{np.median(n):.1f}; now / {args.rev}: min {n.min() / o.min():.2f}, median '
              f'{np.median(n) / np.median(o):.2f}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
