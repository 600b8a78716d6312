"""sparse_enhance: video enhancement from sparse LiDAR depth and IMU ego-motion."""

__version__ = '0.1.0'
