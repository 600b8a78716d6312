"""Reader (and writer) for drives in the KITTI raw layout.

A drive folder holds ``image_02/data/%010d.png`` (rectified left colour camera, RGB),
``velodyne_points/data/%010d.bin`` (float32 x, y, z, reflectance in the Velodyne frame),
``oxts/data/%010d.txt`` (30 OXTS values per frame, see ``OXTS_FIELDS``) and a
``timestamps.txt`` per sensor folder (UTC, ``YYYY-MM-DD HH:MM:SS.fffffffff``). The three
calibration files ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt`` and
``calib_imu_to_velo.txt`` live in the drive folder or (official layout) in its parent date folder.

Timestamps: the camera uses ``image_02/timestamps.txt``; the Velodyne uses
``velodyne_points/timestamps.txt``, which KITTI records when the spinning sensor faces forward
(the instant that triggers the cameras). Where only ``timestamps_start.txt`` and
``timestamps_end.txt`` exist, their midpoint is used (on drive 2011_09_26_0001 it matches
``timestamps.txt`` to the microsecond). Many public copies of KITTI lack these files; a missing
stream falls back to the OXTS stamps and the fallback is reported in ``KittiDrive.warnings`` and
logged. The OXTS stamps of a sync drive are those of the 100 Hz OXTS sample nearest to each
frame, so they step by 100 or 110 ms while the Velodyne-triggered camera runs at a steady
~9.7 Hz (drive 0052: 100, 100, 110, 100, 100, 110, ... ms; 103.4 ms on average). A camera
stream without stamps therefore gets :func:`regular_stamps` of the OXTS stamps (the
least-squares line through them: within 5.3 ms of each on drive 0052), not the OXTS stamps
themselves: taking the 10 ms steps as camera time makes the ego-motion of every third frame
pair (the 110 ms ones) ~6 % too long and the others ~3 % too short, and so the depth flow.
The OXTS samples keep their own stamps (the instants they were measured at). A missing
Velodyne stream takes the camera stamps (the sensor facing forward triggers the camera).

Poses follow the KITTI devkit's ``convertOxtsToPose``: a Mercator projection scaled by the
latitude of the first record, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, relative to the first pose.
"""

import dataclasses
from dataclasses import dataclass
import logging
import math
from pathlib import Path
import re
from typing import Sequence

import cv2
import numpy as np

from sparse_enhance.core.geometry import euler_to_matrix, euler_to_quaternion_xyzw
from sparse_enhance.errors import ConfigError, DataError

_LOG = logging.getLogger(__name__)

OXTS_FIELDS: tuple[str, ...] = (
    'lat', 'lon', 'alt', 'roll', 'pitch', 'yaw', 'vn', 've', 'vf', 'vl', 'vu',
    'ax', 'ay', 'az', 'af', 'al', 'au', 'wx', 'wy', 'wz', 'wf', 'wl', 'wu',
    'pos_accuracy', 'vel_accuracy', 'navstat', 'numsats', 'posmode', 'velmode', 'orimode')
OXTS_INT_FIELDS: tuple[str, ...] = OXTS_FIELDS[-5:]

EARTH_RADIUS_M = 6378137.0

CAM_TO_CAM = 'calib_cam_to_cam.txt'
VELO_TO_CAM = 'calib_velo_to_cam.txt'
IMU_TO_VELO = 'calib_imu_to_velo.txt'

# KITTI's oxts/dataformat.txt, verbatim except that its second 'ay:' line (a typo) reads 'az:'.
_OXTS_DATAFORMAT = """\
lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""

# The real calibration of the KITTI raw date 2011_09_26, verbatim, so that synthetic drives can
# be written without ../shared and so that write_calibration() can fill the fields it does not
# model (unrectified intrinsics, distortion, the other cameras) with real values.
_CAM_TO_CAM_2011_09_26 = """\
calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_00: 1.392000e+03 5.120000e+02
K_00: 9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 \
0.000000e+00 0.000000e+00 1.000000e+00
D_00: -3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02
R_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 \
0.000000e+00 0.000000e+00 1.000000e+00
T_00: 2.573699e-16 -1.059758e-16 1.614870e-16
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 \
7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 \
1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_01: 1.392000e+03 5.120000e+02
K_01: 9.895267e+02 0.000000e+00 7.020000e+02 0.000000e+00 9.878386e+02 2.455590e+02 \
0.000000e+00 0.000000e+00 1.000000e+00
D_01: -3.644661e-01 1.790019e-01 1.148107e-03 -6.298563e-04 -5.314062e-02
R_01: 9.993513e-01 1.860866e-02 -3.083487e-02 -1.887662e-02 9.997863e-01 -8.421873e-03 \
3.067156e-02 8.998467e-03 9.994890e-01
T_01: -5.370000e-01 4.822061e-03 -1.252488e-02
S_rect_01: 1.242000e+03 3.750000e+02
R_rect_01: 9.996878e-01 -8.976826e-03 2.331651e-02 8.876121e-03 9.999508e-01 4.418952e-03 \
-2.335503e-02 -4.210612e-03 9.997184e-01
P_rect_01: 7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 \
1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_02: 1.392000e+03 5.120000e+02
K_02: 9.597910e+02 0.000000e+00 6.960217e+02 0.000000e+00 9.569251e+02 2.241806e+02 \
0.000000e+00 0.000000e+00 1.000000e+00
D_02: -3.691481e-01 1.968681e-01 1.353473e-03 5.677587e-04 -6.770705e-02
R_02: 9.999758e-01 -5.267463e-03 -4.552439e-03 5.251945e-03 9.999804e-01 -3.413835e-03 \
4.570332e-03 3.389843e-03 9.999838e-01
T_02: 5.956621e-02 2.900141e-04 2.577209e-03
S_rect_02: 1.242000e+03 3.750000e+02
R_rect_02: 9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 \
2.827154e-03 9.766976e-04 9.999955e-01
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 \
1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_03: 1.392000e+03 5.120000e+02
K_03: 9.037596e+02 0.000000e+00 6.957519e+02 0.000000e+00 9.019653e+02 2.242509e+02 \
0.000000e+00 0.000000e+00 1.000000e+00
D_03: -3.639558e-01 1.788651e-01 6.029694e-04 -3.922424e-04 -5.382460e-02
R_03: 9.995599e-01 1.699522e-02 -2.431313e-02 -1.704422e-02 9.998531e-01 -1.809756e-03 \
2.427880e-02 2.223358e-03 9.997028e-01
T_03: -4.731050e-01 5.551470e-03 -5.250882e-03
S_rect_03: 1.242000e+03 3.750000e+02
R_rect_03: 9.998321e-01 -7.193136e-03 1.685599e-02 7.232804e-03 9.999712e-01 -2.293585e-03 \
-1.683901e-02 2.415116e-03 9.998553e-01
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 \
1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""
_VELO_TO_CAM_2011_09_26 = """\
calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 \
9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
"""
_IMU_TO_VELO_2011_09_26 = """\
calib_time: 25-May-2012 16:47:16
R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 \
2.024406e-03 1.482454e-02 9.998881e-01
T: -8.086759e-01 3.195559e-01 -7.997231e-01
"""

