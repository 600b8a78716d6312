"""The dependency direction of ../shared/STYLE.md as folder rules.

Only ``ros/`` and ``tools/`` import rclpy, ``*_msgs`` or rosbags: every other module of the
package (found by walking the tree, so a new top-level module or subpackage is covered without
editing this file) imports in a fresh interpreter without any of them in ``sys.modules``. And
``pipeline``, ``core``, ``nets`` and ``data`` never import ``ros/`` or ``tools/``, and ``core``,
``nets`` and ``data`` never import ``pipeline/`` (what they share with it, the task list, limits
and field validator, is the top-level ``config``, beside ``errors`` and ``metrics``).
"""

import pkgutil
import subprocess
import sys

import sparse_enhance

_ROS_SIDE = ('sparse_enhance.ros', 'sparse_enhance.tools')
_BELOW_ROS = ('pipeline', 'core', 'nets', 'data')
_BELOW_PIPELINE = ('core', 'nets', 'data')
_FORBIDDEN = ('rclpy', 'rosbags', 'builtin_interfaces', 'rosidl_runtime_py', 'rosidl_parser')


def _all_modules() -> list:
    """Return every module and package under sparse_enhance, the package itself first."""
    found = pkgutil.walk_packages(sparse_enhance.__path__, 'sparse_enhance.')
    return ['sparse_enhance'] + sorted(m.name for m in found)


def _under(name: str, packages: tuple) -> bool:
    return any(name == p or name.startswith(p + '.') for p in packages)


def _pure_modules() -> list:
    """Return every module outside ros/ and tools/."""
    return [m for m in _all_modules() if not _under(m, _ROS_SIDE)]


def _imported_after(modules: list) -> list:
    """Import ``modules`` in a fresh interpreter and return every module name it then holds."""
    code = (
        'import importlib, sys\n'
        f'for name in {modules!r}:\n'
        '    importlib.import_module(name)\n'
        'print("\\n".join(sorted(sys.modules)))\n')
    out = subprocess.run([sys.executable, '-c', code], check=True, capture_output=True,
                         text=True, cwd=sparse_enhance.__path__[0] + '/..')
    return out.stdout.split()


def _is_ros(name: str) -> bool:
    top = name.split('.')[0]
    return top in _FORBIDDEN or top.endswith('_msgs')


def test_walk_covers_the_tree():
    modules = _all_modules()
    for name in ('sparse_enhance.metrics', 'sparse_enhance.errors',
                 'sparse_enhance.pipeline.enhancer', 'sparse_enhance.core.frontend',
                 'sparse_enhance.ros.node', 'sparse_enhance.tools.cli'):
        assert name in modules
    pure = _pure_modules()
    assert 'sparse_enhance.pipeline.enhancer' in pure and 'sparse_enhance.metrics' in pure
    assert not any(_under(m, _ROS_SIDE) for m in pure)


def test_the_check_sees_ros():
    # The same check on ros/ must find rclpy, or the test below could not fail.
    loaded = _imported_after(['sparse_enhance.ros.node'])
    assert 'rclpy' in loaded and any(_is_ros(m) and m.endswith('_msgs') for m in loaded)
    assert 'sparse_enhance.pipeline.enhancer' in loaded


def test_no_ros_outside_ros_and_tools():
    loaded = _imported_after(_pure_modules())
    bad = sorted(m for m in loaded if _is_ros(m))
    assert bad == [], f'modules outside ros/ and tools/ pulled in ROS modules: {bad}'


def _imports_from(packages: tuple, upper: tuple) -> list:
    """Return the modules under ``upper`` that importing everything under ``packages`` loads."""
    below = [m for m in _all_modules() if _under(m, tuple(f'sparse_enhance.{p}'
                                                          for p in packages))]
    assert below
    return sorted(m for m in _imported_after(below) if _under(m, upper))


def test_pipeline_core_nets_data_never_import_ros_or_tools():
    bad = _imports_from(_BELOW_ROS, _ROS_SIDE)
    assert bad == [], f'pipeline / core / nets / data import ros/ or tools/: {bad}'


def test_core_nets_data_never_import_pipeline():
    bad = _imports_from(_BELOW_PIPELINE, ('sparse_enhance.pipeline',))
    assert bad == [], f'core / nets / data import pipeline/: {bad}'
