"""Sensor and scene parameters of a synthetic drive."""

import dataclasses

from sparse_enhance.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """Sensor and scene parameters of a synthetic drive (defaults: KITTI-like).

    Attributes:
        width: Image width in px; the intrinsics are KITTI's, so a smaller image is a crop
            of the full 1242 x 375 frame from the top-left (kept for fast tests).
        height: Image height in px.
        lidar_columns: Azimuth steps per sweep (4000 = 0.09 deg, HDL-64E at 10 Hz).
        lidar_range_m: Maximum LiDAR range.
        lidar_noise_m: Standard deviation of the Gaussian range noise.
        camera_far_m: Primitives farther than this are not rendered (the ground always is).
        frame_rate_hz: Camera, LiDAR and ``oxts/`` rate.
        imu_rate_hz: Rate of ``oxts_100hz/`` (a multiple of ``frame_rate_hz``).
        speed_range_mps: (min, max) vehicle speed.
        gyro_noise_rps: White gyro noise per 100 Hz sample (rad/s).
        gyro_bias_rps: Standard deviation of the constant gyro bias drawn per drive (rad/s).
        accel_noise_mps2: White accelerometer noise per sample (m/s^2).
        accel_bias_mps2: Standard deviation of the constant accelerometer bias (m/s^2).
        png_compression: cv2 PNG compression level of the images (0-9).
    """

    width: int = 1242
    height: int = 375
    lidar_columns: int = 4000
    lidar_range_m: float = 120.0
    lidar_noise_m: float = 0.02
    camera_far_m: float = 220.0
    frame_rate_hz: float = 10.0
    imu_rate_hz: float = 100.0
    speed_range_mps: tuple[float, float] = (5.0, 15.0)
    gyro_noise_rps: float = 2e-3
    gyro_bias_rps: float = 5e-4
    accel_noise_mps2: float = 0.03
    accel_bias_mps2: float = 0.02
    png_compression: int = 1

    def validate(self) -> None:
        """Check the values.

        Raises:
            ConfigError: On a value out of range.
        """
        if not (16 <= self.width <= 1242 and 16 <= self.height <= 375):
            raise ConfigError(f'image size {self.width}x{self.height} outside 16..1242 x 16..375')
        ratio = self.imu_rate_hz / self.frame_rate_hz
        if self.frame_rate_hz <= 0 or ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError('imu_rate_hz must be a positive multiple of frame_rate_hz')
        low, high = self.speed_range_mps
        if not 0 < low < high:
            raise ConfigError(f'bad speed range {self.speed_range_mps}')
        if self.lidar_columns < 360 or self.lidar_range_m <= 1:
            raise ConfigError('lidar_columns >= 360 and lidar_range_m > 1 are required')
