"""Shared pytest fixtures: paths to ../shared data (tests that need it skip where it is absent)."""

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get('SPARSE_ENHANCE_SHARED', REPO_ROOT.parent / 'shared'))
KITTI_SAMPLE_DRIVE = (
    SHARED / 'data' / 'kitti_raw_sample' / '2011_09_26' / '2011_09_26_drive_0052_sync')


def pytest_configure(config: pytest.Config) -> None:
    """Give every DDS participant of the test process the shipped Fast DDS transport profile.

    Fast DDS reads FASTRTPS_DEFAULT_PROFILES_FILE once per process, at its first participant,
    and the tools set it before ``rclpy.init`` (ros/transport.py). A test that started rclpy
    first without it (test_node's private contexts) left the demo's in-process player on Fast
    DDS defaults, which lose 1242x375 images: test_demo got 1-2 of its 4 frames back whenever
    it ran after test_node.
    """
    from sparse_enhance.ros.transport import apply_transport_profile
    apply_transport_profile()


@pytest.fixture(scope='session')
def kitti_drive_dir() -> Path:
    """Return the real KITTI sample drive in ../shared, or skip."""
    if not KITTI_SAMPLE_DRIVE.is_dir():
        pytest.skip(f'real KITTI sample not found at {KITTI_SAMPLE_DRIVE}')
    return KITTI_SAMPLE_DRIVE


# kitti2mcap (PyPI) names: a bare .mcap, no metadata.yaml, no stored QoS, no velocity topic.
KITTI2MCAP_IMAGE = '/kitti/camera_color_left/image_raw'
KITTI2MCAP_CAMERA_INFO = '/kitti/camera_color_left/camera_info'
KITTI2MCAP_POINTS = '/kitti/velodyne_points'
KITTI2MCAP_IMU = '/kitti/imu'


def write_kitti2mcap_bag(drive_dir: Path, out: Path, *, frames: 'int | None' = None,
                         empty: 'tuple[str, ...]' = ()) -> Path:
    """Write a drive as the PyPI ``kitti2mcap`` does: one bare .mcap file, no metadata.yaml.

    Topics ``/kitti/camera_color_left/{image_raw,camera_info}`` (bgr8, frame
    ``camera_color_left``), ``/kitti/velodyne_points`` (fields x y z i, frame ``velodyne``),
    ``/kitti/imu`` (10 Hz, frame ``imu``) and ``/tf_static`` (``base_link -> velodyne ->
    camera_color_left``, repeated every frame, no ``imu`` frame), all without stored QoS; no
    velocity topic. Topics named in ``empty`` get a connection but no message.

    Returns:
        ``out`` (a ``.mcap`` file).
    """
    import shutil
    import tempfile

    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    from sparse_enhance.ros import msgconv
    from sparse_enhance.ros.bagio import oxts_to_imu_sample
    from sparse_enhance.data import kitti

    store = get_typestore(Stores.ROS2_JAZZY)
    factory = msgconv.RosbagsFactory(store)
    drive = kitti.KittiDrive(Path(drive_dir))
    count = drive.num_frames if frames is None else frames
    cal = drive.calib
    types = {KITTI2MCAP_IMAGE: 'sensor_msgs/msg/Image',
             KITTI2MCAP_CAMERA_INFO: 'sensor_msgs/msg/CameraInfo',
             KITTI2MCAP_POINTS: 'sensor_msgs/msg/PointCloud2',
             KITTI2MCAP_IMU: 'sensor_msgs/msg/Imu', '/tf_static': 'tf2_msgs/msg/TFMessage'}
    staging = Path(tempfile.mkdtemp(dir=out.parent))
    with Writer(staging / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {t: writer.add_connection(t, m, typestore=store) for t, m in types.items()}

        def write(topic, msg, stamp_ns):
            if topic not in empty:
                writer.write(conns[topic], int(stamp_ns),
                             store.serialize_cdr(msg, types[topic]))

        static = [('base_link', 'velodyne', np.eye(4)),
                  ('velodyne', 'camera_color_left', np.linalg.inv(cal.T_cam2_velo))]
        for i in range(count):
            cam_ns, velo_ns = drive.camera_stamps_ns[i], drive.velodyne_stamps_ns[i]
            oxts_ns = drive.oxts_stamps_ns[i]
            write('/tf_static', msgconv.make_tf_message(
                [msgconv.make_transform_stamped(T, stamp_ns=cam_ns, parent_frame=p,
                                                child_frame=c, factory=factory)
                 for p, c, T in static], factory), cam_ns)
            bgr = np.ascontiguousarray(drive.image(i)[..., ::-1])
            write(KITTI2MCAP_IMAGE, msgconv.numpy_to_image(
                bgr, 'bgr8', stamp_ns=cam_ns, frame_id='camera_color_left', factory=factory),
                cam_ns)
            write(KITTI2MCAP_CAMERA_INFO, msgconv.make_camera_info(
                cal.K, cal.image_size, stamp_ns=cam_ns, frame_id='camera_color_left',
                factory=factory, P=cal.P_rect_02, R=cal.R_rect_00), cam_ns)
            write(KITTI2MCAP_POINTS, msgconv.numpy_to_pointcloud2(
                drive.scan(i), ('x', 'y', 'z', 'i'), stamp_ns=velo_ns, frame_id='velodyne',
                factory=factory), velo_ns)
            write(KITTI2MCAP_IMU, msgconv.sample_to_imu(
                oxts_to_imu_sample(drive.oxts(i), oxts_ns), frame_id='imu', factory=factory),
                oxts_ns)
    (mcap,) = (staging / 'bag').glob('*.mcap')
    mcap.rename(out)
    shutil.rmtree(staging)
    return out


@pytest.fixture(scope='session')
def synthetic_drive4(tmp_path_factory) -> Path:
    """Return a 4-frame synthetic drive (KITTI 2011_09_26 calibration, full size)."""
    from sparse_enhance.data.synthetic import generate_drive
    return generate_drive(tmp_path_factory.mktemp('synth') / 'drive', frames=4, seed=0,
                          progress=False, workers=1)


@pytest.fixture(scope='session')
def kitti2mcap_writer():
    """Return :func:`write_kitti2mcap_bag` (for tests that need a variant of the bag)."""
    return write_kitti2mcap_bag


@pytest.fixture(scope='session')
def kitti2mcap_bag(synthetic_drive4, tmp_path_factory) -> Path:
    """Return a bare kitti2mcap-style .mcap of the 4-frame synthetic drive."""
    return write_kitti2mcap_bag(synthetic_drive4,
                                tmp_path_factory.mktemp('kitti2mcap') / 'drive.mcap')


@pytest.fixture(scope='module')
def tiny_drive(tmp_path_factory) -> Path:
    """Return a 6-frame 320x96 synthetic drive (seed 1001) for quick end-to-end node runs."""
    from sparse_enhance.data import synthetic
    out = tmp_path_factory.mktemp('tiny_drive') / 'drive'
    synthetic.generate_drive(out, frames=6, seed=1001, progress=False, workers=1,
                             config=synthetic.SynthConfig(width=320, height=96,
                                                          lidar_columns=720))
    return out
