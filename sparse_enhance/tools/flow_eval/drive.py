"""The evaluated drive, loaded once, and its ego-motion fed to a front-end or an integrator."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sparse_enhance.config import TASKS

DEGRADES = ('none',) + TASKS


@dataclass
class Drive:
    """Everything evaluated, loaded once."""

    path: Path
    synthetic: bool
    camera_ns: np.ndarray
    velo_ns: np.ndarray
    imu_ns: np.ndarray
    imu_records: list
    pose_ns: np.ndarray
    T_world_imu: np.ndarray
    K: np.ndarray
    size: tuple[int, int]
    T_cam_velo: np.ndarray
    T_cam_imu: np.ndarray
    scans: list
    inputs: list          # degraded frames (what a user has), working resolution
    clean: list           # clean frames at the working resolution
    scale: float
    gt: Any = None
    warnings: list = field(default_factory=list)
    velocity_model: str = 'measured'    # the drive's (KittiDrive.velocity_model)


def load_drive(path: Path, degrade: str) -> Drive:
    """Load a drive and degrade its frames (deterministic seeds).

    Args:
        path: The drive folder.
        degrade: One of DEGRADES.

    Returns:
        The loaded drive.

    Raises:
        DataError: On a missing or malformed drive.
    """
    from sparse_enhance.data import degrade as deg
    from sparse_enhance.data.kitti import KittiDrive
    drive = KittiDrive(path)
    calib = drive.calib
    images = [drive.image(i) for i in range(drive.num_frames)]
    task = None if degrade == 'none' else degrade
    if task is None:
        inputs, clean, K = images, images, calib.K.copy()
    else:
        inputs = [deg.degrade(im, task, rng=np.random.default_rng(1000 + i))
                  for i, im in enumerate(images)]
        clean = inputs if task == 'sr' else images
        K = deg.degraded_intrinsics(calib.K, task)
    height, width = inputs[0].shape[:2]
    synthetic = (path / 'ground_truth').is_dir()
    gt = None
    if synthetic:
        from sparse_enhance.data.synthetic import load_ground_truth
        gt = load_ground_truth(path)
    imu_ns, records = drive.imu_stream()
    if gt is not None:
        pose_ns = drive.camera_stamps_ns
        T_world_imu = gt.poses_cam2 @ calib.T_cam2_imu
    else:
        pose_ns, T_world_imu = drive.oxts_stamps_ns, drive.oxts_poses()
    return Drive(path=path, synthetic=synthetic, camera_ns=drive.camera_stamps_ns,
                 velo_ns=drive.velodyne_stamps_ns, imu_ns=np.asarray(imu_ns),
                 imu_records=list(records), pose_ns=np.asarray(pose_ns),
                 T_world_imu=T_world_imu, K=K, size=(width, height),
                 T_cam_velo=calib.T_cam2_velo, T_cam_imu=calib.T_cam2_imu,
                 scans=[drive.scan(i) for i in range(drive.num_frames)], inputs=inputs,
                 clean=clean, scale=width / images[0].shape[1], gt=gt,
                 warnings=list(drive.warnings), velocity_model=drive.velocity_model)


def feed_egomotion(target: Any, drive: Drive) -> None:
    """Feed IMU samples (body gyro/accel, OXTS orientation), velocities and poses."""
    from sparse_enhance.data.kitti import feed_oxts
    feed_oxts(target, drive.imu_ns, drive.imu_records)
    for stamp, T in zip(drive.pose_ns, drive.T_world_imu):
        target.add_pose(int(stamp), T)


class ImuOnly:
    """Passes IMU samples on and drops velocities (a robot without a velocity topic)."""

    def __init__(self, target: Any) -> None:
        self.add_imu = target.add_imu

    def add_velocity(self, stamp_ns: int, linear_m_s: np.ndarray) -> None:
        """Drop the velocity."""


def rate_hz(stamps: np.ndarray) -> float:
    """Return the median rate (Hz) of int-nanosecond stamps, 0 for fewer than two."""
    return float(1e9 / np.median(np.diff(stamps))) if len(stamps) > 1 else 0.0
