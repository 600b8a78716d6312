"""``sparse-enhance convert DRIVE OUT_BAG``: a KITTI raw drive (real or synthetic) -> rosbag2.

Topics, frames, QoS and stamps are documented in :mod:`sparse_enhance.ros.bagio`. Example::

    sparse-enhance convert DATE/2011_09_26_drive_0052_sync /tmp/drive_0052 --degrade sr,deblur
"""

import argparse

HELP = 'Convert a KITTI raw drive (real or synthetic) into a rosbag2 (MCAP or SQLite 3).'


def _tasks(value: str) -> 'list[str]':
    return [task.strip() for task in value.split(',') if task.strip()]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the convert options to ``parser``."""
    parser.add_argument('drive', metavar='DRIVE',
                        help='drive folder (calib_*.txt in it or in its parent)')
    parser.add_argument('out_bag', metavar='OUT_BAG', help='bag folder to create')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='rosbag2 storage plugin (default: mcap)')
    parser.add_argument('--degrade', action='append', type=_tasks, default=[],
                        metavar='TASK[,TASK]',
                        help='also write the degraded input stream of sr, deblur and/or '
                             'denoise (repeatable or comma separated)')
    parser.add_argument('--seed', type=int, default=0,
                        help='base seed of the degradations: frame i uses seed + i (default 0)')
    parser.add_argument('--frames', type=int, default=None, metavar='N',
                        help='convert only the first N frames')
    parser.add_argument('--force', action='store_true', help='replace an existing OUT_BAG')
    parser.add_argument('--no-progress', action='store_true', help='hide the progress bar')


def run(args: argparse.Namespace) -> int:
    """Convert the drive and print a summary of the bag; returns 0."""
    from sparse_enhance.ros.bagio import convert_drive

    tasks = [task for group in args.degrade for task in group]
    summary = convert_drive(args.drive, args.out_bag, storage=args.storage, degrade=tasks,
                            seed=args.seed, frames=args.frames, force=args.force,
                            progress=not args.no_progress)
    print('\n'.join(summary.lines()))
    return 0
