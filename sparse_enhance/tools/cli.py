"""The ``sparse-enhance`` console entry point: one subcommand per tool module.

Each tool module exposes ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
Tool modules keep heavy imports (torch, rclpy) inside ``run`` so that ``--help`` stays fast.
"""

import argparse
import importlib
import sys
from typing import Sequence

from sparse_enhance.errors import SparseEnhanceError

# Subcommand name -> module. Order is the order shown by --help.
SUBCOMMANDS = {
    'demo': 'sparse_enhance.tools.demo',
    'convert': 'sparse_enhance.tools.convert',
    'synth': 'sparse_enhance.tools.synth',
    'train': 'sparse_enhance.tools.train',
    'eval': 'sparse_enhance.tools.evaluate',
    'replay': 'sparse_enhance.tools.replay',
    'process': 'sparse_enhance.tools.process',
    'flow-eval': 'sparse_enhance.tools.flow_eval',
    'bench': 'sparse_enhance.tools.bench',
    'live-eval': 'sparse_enhance.tools.live_eval',
}


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog='sparse-enhance',
        description='Video enhancement from sparse LiDAR depth and IMU ego-motion.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name, module_name in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        sub = subparsers.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: 'Sequence[str] | None' = None) -> int:
    """Run one subcommand; errors print one clear line and give a non-zero exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except SparseEnhanceError as exc:
        print(f'sparse-enhance {args.command}: error: {exc}', file=sys.stderr)
        return 1
    except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError) as exc:
        print(f'sparse-enhance {args.command}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'sparse-enhance {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