_TIMESTAMP_RE = re.compile(r'^\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}(\.\d{1,9})?$')


@dataclass(frozen=True)
class OxtsRecord:
    """One OXTS RT3003 GPS/IMU record (a line of ``oxts/data/*.txt``), units as KITTI's.

    Angles in rad, positions in deg (lat, lon) and m (alt), velocities in m/s, accelerations in
    m/s^2 and angular rates in rad/s. ``ax, ay, az`` and ``wx, wy, wz`` are in the vehicle body
    frame (x forward, y left, z up: the IMU frame of ``calib_imu_to_velo.txt``); ``af, al, au``
    and ``wf, wl, wu`` in the same axes levelled to the earth surface. ``yaw`` is the heading,
    0 = east, counter-clockwise positive. The last five fields are integer status codes.
    """

    lat: float
    lon: float
    alt: float
    roll: float
    pitch: float
    yaw: float
    vn: float
    ve: float
    vf: float
    vl: float
    vu: float
    ax: float
    ay: float
    az: float
    af: float
    al: float
    au: float
    wx: float
    wy: float
    wz: float
    wf: float
    wl: float
    wu: float
    pos_accuracy: float
    vel_accuracy: float
    navstat: int
    numsats: int
    posmode: int
    velmode: int
    orimode: int

    def as_array(self) -> np.ndarray:
        """Return the 30 values as a (30,) float64 array in ``OXTS_FIELDS`` order."""
        return np.array([getattr(self, name) for name in OXTS_FIELDS], dtype=np.float64)

    @classmethod
    def from_array(cls, values: 'Sequence[float] | np.ndarray') -> 'OxtsRecord':
        """Build a record from 30 values in ``OXTS_FIELDS`` order.

        Args:
            values: (30,) numbers; the last five (status codes) must be integral.

        Returns:
            The record, with the float fields as Python floats and the codes as ints.

        Raises:
            ConfigError: If there are not 30 values or a status code is not an integer.
        """
        array = np.asarray(values, dtype=np.float64).reshape(-1)
        if array.shape != (len(OXTS_FIELDS),):
            raise ConfigError(f'an OXTS record needs {len(OXTS_FIELDS)} values, got {array.size}')
        codes = array[-len(OXTS_INT_FIELDS):]
        if not np.all(np.isfinite(codes)) or np.any(codes != np.round(codes)):
            raise ConfigError(f'OXTS status codes {OXTS_INT_FIELDS} must be integers: {codes}')
        floats = [float(v) for v in array[:-len(OXTS_INT_FIELDS)]]
        return cls(*floats, *(int(v) for v in codes))

    def format_line(self) -> str:
        """Return the record as one KITTI text line (no newline); floats roundtrip exactly."""
        values = [getattr(self, name) for name in OXTS_FIELDS]
        return ' '.join(repr(float(v)) if name not in OXTS_INT_FIELDS else str(int(v))
                        for name, v in zip(OXTS_FIELDS, values))


