"""Ego-motion errors of every ego-motion mode against the drive's pose source (OXTS or GT)."""

from dataclasses import replace
from typing import Any, Sequence

import numpy as np

from sparse_enhance.tools.flow_eval.drive import Drive, feed_egomotion, ImuOnly


def other_velocity_model(drive: Drive) -> str:
    """Return the velocity model the drive does not use (its own: KittiDrive.velocity_model)."""
    return 'measured' if drive.velocity_model == 'nonholonomic' else 'nonholonomic'


def lidar_velocities(drive: Drive, *, carry: bool = False
                     ) -> list[list[tuple[int, np.ndarray]]]:
    """Velocities of the IMU from LiDAR odometry over the drive's scans, as the node has them.

    Args:
        drive: The drive.
        carry: Carry the newest sweeps' estimates to their stamps with the accelerometer, as
            the front-end's ``FrontEndConfig.velocity_carry`` does.

    Returns:
        Per sweep, the ``(stamp_ns, v_imu (3,) m/s)`` estimates its registration gives (a
        later one of a stamp replaces it): what the node knows once that sweep is in.
    """
    from sparse_enhance.core.geometry import invert_transform
    from sparse_enhance.core.imu import ImuIntegrator
    from sparse_enhance.core.odometry import carried_velocities, LidarOdometry
    odometry = LidarOdometry(T_lidar_imu=invert_transform(drive.T_cam_velo) @ drive.T_cam_imu)
    carrier = None
    if carry:
        carrier = ImuIntegrator('paper', initial_velocity='zero')
        feed_egomotion(ImuOnly(carrier), replace(drive, pose_ns=np.zeros(0), T_world_imu=[]))
    out = []
    for stamp, scan in zip(drive.velo_ns, drive.scans):
        step = odometry.register(int(stamp), scan)
        out.append(step.velocities if carrier is None
                   else carried_velocities(step, carrier.velocity_change))
    return out


def _pose_error(integrator: Any, ref: Any, a: int, b: int) -> 'tuple[float, float, float] | None':
    """Return (rotation deg, translation m, distance m) of one pair, None without ego-motion."""
    from sparse_enhance.core.geometry import invert_transform, rotation_angle_deg
    from sparse_enhance.errors import EgoMotionError
    try:
        T_est = integrator.relative_pose(a, b)
        T_ref = ref.relative_pose(a, b)
    except EgoMotionError:
        return None
    delta = invert_transform(T_ref) @ T_est
    return (rotation_angle_deg(delta[:3, :3]), float(np.linalg.norm(T_est[:3, 3] - T_ref[:3, 3])),
            float(np.linalg.norm(T_ref[:3, 3])))


def egomotion_errors(drive: Drive, spans: Sequence[int] = (1, 5)) -> dict:
    """Relative-pose errors of each ego-motion mode against the pose source (OXTS or GT).

    Args:
        drive: The drive.
        spans: Frame distances of the evaluated pairs.

    Returns:
        ``{mode: {span: {rot_deg_median, rot_deg_max, trans_m_median, trans_m_max,
        trans_pct_median, distance_m_median, pairs}}}``.
    """
    from sparse_enhance.core.imu import ImuIntegrator
    other = other_velocity_model(drive)
    modes = {'paper': {'mode': 'paper', 'initial_velocity': 'latest'},
             'paper_first_v0': {'mode': 'paper', 'initial_velocity': 'measured'},
             'paper_zero_v0': {'mode': 'paper', 'initial_velocity': 'zero'},
             'velocity': {'mode': 'velocity'},
             f'velocity_{other}': {'mode': 'velocity', 'velocity_model': other},
             'velocity_lidar': {'mode': 'velocity', 'lidar': True},
             'paper_lidar': {'mode': 'paper', 'initial_velocity': 'latest', 'lidar': True},
             'velocity_lidar_carry': {'mode': 'velocity', 'lidar': 'carry'},
             'paper_lidar_carry': {'mode': 'paper', 'initial_velocity': 'latest',
                                   'lidar': 'carry'},
             # The node's odometry_process: frame i's pair to i + span from the
             # registrations up to sweep i (the node's configs carry the velocities).
             'paper_lidar_proc': {'mode': 'paper', 'initial_velocity': 'latest',
                                  'lidar': True, 'lag': True},
             'paper_lidar_proc_carry': {'mode': 'paper', 'initial_velocity': 'latest',
                                        'lidar': 'carry', 'lag': True}}
    from_lidar = {True: lidar_velocities(drive), 'carry': lidar_velocities(drive, carry=True)}
    stamps = drive.camera_ns
    ref = ImuIntegrator('pose')
    for stamp, T in zip(drive.pose_ns, drive.T_world_imu):
        ref.add_pose(int(stamp), T)
    out: dict[str, Any] = {}
    for name, kwargs in modes.items():
        mode = kwargs.pop('mode')
        lidar = kwargs.pop('lidar', False)
        lag = kwargs.pop('lag', False)
        integrator = ImuIntegrator(mode, **{'velocity_model': drive.velocity_model, **kwargs})
        no_poses = replace(drive, pose_ns=np.zeros(0), T_world_imu=[])
        errors: dict[int, list] = {span: [] for span in spans}
        if lidar:
            # Online: pair (i - span, i) once sweep i (frame i's) is registered; with lag, as
            # the node's odometry_process has it, pair (i, i + span).
            feed_egomotion(ImuOnly(integrator), no_poses)
            for i, velocities in enumerate(from_lidar[lidar]):
                for stamp, velocity in velocities:
                    integrator.add_velocity(stamp, velocity)
                for span in spans:
                    a, b = (i, i + span) if lag else (i - span, i)
                    if a >= 0 and b < len(stamps):
                        errors[span].append(_pose_error(integrator, ref, int(stamps[a]),
                                                        int(stamps[b])))
        else:
            feed_egomotion(integrator, no_poses)
            for span in spans:
                errors[span] = [_pose_error(integrator, ref, int(stamps[i]),
                                            int(stamps[i + span]))
                                for i in range(len(stamps) - span)]
        out[name] = {}
        for span in spans:
            kept = [e for e in errors[span] if e is not None]
            rot, trans, dist = (np.array([e[k] for e in kept]) for k in range(3))
            pct = 100.0 * trans / np.maximum(dist, 1e-6)
            out[name][str(span)] = {
                'pairs': int(len(rot)),
                'rot_deg_median': float(np.median(rot)) if len(rot) else None,
                'rot_deg_max': float(np.max(rot)) if len(rot) else None,
                'trans_m_median': float(np.median(trans)) if len(rot) else None,
                'trans_m_max': float(np.max(trans)) if len(rot) else None,
                'trans_pct_median': float(np.median(pct)) if len(rot) else None,
                'distance_m_median': float(np.median(dist)) if len(rot) else None}
    return out
