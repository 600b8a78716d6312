"""Shared pytest fixtures: paths to ../shared data (tests that need it skip where it is absent)."""

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get('SPARSE_ENHANCE_SHARED', REPO_ROOT.parent / 'shared'))
KITTI_SAMPLE_DRIVE = (
    SHARED / 'data' / 'kitti_raw_sample' / '2011_09_26' / '2011_09_26_drive_0052_sync')


@pytest.fixture(scope='session')
def kitti_drive_dir() -> Path:
    """Return the real KITTI sample drive in ../shared, or skip."""
    if not KITTI_SAMPLE_DRIVE.is_dir():
        pytest.skip(f'real KITTI sample not found at {KITTI_SAMPLE_DRIVE}')
    return KITTI_SAMPLE_DRIVE