def _frozen_array(value: 'np.ndarray', shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.array(value, dtype=np.float64)
    if array.shape != shape:
        raise ConfigError(f'{name} must have shape {shape}, got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ConfigError(f'{name} has non-finite values')
    array.setflags(write=False)
    return array


def _homogeneous(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _rectified_cam2_translation(P_rect_02: np.ndarray) -> np.ndarray:
    # P_rect_02 = K [I | t]; the devkit keeps only t_x = P[0, 3] / fx, but solving K t = P[:, 3]
    # makes K (T_cam2_velo p) equal P_rect_02 R_rect_00 T_cam0_velo p exactly (t_y, t_z ~ mm).
    return np.linalg.solve(P_rect_02[:, :3], P_rect_02[:, 3])


@dataclass(frozen=True)
class KittiCalibration:
    """Calibration of the rectified colour camera 2, the Velodyne and the OXTS IMU.

    ``T_a_b`` maps points in frame b into frame a (``p_a = T_a_b @ p_b``), 4x4 float64 in m.
    Frames: ``velo`` (Velodyne: x forward, y left, z up), ``imu`` (OXTS: x forward, y left,
    z up), ``cam0`` (unrectified reference camera 0), ``cam2`` (rectified colour camera 2:
    x right, y down, z forward; the camera every image of ``image_02`` is in). Arrays are
    read-only copies. Build one with ``from_matrices`` to get the derived fields computed.

    Attributes:
        K: 3x3 intrinsics of the rectified camera 2 (= ``P_rect_02[:, :3]``), pixels.
        P_rect_02: 3x4 projection of rectified camera 0 coordinates into image 2.
        R_rect_00: 3x3 rectifying rotation of camera 0.
        T_cam0_velo: ``calib_velo_to_cam.txt`` R|T: unrectified camera 0 <- Velodyne.
        T_velo_imu: ``calib_imu_to_velo.txt`` R|T: Velodyne <- IMU.
        T_cam2_velo: rectified camera 2 <- Velodyne, ``T_rect2 @ R_rect_00 @ T_cam0_velo``
            where ``T_rect2`` translates by ``K^-1 P_rect_02[:, 3]`` (so that
            ``K (T_cam2_velo p)[:3] == P_rect_02 R_rect_00 T_cam0_velo p``).
        T_cam2_imu: rectified camera 2 <- IMU, ``T_cam2_velo @ T_velo_imu``.
        image_size: (width, height) of the rectified images, from ``S_rect_02``.
    """

    K: np.ndarray
    P_rect_02: np.ndarray
    R_rect_00: np.ndarray
    T_cam0_velo: np.ndarray
    T_velo_imu: np.ndarray
    T_cam2_velo: np.ndarray
    T_cam2_imu: np.ndarray
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        shapes = {'K': (3, 3), 'P_rect_02': (3, 4), 'R_rect_00': (3, 3), 'T_cam0_velo': (4, 4),
                  'T_velo_imu': (4, 4), 'T_cam2_velo': (4, 4), 'T_cam2_imu': (4, 4)}
        for name, shape in shapes.items():
            object.__setattr__(self, name, _frozen_array(getattr(self, name), shape, name))
        width, height = self.image_size
        if int(width) != width or int(height) != height or width <= 0 or height <= 0:
            raise ConfigError(f'image_size must be two positive integers, got {self.image_size}')
        object.__setattr__(self, 'image_size', (int(width), int(height)))
        expected = KittiCalibration._derived(self.P_rect_02, self.R_rect_00, self.T_cam0_velo,
                                             self.T_velo_imu)
        for name, value in zip(('K', 'T_cam2_velo', 'T_cam2_imu'), expected):
            if not np.allclose(getattr(self, name), value, rtol=0.0, atol=1e-9):
                raise ConfigError(f'{name} is inconsistent with P_rect_02, R_rect_00, '
                                  'T_cam0_velo and T_velo_imu; build with from_matrices()')

    @staticmethod
    def _derived(P_rect_02: np.ndarray, R_rect_00: np.ndarray, T_cam0_velo: np.ndarray,
                 T_velo_imu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        K = P_rect_02[:, :3].copy()
        if not (K[1, 0] == 0.0 and K[2, 0] == 0.0 and K[2, 1] == 0.0 and K[2, 2] == 1.0):
            raise ConfigError(f'P_rect_02[:, :3] is not an upper-triangular intrinsics matrix: '
                              f'{K.tolist()}')
        T_rect2 = _homogeneous(np.eye(3), _rectified_cam2_translation(P_rect_02))
        T_cam2_velo = T_rect2 @ _homogeneous(R_rect_00, np.zeros(3)) @ T_cam0_velo
        return K, T_cam2_velo, T_cam2_velo @ T_velo_imu

    @classmethod
    def from_matrices(cls, *, P_rect_02: np.ndarray, R_rect_00: np.ndarray,
                      T_cam0_velo: np.ndarray, T_velo_imu: np.ndarray,
                      image_size: tuple[int, int]) -> 'KittiCalibration':
        """Build a calibration from KITTI's stored matrices, computing K and the compositions.

        Args:
            P_rect_02: 3x4 rectified projection of camera 2.
            R_rect_00: 3x3 rectifying rotation of camera 0.
            T_cam0_velo: 4x4 unrectified camera 0 <- Velodyne.
            T_velo_imu: 4x4 Velodyne <- IMU.
            image_size: (width, height) in pixels.

        Returns:
            The calibration.

        Raises:
            ConfigError: On wrong shapes or a P_rect_02 whose left block is not intrinsics.
        """
        P = _frozen_array(P_rect_02, (3, 4), 'P_rect_02')
        R = _frozen_array(R_rect_00, (3, 3), 'R_rect_00')
        T_cv = _frozen_array(T_cam0_velo, (4, 4), 'T_cam0_velo')
        T_vi = _frozen_array(T_velo_imu, (4, 4), 'T_velo_imu')
        K, T_cam2_velo, T_cam2_imu = cls._derived(P, R, T_cv, T_vi)
        return cls(K=K, P_rect_02=P, R_rect_00=R, T_cam0_velo=T_cv, T_velo_imu=T_vi,
                   T_cam2_velo=T_cam2_velo, T_cam2_imu=T_cam2_imu, image_size=image_size)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KittiCalibration):
            return NotImplemented
        return self.image_size == other.image_size and all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name))
            for f in dataclasses.fields(self) if f.name != 'image_size')


