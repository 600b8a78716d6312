"""The package builds the ROS way: ``colcon build`` of the ament_python package."""

import os
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).with_name('colcon')


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory) -> Path:
    if not COLCON.exists() and shutil.which('colcon') is None:
        pytest.skip('colcon is not installed')
    work = tmp_path_factory.mktemp('colcon')
    cmd = [str(COLCON if COLCON.exists() else 'colcon'), '--log-base', str(work / 'log'), 'build',
           '--base-paths', str(REPO_ROOT), '--build-base', str(work / 'build'),
           '--install-base', str(work / 'install')]
    result = subprocess.run(cmd, cwd=work, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return work / 'install' / 'sparse_enhance'


def test_colcon_installs_package_index_and_manifest(colcon_install):
    share = colcon_install / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'sparse_enhance').is_file()
    assert (share / 'sparse_enhance' / 'package.xml').is_file()
    for name in ('sr.yaml', 'deblur.yaml', 'denoise.yaml', 'fastdds_transport.xml'):
        assert (share / 'sparse_enhance' / 'config' / name).is_file(), name


def test_colcon_installs_scripts_where_ros2_run_finds_them(colcon_install):
    scripts = colcon_install / 'lib' / 'sparse_enhance'
    assert (scripts / 'sparse-enhance').is_file()
    assert (scripts / 'enhance_node').is_file()
    site = next((colcon_install / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site))
    code = 'import sparse_enhance, sys; print(sparse_enhance.__file__)'
    where = subprocess.run([sys.executable, '-c', code], env=env, cwd=site,
                           capture_output=True, text=True, check=True).stdout
    assert where.startswith(str(site))
    help_out = subprocess.run([sys.executable, str(scripts / 'sparse-enhance'), '--help'],
                              env=env, cwd=site, capture_output=True, text=True, timeout=120)
    assert help_out.returncode == 0, help_out.stderr
    assert 'usage: sparse-enhance' in help_out.stdout


def test_colcon_installs_every_subpackage(colcon_install):
    site = next((colcon_install / 'lib').glob('python3*/site-packages'))
    source = {p.relative_to(REPO_ROOT).as_posix()
              for p in (REPO_ROOT / 'sparse_enhance').rglob('*.py')}
    installed = {p.relative_to(site).as_posix() for p in (site / 'sparse_enhance').rglob('*.py')}
    assert source - installed == set()
    # The enhance_node entry point (of the installed distribution, first on the path) resolves
    # to the installed ros/ subpackage.
    env = dict(os.environ, PYTHONPATH=str(site))
    code = ('import importlib.metadata as m, sparse_enhance.ros.node as n; '
            'ep = list(m.entry_points(group="console_scripts", name="enhance_node")); '
            'print(ep[0].value, n.__file__)')
    out = subprocess.run([sys.executable, '-c', code], env=env, cwd=site,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    value, path = out.stdout.split()
    assert value == 'sparse_enhance.ros.node:main' and path.startswith(str(site))
