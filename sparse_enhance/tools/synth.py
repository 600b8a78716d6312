"""``sparse-enhance synth OUT --frames N --seed S``: a synthetic KITTI drive with ground truth.

The drive layout and the ground-truth formats are documented in
:mod:`sparse_enhance.data.synthetic` and in the ``ground_truth/README.md`` it writes. Example::

    sparse-enhance synth /tmp/synth_drive --frames 100 --seed 1 --moving 3
"""

import argparse
from pathlib import Path
import time

HELP = 'Synthesize a KITTI-layout drive (camera, LiDAR, OXTS) with ground-truth poses and depth.'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the synth options to ``parser``."""
    parser.add_argument('out', metavar='OUT', help='drive folder to create')
    parser.add_argument('--frames', type=int, default=100, metavar='N',
                        help='number of frames at 10 Hz (default 100)')
    parser.add_argument('--seed', type=int, default=0, metavar='S', help='seed (default 0)')
    parser.add_argument('--moving', type=int, default=0, metavar='K',
                        help='number of moving vehicles, flagged in the ground truth (default 0)')
    parser.add_argument('--workers', type=int, default=None, metavar='W',
                        help='rendering processes (default: 2 on a multi-core machine, '
                             '1 for fewer than 8 frames); the output does not depend on it')
    parser.add_argument('--force', action='store_true', help='replace an existing non-empty OUT')
    parser.add_argument('--no-progress', action='store_true', help='hide the progress bar')


def run(args: argparse.Namespace) -> int:
    """Generate the drive and print where it is, its size and how long it took; returns 0."""
    from sparse_enhance.data.synthetic import generate_drive

    start = time.perf_counter()
    out = generate_drive(Path(args.out), frames=args.frames, seed=args.seed, moving=args.moving,
                         progress=not args.no_progress, force=args.force,
                         workers=args.workers)
    seconds = time.perf_counter() - start
    size = sum(p.stat().st_size for p in out.rglob('*') if p.is_file())
    print(f'{out}: {args.frames} frames, seed {args.seed}, {args.moving} moving vehicles, '
          f'{size / 2**20:.1f} MiB in {seconds:.1f} s')
    return 0