def _parse_calib_text(text: str, path: Path) -> dict[str, str]:
    entries: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, value = line.partition(':')
        key = key.strip()
        if not sep or not key or ' ' in key:
            raise DataError(path, f'line {number}: expected "key: values", got {line[:60]!r}')
        if key in entries:
            raise DataError(path, f'line {number}: duplicate key {key!r}')
        entries[key] = value.strip()
    return entries


def _read_calib_file(path: Path) -> dict[str, str]:
    try:
        text = path.read_text(encoding='ascii')
    except FileNotFoundError:
        raise DataError(path, 'calibration file not found') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f'cannot read calibration file: {exc}') from None
    return _parse_calib_text(text, path)


def _calib_values(entries: dict[str, str], key: str, count: int, path: Path) -> np.ndarray:
    if key not in entries:
        raise DataError(path, f'missing key {key!r}')
    try:
        values = np.array([float(v) for v in entries[key].split()], dtype=np.float64)
    except ValueError:
        raise DataError(path, f'key {key!r}: values are not numbers: {entries[key][:60]!r}') \
            from None
    if values.size != count:
        raise DataError(path, f'key {key!r}: expected {count} values, got {values.size}')
    if not np.all(np.isfinite(values)):
        raise DataError(path, f'key {key!r}: non-finite values')
    return values


def _calibration_from_entries(cam: dict[str, str], velo: dict[str, str], imu: dict[str, str],
                              paths: tuple[Path, Path, Path]) -> KittiCalibration:
    cam_path, velo_path, imu_path = paths
    P_rect_02 = _calib_values(cam, 'P_rect_02', 12, cam_path).reshape(3, 4)
    R_rect_00 = _calib_values(cam, 'R_rect_00', 9, cam_path).reshape(3, 3)
    size = _calib_values(cam, 'S_rect_02', 2, cam_path)
    if np.any(size != np.round(size)) or np.any(size <= 0):
        raise DataError(cam_path, f'key S_rect_02: not a positive integer size: {size}')
    T_cam0_velo = _homogeneous(_calib_values(velo, 'R', 9, velo_path).reshape(3, 3),
                               _calib_values(velo, 'T', 3, velo_path))
    T_velo_imu = _homogeneous(_calib_values(imu, 'R', 9, imu_path).reshape(3, 3),
                              _calib_values(imu, 'T', 3, imu_path))
    try:
        return KittiCalibration.from_matrices(
            P_rect_02=P_rect_02, R_rect_00=R_rect_00, T_cam0_velo=T_cam0_velo,
            T_velo_imu=T_velo_imu, image_size=(int(size[0]), int(size[1])))
    except ConfigError as exc:
        raise DataError(cam_path, str(exc)) from None


def load_calibration(calib_dir: Path) -> KittiCalibration:
    """Read the three KITTI calibration files of a date (or drive) folder.

    Args:
        calib_dir: Folder holding ``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt`` and
            ``calib_imu_to_velo.txt``.

    Returns:
        The calibration of the rectified colour camera 2.

    Raises:
        DataError: Naming the file that is missing, lacks a key, has a malformed line or the
            wrong number of values for a key.
    """
    calib_dir = Path(calib_dir)
    paths = (calib_dir / CAM_TO_CAM, calib_dir / VELO_TO_CAM, calib_dir / IMU_TO_VELO)
    entries = [_read_calib_file(p) for p in paths]
    return _calibration_from_entries(*entries, paths)


def kitti_2011_09_26_calibration() -> KittiCalibration:
    """Return the real calibration of the KITTI raw date 2011_09_26 (stored in this module).

    Returns:
        The same calibration ``load_calibration`` gives for the official 2011_09_26 files.
    """
    paths = (Path('<2011_09_26>') / CAM_TO_CAM, Path('<2011_09_26>') / VELO_TO_CAM,
             Path('<2011_09_26>') / IMU_TO_VELO)
    texts = (_CAM_TO_CAM_2011_09_26, _VELO_TO_CAM_2011_09_26, _IMU_TO_VELO_2011_09_26)
    entries = [_parse_calib_text(text, path) for text, path in zip(texts, paths)]
    return _calibration_from_entries(*entries, paths)


def _format_exact(values: np.ndarray) -> str:
    # KITTI writes '%e' (7 significant digits); more digits only where a value needs them to
    # read back bit for bit, so the real files are reproduced byte for byte.
    parts = []
    for value in np.asarray(values, dtype=np.float64).reshape(-1):
        for digits in range(6, 17):
            text = f'{value:.{digits}e}'
            if float(text) == value:
                break
        parts.append(text)
    return ' '.join(parts)


def _format_kitti(values: np.ndarray) -> str:
    return ' '.join(f'{v:e}' for v in np.asarray(values, dtype=np.float64).reshape(-1))


def _write_entries(path: Path, entries: dict[str, str]) -> None:
    path.write_text(''.join(f'{key}: {value}\n' for key, value in entries.items()),
                    encoding='ascii')


