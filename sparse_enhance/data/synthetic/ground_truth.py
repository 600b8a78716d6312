"""Reads the ``ground_truth/`` folder of a synthetic drive (formats in its README.md)."""

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from sparse_enhance.errors import DataError


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """The ``ground_truth/`` folder of a synthetic drive (see its README.md).

    Attributes:
        drive_dir: The drive folder.
        poses_cam2: (N, 4, 4) float64 ``T_world_cam2`` per frame (world = IMU frame 0).
        meta: The parsed ``meta.json``.
        moving_boxes: The parsed ``moving_boxes.json``.
    """

    drive_dir: Path
    poses_cam2: np.ndarray
    meta: dict
    moving_boxes: dict

    def __len__(self) -> int:
        return int(self.poses_cam2.shape[0])

    def _path(self, sub: str, index: int, ext: str) -> Path:
        if not 0 <= index < len(self):
            raise IndexError(f'frame {index} out of range [0, {len(self)})')
        return self.drive_dir / 'ground_truth' / sub / f'{index:010d}{ext}'

    def depth(self, index: int) -> np.ndarray:
        """Read the H x W float32 depth of frame ``index`` (z in cam2, m; 0 = sky).

        Raises:
            DataError: If the file is missing or malformed.
            IndexError: If ``index`` is out of range.
        """
        path = self._path('depth', index, '.npy')
        try:
            depth = np.load(path)
        except (OSError, ValueError) as exc:
            raise DataError(path, f'cannot read depth: {exc}') from None
        if depth.ndim != 2 or depth.dtype != np.float32:
            raise DataError(path, f'expected H x W float32, got {depth.dtype} {depth.shape}')
        return depth

    def moving_mask(self, index: int) -> np.ndarray:
        """Read the H x W bool mask of frame ``index``: pixels on moving vehicles.

        Raises:
            DataError: If the file is missing or unreadable.
            IndexError: If ``index`` is out of range.
        """
        path = self._path('moving', index, '.png')
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise DataError(path, 'missing or unreadable mask')
        return mask > 127


def load_ground_truth(drive_dir: Path) -> GroundTruth:
    """Load the ground truth of a synthetic drive.

    Args:
        drive_dir: The drive folder written by ``generate_drive``.

    Returns:
        The ground truth (depth and masks are read lazily per frame).

    Raises:
        DataError: If a file is missing or malformed.
    """
    drive_dir = Path(drive_dir)
    gt = drive_dir / 'ground_truth'
    poses_path = gt / 'poses_cam2.txt'
    try:
        values = np.loadtxt(poses_path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise DataError(poses_path, f'cannot read poses: {exc}') from None
    if values.shape[1] != 12:
        raise DataError(poses_path, f'expected 12 values per line, got {values.shape[1]}')
    poses = np.tile(np.eye(4), (values.shape[0], 1, 1))
    poses[:, :3, :] = values.reshape(-1, 3, 4)
    docs = []
    for name in ('meta.json', 'moving_boxes.json'):
        try:
            docs.append(json.loads((gt / name).read_text(encoding='ascii')))
        except (OSError, ValueError) as exc:
            raise DataError(gt / name, f'cannot read: {exc}') from None
    return GroundTruth(drive_dir, poses, docs[0], docs[1])
