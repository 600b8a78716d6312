"""The dependency direction of ../shared/STYLE.md: core, nets and data never import ROS."""

import pkgutil
import subprocess
import sys

import sparse_enhance

_PURE = ('core', 'nets', 'data')
_FORBIDDEN = ('rclpy', 'rosbags', 'sensor_msgs', 'geometry_msgs', 'std_msgs', 'builtin_interfaces')


def _pure_modules():
    names = []
    for sub in _PURE:
        names.append(f'sparse_enhance.{sub}')
        pkg = __import__(f'sparse_enhance.{sub}', fromlist=['_'])
        names += [m.name for m in pkgutil.walk_packages(pkg.__path__, f'sparse_enhance.{sub}.')]
    return names


def test_pure_packages_never_import_ros():
    modules = _pure_modules()
    code = (
        'import importlib, sys\n'
        f'for name in {modules!r}:\n'
        '    importlib.import_module(name)\n'
        f'bad = sorted(m for m in sys.modules if m.split(".")[0] in {_FORBIDDEN!r})\n'
        'print(",".join(bad))\n')
    out = subprocess.run([sys.executable, '-c', code], check=True, capture_output=True,
                         text=True, cwd=sparse_enhance.__path__[0] + '/..')
    assert out.stdout.strip() == '', f'pure packages pulled in ROS modules: {out.stdout}'