def write_calibration(calib_dir: Path, calib: KittiCalibration) -> None:
    """Write the three KITTI calibration files for ``calib`` (``load_calibration`` reads it back).

    The fields ``calib`` carries (P_rect_02, R_rect_00, S_rect_02, velo->cam R|T, imu->velo
    R|T) roundtrip exactly. The fields it does not model are filled from the real 2011_09_26
    files: unrectified S/K/D/R/T of cameras 0-3, R_rect_01..03, and P_rect_00/01/03 rebuilt
    as ``K [I | t_i]`` with the calibration's K and the real stereo offsets ``t_i``; every
    ``S_rect_xx`` is the calibration's image size.

    Args:
        calib_dir: Folder to write into (created if needed).
        calib: The calibration.
    """
    calib_dir = Path(calib_dir)
    calib_dir.mkdir(parents=True, exist_ok=True)
    where = Path('<2011_09_26>')
    cam = _parse_calib_text(_CAM_TO_CAM_2011_09_26, where)
    velo = _parse_calib_text(_VELO_TO_CAM_2011_09_26, where)
    imu = _parse_calib_text(_IMU_TO_VELO_2011_09_26, where)
    K = calib.K
    size = np.array(calib.image_size, dtype=np.float64)
    for camera in ('00', '01', '03'):
        P_template = _calib_values(cam, f'P_rect_{camera}', 12, where).reshape(3, 4)
        offset = _rectified_cam2_translation(P_template)
        cam[f'P_rect_{camera}'] = _format_kitti(np.hstack([K, (K @ offset)[:, None]]))
    for camera in ('00', '01', '02', '03'):
        cam[f'S_rect_{camera}'] = _format_exact(size)
    cam['R_rect_00'] = _format_exact(calib.R_rect_00)
    cam['P_rect_02'] = _format_exact(calib.P_rect_02)
    velo['R'] = _format_exact(calib.T_cam0_velo[:3, :3])
    velo['T'] = _format_exact(calib.T_cam0_velo[:3, 3])
    imu['R'] = _format_exact(calib.T_velo_imu[:3, :3])
    imu['T'] = _format_exact(calib.T_velo_imu[:3, 3])
    _write_entries(calib_dir / CAM_TO_CAM, cam)
    _write_entries(calib_dir / VELO_TO_CAM, velo)
    _write_entries(calib_dir / IMU_TO_VELO, imu)


def regular_stamps(stamps_ns: np.ndarray, *, tolerance_ns: int = 6_000_000) -> np.ndarray:
    """Return the least-squares evenly spaced stamps through ``stamps_ns``, if they fit.

    The sync OXTS stamps of a KITTI drive are the nearest 100 Hz sample to each frame (see the
    module docstring): the frames' own, steady instants lie within half a sample (5 ms) of
    them (drive 0052: 5.3 ms at most, the OXTS clock jitters too). Where some stamp lies
    further than ``tolerance_ns`` from the fitted line (a dropped frame, a pause), the stamps
    are returned unchanged.

    Args:
        stamps_ns: (N,) int64 increasing stamps, ns.
        tolerance_ns: Largest accepted distance of a stamp from the line, ns.

    Returns:
        (N,) int64 stamps: the fitted line rounded to ns, or ``stamps_ns`` itself.
    """
    stamps = np.asarray(stamps_ns, np.int64)
    if len(stamps) < 3:
        return stamps
    index = np.arange(len(stamps), dtype=np.float64)
    # Relative to the first stamp: ns since the epoch do not fit a float64 fit exactly.
    offsets = (stamps - stamps[0]).astype(np.float64)
    slope, intercept = np.polyfit(index, offsets, 1)
    fitted = np.rint(intercept + slope * index).astype(np.int64) + stamps[0]
    if np.max(np.abs(fitted - stamps)) > tolerance_ns or np.any(np.diff(fitted) <= 0):
        return stamps
    return fitted


