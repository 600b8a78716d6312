"""The input camera's geometry: :class:`CameraModel` and :func:`load_camera_model`."""

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparse_enhance.errors import ConfigError

#: The calibration parameter value naming the KITTI 2011_09_26 calibration built into data/kitti.
BUILTIN_CALIBRATION = 'kitti:2011_09_26'


@dataclass(frozen=True)
class CameraModel:
    """Geometry of the input camera.

    Attributes:
        K: 3x3 float64 intrinsics of the input images (for SR: of the low-resolution input).
        size: (width, height) of the input images in pixels.
        T_cam_lidar: 4x4 float64 camera <- LiDAR.
        T_cam_imu: 4x4 float64 camera <- IMU.
    """

    K: np.ndarray
    size: tuple[int, int]
    T_cam_lidar: np.ndarray
    T_cam_imu: np.ndarray

    def for_image_size(self, size: tuple[int, int]) -> 'CameraModel':
        """Return this camera for images of another size (a downscaled, top-left-cropped input).

        The factor is the integer s with size * s within s - 1 pixels of the calibrated size
        (1242x375 -> 310x93 gives 4: a crop to 1240x372, then a 4x downscale); K is scaled with
        the pixel-centre convention of data/degrade.py.

        Args:
            size: (width, height) of the actual images.

        Returns:
            The camera for that size (self when it is the calibrated size).

        Raises:
            ConfigError: When no integer downscale explains the size.
        """
        from sparse_enhance.data.degrade import scale_intrinsics
        size = (int(size[0]), int(size[1]))
        if min(size) <= 0:
            raise ConfigError(f'images of {size[0]}x{size[1]} have no pixels')
        if size == tuple(self.size):
            return self
        factor = round(self.size[0] / size[0])
        ok = factor >= 1 and all(0 <= c - s * factor < factor for c, s in zip(self.size, size))
        if not ok:
            raise ConfigError(f'images of {size[0]}x{size[1]} do not match the calibrated '
                              f'{self.size[0]}x{self.size[1]} camera or an integer downscale')
        return dataclasses.replace(self, K=scale_intrinsics(self.K, 1.0 / factor), size=size)


def load_camera_model(path: 'Path | str') -> CameraModel:
    """Read the camera geometry from a KITTI calibration folder or a YAML file.

    The YAML holds ``K`` (3x3), ``size`` ([width, height]), ``T_cam_lidar`` and ``T_cam_imu``
    (4x4 each, nested lists, metres).

    Args:
        path: A folder with the three ``calib_*.txt`` of a KITTI date, a .yaml/.yml file, or
            ``'kitti:2011_09_26'`` (BUILTIN_CALIBRATION: the KITTI date stored in data/kitti).

    Returns:
        The calibrated camera (KITTI: rectified colour camera 2).

    Raises:
        ConfigError: A missing path, a YAML without those keys or with wrong shapes.
        DataError: A KITTI calibration file that is missing or malformed.
    """
    if str(path) == BUILTIN_CALIBRATION:
        from sparse_enhance.data.kitti import kitti_2011_09_26_calibration
        cal = kitti_2011_09_26_calibration()
        return CameraModel(K=np.array(cal.K), size=tuple(cal.image_size),
                           T_cam_lidar=np.array(cal.T_cam2_velo),
                           T_cam_imu=np.array(cal.T_cam2_imu))
    path = Path(path)
    if path.is_dir():
        from sparse_enhance.data.kitti import load_calibration
        cal = load_calibration(path)
        return CameraModel(K=np.array(cal.K), size=tuple(cal.image_size),
                           T_cam_lidar=np.array(cal.T_cam2_velo),
                           T_cam_imu=np.array(cal.T_cam2_imu))
    if not path.is_file():
        raise ConfigError(f'calibration {path} not found (a KITTI calibration folder or a YAML)')
    import yaml
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping with K, size, T_cam_lidar, T_cam_imu')
    shapes = {'K': (3, 3), 'T_cam_lidar': (4, 4), 'T_cam_imu': (4, 4), 'size': (2,)}
    values = {}
    for key, shape in shapes.items():
        if key not in data:
            raise ConfigError(f'{path}: missing {key}')
        try:
            values[key] = np.asarray(data[key], np.float64).reshape(shape)
        except (TypeError, ValueError):
            raise ConfigError(f'{path}: {key} must be {"x".join(map(str, shape))} numbers') \
                from None
    return CameraModel(K=values['K'], size=(int(values['size'][0]), int(values['size'][1])),
                       T_cam_lidar=values['T_cam_lidar'], T_cam_imu=values['T_cam_imu'])