def read_timestamps(path: Path) -> np.ndarray:
    """Read a KITTI ``timestamps.txt`` (``2011-09-26 13:02:44.334218817``, UTC, one a line).

    Args:
        path: The file.

    Returns:
        (N,) int64 nanoseconds since the Unix epoch, exact to the nanosecond.

    Raises:
        DataError: If the file is missing or a line is not a timestamp.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding='ascii').splitlines()
    except FileNotFoundError:
        raise DataError(path, 'timestamps file not found') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f'cannot read timestamps: {exc}') from None
    while lines and not lines[-1].strip():
        lines.pop()
    lines = [line.strip() for line in lines]
    for number, line in enumerate(lines, start=1):
        if not _TIMESTAMP_RE.match(line):
            raise DataError(path, f'line {number}: not a timestamp: {line[:40]!r}')
    try:
        stamps = np.array(lines, dtype='datetime64[ns]')
    except ValueError as exc:
        raise DataError(path, f'invalid timestamp: {exc}') from None
    return stamps.astype(np.int64)


def write_timestamps(path: Path, stamps_ns: np.ndarray) -> None:
    """Write nanosecond UTC stamps in KITTI's ``timestamps.txt`` format (9 decimals).

    Args:
        path: The file to write.
        stamps_ns: (N,) integer nanoseconds since the Unix epoch.
    """
    stamps = np.asarray(stamps_ns)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise ConfigError(f'stamps_ns must be a 1-D integer array, got {stamps.dtype} '
                          f'{stamps.shape}')
    text = np.datetime_as_string(stamps.astype(np.int64).astype('datetime64[ns]'), unit='ns')
    Path(path).write_text(''.join(f'{s.replace("T", " ")}\n' for s in text), encoding='ascii')


def read_oxts_file(path: Path) -> OxtsRecord:
    """Read one ``oxts/data/*.txt`` file (one line of 30 values).

    Args:
        path: The file.

    Returns:
        The record.

    Raises:
        DataError: If the file is missing or does not hold exactly 30 numbers.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='ascii')
    except FileNotFoundError:
        raise DataError(path, 'OXTS file not found') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f'cannot read OXTS file: {exc}') from None
    tokens = text.split()
    if len(tokens) != len(OXTS_FIELDS):
        raise DataError(path, f'expected {len(OXTS_FIELDS)} OXTS values, got {len(tokens)}')
    try:
        return OxtsRecord.from_array([float(token) for token in tokens])
    except (ValueError, ConfigError) as exc:
        raise DataError(path, f'bad OXTS values: {exc}') from None


def _sorted_files(folder: Path, pattern: str) -> list[Path]:
    if not folder.is_dir():
        raise DataError(folder, 'folder not found')
    return sorted(folder.glob(pattern))


def read_oxts_dir(oxts_dir: Path) -> tuple[np.ndarray, list[OxtsRecord]]:
    """Read an OXTS folder: ``timestamps.txt`` and ``data/*.txt``.

    Args:
        oxts_dir: The folder (``oxts/`` of a drive, or a synthetic drive's ``oxts_100hz/``).

    Returns:
        (stamps_ns (N,) int64 UTC, N records in file-name order).

    Raises:
        DataError: On a missing or malformed file, or if the counts differ.
    """
    oxts_dir = Path(oxts_dir)
    stamps = read_timestamps(oxts_dir / 'timestamps.txt')
    files = _sorted_files(oxts_dir / 'data', '*.txt')
    if len(files) != stamps.size:
        raise DataError(oxts_dir / 'timestamps.txt',
                        f'{stamps.size} stamps but {len(files)} files in {oxts_dir / "data"}')
    return stamps, [read_oxts_file(path) for path in files]


def write_oxts_dir(oxts_dir: Path, stamps_ns: np.ndarray, records: Sequence[OxtsRecord]) -> None:
    """Write an OXTS folder in the KITTI layout (``read_oxts_dir`` reads it back exactly).

    Args:
        oxts_dir: Folder to create: ``data/%010d.txt``, ``timestamps.txt``, ``dataformat.txt``.
        stamps_ns: (N,) integer UTC nanoseconds.
        records: N records.

    Raises:
        ConfigError: If the counts differ.
    """
    if len(stamps_ns) != len(records):
        raise ConfigError(f'{len(stamps_ns)} stamps for {len(records)} OXTS records')
    oxts_dir = Path(oxts_dir)
    data_dir = oxts_dir / 'data'
    data_dir.mkdir(parents=True, exist_ok=True)
    for index, record in enumerate(records):
        (data_dir / f'{index:010d}.txt').write_text(record.format_line() + '\n',
                                                    encoding='ascii')
    write_timestamps(oxts_dir / 'timestamps.txt', np.asarray(stamps_ns))
    (oxts_dir / 'dataformat.txt').write_text(_OXTS_DATAFORMAT, encoding='ascii')


def oxts_poses(records: Sequence[OxtsRecord]) -> np.ndarray:
    """Return the OXTS poses as the KITTI devkit's ``convertOxtsToPose`` computes them.

    Mercator scale ``s = cos(lat_0)`` from the first record; translation
    ``[s er lon pi/180, s er log(tan((90 + lat) pi/360)), alt]`` with ``er = 6378137`` m;
    rotation ``Rz(yaw) Ry(pitch) Rx(roll)``; every pose is expressed relative to the first.

    Args:
        records: N OXTS records.

    Returns:
        (N, 4, 4) float64 ``T_world_imu``: the world frame is the IMU frame of the first record
        (x forward, y left, z up), so the first pose is the identity.
    """
    if len(records) == 0:
        return np.zeros((0, 4, 4))
    values = np.stack([record.as_array() for record in records])
    lat, lon, alt = values[:, 0], values[:, 1], values[:, 2]
    roll, pitch, yaw = values[:, 3], values[:, 4], values[:, 5]
    scale = math.cos(lat[0] * math.pi / 180.0)
    t = np.stack([scale * EARTH_RADIUS_M * lon * np.pi / 180.0,
                  scale * EARTH_RADIUS_M * np.log(np.tan((90.0 + lat) * np.pi / 360.0)),
                  alt], axis=1)
    R = euler_to_matrix(roll, pitch, yaw)
    # inv(T_0) @ T_i in closed form: subtracting t_0 first keeps the Mercator metres (~1e6)
    # from eating the precision, and makes the first pose exactly the identity.
    R0_T = R[0].T
    poses = np.tile(np.eye(4), (len(records), 1, 1))
    poses[:, :3, :3] = R0_T @ R
    poses[:, :3, 3] = (t - t[0]) @ R0_T.T
    poses[0, :3, :3] = np.eye(3)
    return poses


def oxts_body_velocity(record: OxtsRecord) -> 'tuple[np.ndarray, np.ndarray]':
    """Return the velocity and angular velocity of the OXTS unit in its own (IMU) frame.

    ``vf, vl, vu`` are in the level, heading-aligned frame ("parallel to earth-surface" in
    KITTI's dataformat); rotating them by ``(Ry(pitch) Rx(roll))^T`` gives the body frame,
    which tilts with the car. ``wx, wy, wz`` are already body-frame rates.

    Args:
        record: One OXTS record.

    Returns:
        ``(linear (3,) m/s, angular (3,) rad/s)`` float64 in the IMU frame (x forward, y left,
        z up).
    """
    level_R_body = euler_to_matrix(record.roll, record.pitch, 0.0)
    linear = level_R_body.T @ np.array([record.vf, record.vl, record.vu])
    return linear, np.array([record.wx, record.wy, record.wz])


def feed_oxts(target: object, stamps_ns: Sequence[int], records: Sequence[OxtsRecord]) -> None:
    """Feed OXTS records to an ego-motion integrator or front-end as the bag's topics would.

    Each record gives one IMU sample (the body triads ``wx, wy, wz`` and ``ax, ay, az`` with
    the orientation ``Rz(yaw) Ry(pitch) Rx(roll)``, as the converter's Imu messages carry) and
    one velocity measurement (:func:`oxts_body_velocity`). Poses (pose mode) are the caller's
    to add: they come at the frame rate, the IMU stream may be denser.

    Args:
        target: Anything with ``add_imu`` and ``add_velocity`` like
            :class:`sparse_enhance.core.imu.ImuIntegrator`.
        stamps_ns: Stamp of each record, int ns.
        records: The records.
    """
    for stamp, record in zip(stamps_ns, records):
        target.add_imu(int(stamp), np.array([record.wx, record.wy, record.wz]),
                       np.array([record.ax, record.ay, record.az]),
                       euler_to_quaternion_xyzw(record.roll, record.pitch, record.yaw))
        target.add_velocity(int(stamp), oxts_body_velocity(record)[0])


class KittiDrive:
    """A KITTI raw drive folder (real or synthetic), loaded lazily frame by frame.

    Args:
        drive_dir: The drive folder (``.../2011_09_26_drive_0052_sync``).
        calib_dir: Folder of the calibration files; default: ``drive_dir`` if it holds
            ``calib_cam_to_cam.txt``, else its parent (the official date folder).

    Attributes:
        drive_dir: The drive folder.
        calib: Its calibration.
        num_frames: Number of synced frames (``image_02/data/*.png``).
        camera_stamps_ns: (num_frames,) int64 UTC stamps of image_02.
        velodyne_stamps_ns: (num_frames,) int64 UTC stamps of the scans (forward-facing time).
        oxts_stamps_ns: (num_frames,) int64 UTC stamps of the OXTS records.
        warnings: Fallbacks taken while loading (also logged once).

    Raises:
        DataError: On a missing folder or file, bad calibration, mismatched frame counts or
            file names between image_02, velodyne_points and oxts, or a stamp count that
            differs from the frame count.
    """

    def __init__(self, drive_dir: Path, *, calib_dir: 'Path | None' = None) -> None:
        self.drive_dir = Path(drive_dir)
        if not self.drive_dir.is_dir():
            raise DataError(self.drive_dir, 'drive folder not found')
        if calib_dir is None:
            calib_dir = (self.drive_dir if (self.drive_dir / CAM_TO_CAM).is_file()
                         else self.drive_dir.parent)
        self.calib = load_calibration(Path(calib_dir))
        self.warnings: list[str] = []

        self._image_paths = _sorted_files(self.drive_dir / 'image_02' / 'data', '*.png')
        if not self._image_paths:
            raise DataError(self.drive_dir / 'image_02' / 'data', 'no *.png frames')
        self.num_frames = len(self._image_paths)
        stems = [p.stem for p in self._image_paths]
        self._scan_paths = self._matching_files('velodyne_points', '*.bin', stems)
        self._oxts_paths = self._matching_files('oxts', '*.txt', stems)
        self._oxts_records: 'list[OxtsRecord] | None' = None

        oxts_file = self.drive_dir / 'oxts' / 'timestamps.txt'
        camera_file = self.drive_dir / 'image_02' / 'timestamps.txt'
        velo_dir = self.drive_dir / 'velodyne_points'
        oxts = self._stamps(oxts_file) if oxts_file.is_file() else None
        camera = self._stamps(camera_file) if camera_file.is_file() else None
        velodyne = None
        if (velo_dir / 'timestamps.txt').is_file():
            velodyne = self._stamps(velo_dir / 'timestamps.txt')
        elif (velo_dir / 'timestamps_start.txt').is_file() and \
                (velo_dir / 'timestamps_end.txt').is_file():
            start = self._stamps(velo_dir / 'timestamps_start.txt')
            end = self._stamps(velo_dir / 'timestamps_end.txt')
            velodyne = start + (end - start) // 2
            self._warn(f'{velo_dir / "timestamps.txt"} missing: using the midpoint of '
                       'timestamps_start.txt and timestamps_end.txt')
        if oxts is None and camera is None:
            raise DataError(oxts_file, 'timestamps file not found (and no '
                            f'{camera_file.relative_to(self.drive_dir)} to fall back to)')
        if camera is None:
            camera = regular_stamps(oxts)
            if np.array_equal(camera, oxts):
                self._warn(f'{camera_file} missing: using the OXTS timestamps for the camera '
                           '(not evenly spaced to within 6 ms: kept as they are)')
            else:
                self._warn(f'{camera_file} missing: using the least-squares regular grid '
                           'through the OXTS timestamps for the camera')
        if velodyne is None:
            velodyne = camera
            self._warn(f'{velo_dir / "timestamps.txt"} missing: using the camera timestamps '
                       'for the Velodyne')
        if oxts is None:
            oxts = camera
            self._warn(f'{oxts_file} missing: using the camera timestamps for the OXTS')
        self.camera_stamps_ns: np.ndarray = camera
        self.velodyne_stamps_ns: np.ndarray = velodyne
        self.oxts_stamps_ns: np.ndarray = oxts

    def _warn(self, message: str) -> None:
        self.warnings.append(message)
        _LOG.warning('%s', message)

    def _matching_files(self, sensor: str, pattern: str, stems: list[str]) -> list[Path]:
        folder = self.drive_dir / sensor / 'data'
        files = _sorted_files(folder, pattern)
        if len(files) != len(stems):
            raise DataError(folder, f'{len(files)} {pattern} files but {len(stems)} frames in '
                            'image_02/data')
        mismatch = next((p for p, stem in zip(files, stems) if p.stem != stem), None)
        if mismatch is not None:
            raise DataError(mismatch, 'file name does not match the image_02/data frame names')
        return files

    def _stamps(self, path: Path) -> np.ndarray:
        stamps = read_timestamps(path)
        if stamps.size != self.num_frames:
            raise DataError(path, f'{stamps.size} timestamps for {self.num_frames} frames')
        return stamps

    def __len__(self) -> int:
        return self.num_frames

    @property
    def velocity_model(self) -> str:
        """The ego-motion velocity model that suits this drive's OXTS velocities.

        ``'measured'`` for a synthetic drive (it has a ``ground_truth/`` folder; its OXTS
        velocities are exact), ``'nonholonomic'`` for a real KITTI drive: the OXTS velocity
        carries a steady sideslip the camera does not make (drive 0052: 1.1 deg; see
        ``velocity_model`` in :class:`sparse_enhance.core.imu.ImuIntegrator`).
        """
        return 'measured' if (self.drive_dir / 'ground_truth').is_dir() else 'nonholonomic'

    def _check_index(self, index: int) -> int:
        if not 0 <= index < self.num_frames:
            raise IndexError(f'frame {index} out of range [0, {self.num_frames})')
        return int(index)

    def image_path(self, index: int) -> Path:
        """Return the path of frame ``index``'s image_02 PNG.

        Raises:
            IndexError: If ``index`` is outside ``[0, num_frames)``.
        """
        return self._image_paths[self._check_index(index)]

    def image(self, index: int) -> np.ndarray:
        """Read frame ``index`` of the rectified colour camera 2.

        Returns:
            H x W x 3 uint8 RGB, (W, H) == ``calib.image_size``.

        Raises:
            DataError: If the PNG is unreadable or its size differs from the calibration's.
            IndexError: If ``index`` is outside ``[0, num_frames)``.
        """
        path = self.image_path(index)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DataError(path, 'unreadable image')
        height, width = bgr.shape[:2]
        if (width, height) != self.calib.image_size:
            raise DataError(path, f'image is {width}x{height} but S_rect_02 says '
                            f'{self.calib.image_size[0]}x{self.calib.image_size[1]}')
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def scan(self, index: int) -> np.ndarray:
        """Read the Velodyne sweep of frame ``index``.

        Returns:
            N x 4 float32 (x, y, z in m, reflectance in [0, 1]) in the Velodyne frame.

        Raises:
            DataError: If the .bin file is unreadable or its size is not a multiple of 16 bytes.
            IndexError: If ``index`` is outside ``[0, num_frames)``.
        """
        path = self._scan_paths[self._check_index(index)]
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise DataError(path, f'cannot read scan: {exc}') from None
        if len(raw) % 16:
            raise DataError(path, f'size {len(raw)} bytes is not a multiple of 16 '
                            '(4 float32 per point)')
        return np.frombuffer(raw, dtype='<f4').reshape(-1, 4).astype(np.float32)

    def oxts(self, index: int) -> OxtsRecord:
        """Return the OXTS record of frame ``index``.

        Raises:
            DataError: If an OXTS file is missing or malformed.
            IndexError: If ``index`` is outside ``[0, num_frames)``.
        """
        return self.oxts_records[self._check_index(index)]

    @property
    def oxts_records(self) -> list[OxtsRecord]:
        """All OXTS records of the drive (read on first use; small).

        Raises:
            DataError: If an OXTS file is missing or malformed.
        """
        if self._oxts_records is None:
            self._oxts_records = [read_oxts_file(path) for path in self._oxts_paths]
        return list(self._oxts_records)

    def oxts_poses(self) -> np.ndarray:
        """Return (num_frames, 4, 4) float64 ``T_world_imu`` (see ``oxts_poses``)."""
        return oxts_poses(self.oxts_records)

    def imu_stream(self) -> tuple[np.ndarray, list[OxtsRecord]]:
        """Return the densest OXTS stream: ``oxts_100hz/`` where present, else ``oxts/``.

        A synthetic drive writes its IMU at 100 Hz beside the frame-rate ``oxts/`` (and the
        converter puts that stream on the bag's Imu topic); a real sync drive has ``oxts/``
        only.

        Returns:
            ``(stamps_ns, records)``.

        Raises:
            DataError: If a file of the stream is missing or malformed.
        """
        fast = self.drive_dir / 'oxts_100hz'
        if fast.is_dir():
            return read_oxts_dir(fast)
        return self.oxts_stamps_ns, self.oxts_records
