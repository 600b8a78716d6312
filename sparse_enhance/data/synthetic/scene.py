"""Synthetic KITTI-like drives with the ground truth KITTI lacks (poses, dense depth, motion).

A drive is a procedurally laid out street (asphalt with lane markings, sidewalks, grass,
building façades at varying setbacks, parked cars, street lamps and trees, optionally moving
vehicles), textured with the photographs bundled in scikit-image plus procedural detail. It is
seen by the rectified colour camera 2 and the HDL-64E of KITTI's 2011_09_26 calibration and by
a simulated OXTS RT3003, and written in the KITTI raw layout (``kitti.KittiDrive`` reads it)
plus a ``ground_truth/`` folder, documented in the ``README.md`` written there.

Rendering is vectorised ray casting against analytic primitives (ground plane, yawed boxes,
vertical cylinders, spheres), culled per primitive to the rectangle of rays its bounding box
covers (image rectangle for the camera, beam x azimuth rectangle for the LiDAR). The camera
casts one ray through each pixel centre (which gives the exact depth ground truth) and four
more at (+-1/4, +-1/4) px where primitive, face or ground material change between neighbours
(adaptive supersampling); textures are filtered with trilinear mip-mapping.

Frames (KITTI's): ``imu`` x forward, y left, z up; ``velo`` likewise; ``cam2`` x right, y down,
z forward. The scene lives in a local east-north-up frame ``enu`` whose origin is the ground
point below the IMU at the first frame; ``world`` of the ground truth is the IMU frame of the
first frame (the frame ``kitti.oxts_poses`` expresses poses in).
"""

import dataclasses
import json
import logging
import math
import os
from pathlib import Path
import shutil
import tempfile

import cv2
import numpy as np

from sparse_enhance.core.geometry import euler_to_matrix
from sparse_enhance.data import kitti
from sparse_enhance.errors import ConfigError, DataError

_LOG = logging.getLogger(__name__)

GENERATOR_VERSION = '1.0.0'
GRAVITY_MPS2 = 9.81
_START_STAMP_NS = 1317042000 * 10**9  # 2011-09-26 13:00:00 UTC, the KITTI recording day.
_ORIGIN_LAT_DEG = 49.011
_ORIGIN_LON_DEG = 8.4165
_ORIGIN_ALT_M = 112.0
_IMU_HEIGHT_M = 0.93  # KITTI's OXTS above the road; the Velodyne sits 0.80 m higher (1.73 m).
_PRE_S = 8.0  # The street starts this long (at drive speed) behind the first frame.
_POST_S = 20.0  # ... and ends this long after the last one.
_FINE_DT_S = 1e-3
_SKY, _GROUND = -1, -2
_KIND_BOX, _KIND_CYL, _KIND_SPHERE = 0, 1, 2

# Lateral layout of the street, l in m left of the ego lane centre (right-hand traffic).
_LANE_W = 3.5
_ASPHALT = (-4.25, 7.5)
_CURB_W = 0.25
_SIDEWALK_W = 3.25
_ZONE_ASPHALT, _ZONE_CURB, _ZONE_SIDEWALK, _ZONE_GRASS = 0, 1, 2, 3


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


# ---------------------------------------------------------------------------------------------
# Rotations.

def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _tilt(roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Return (..., 3, 3) ``Ry(pitch) @ Rx(roll)``: body -> level (yaw-only) frame."""
    zero = np.zeros_like(roll)
    return euler_to_matrix(roll, pitch, zero)


# ---------------------------------------------------------------------------------------------
# Trajectory.

class _Trajectory:
    """Smooth planar drive with turns and pitch/roll/height jitter, on a 1 kHz grid.

    Everything is analytic except heading and position, which are integrated on the fine grid
    (trapezoid) so that velocity, angular rate and acceleration are their exact derivatives up
    to O(dt^2).
    """

    def __init__(self, rng: np.random.Generator, duration_s: float, cfg: SynthConfig) -> None:
        low, high = cfg.speed_range_mps
        self.t0 = -_PRE_S
        n = int(round((duration_s + _PRE_S + _POST_S) / _FINE_DT_S)) + 1
        t = self.t0 + np.arange(n) * _FINE_DT_S
        self.t = t
        mid = rng.uniform(low + 0.4 * (high - low), high - 0.4 * (high - low))
        room = min(mid - low, high - mid) * 0.92
        a1 = room * rng.uniform(0.55, 0.8)
        a2 = room - a1
        w1 = 2 * math.pi / rng.uniform(14.0, 24.0)
        w2 = 2 * math.pi / rng.uniform(4.0, 7.0)
        p1, p2 = rng.uniform(0, 2 * math.pi, 2)
        v = mid + a1 * np.sin(w1 * t + p1) + a2 * np.sin(w2 * t + p2)
        dv = a1 * w1 * np.cos(w1 * t + p1) + a2 * w2 * np.cos(w2 * t + p2)
        ddv = -a1 * w1 ** 2 * np.sin(w1 * t + p1) - a2 * w2 ** 2 * np.sin(w2 * t + p2)

        # Curvature: Gaussian bumps (turns), the first soon after the start so that even a
        # short drive turns; amplitude keeps the lateral acceleration below ~3 m/s^2.
        kappa = np.zeros(n)
        centre = rng.uniform(1.5, 4.0)
        while centre < t[-1] + 5:
            width = rng.uniform(1.2, 2.5)
            speed = float(np.interp(centre, t, v))
            amp = rng.choice([-1.0, 1.0]) * min(1.0 / rng.uniform(30.0, 70.0), 3.0 / speed ** 2)
            bump = amp * np.exp(-0.5 * ((t - centre) / width) ** 2)
            kappa += bump
            centre += rng.uniform(6.0, 12.0)
        self.speed = v
        self.yaw_rate = v * kappa
        heading0 = rng.uniform(-math.pi, math.pi)
        i0 = int(round(-self.t0 / _FINE_DT_S))
        yaw = _cumtrapz(self.yaw_rate, _FINE_DT_S)
        yaw += heading0 - yaw[i0]
        x = _cumtrapz(v * np.cos(yaw), _FINE_DT_S)
        y = _cumtrapz(v * np.sin(yaw), _FINE_DT_S)
        self.yaw = yaw
        self.x = x - x[i0]
        self.y = y - y[i0]
        self.accel_xy = np.stack([dv * np.cos(yaw) - v * self.yaw_rate * np.sin(yaw),
                                  dv * np.sin(yaw) + v * self.yaw_rate * np.cos(yaw)], axis=1)

        # Body jitter: road roughness (sinusoids) plus pitch from braking/accelerating.
        def jitter(amp: float, periods: tuple[float, float]) -> tuple[np.ndarray, ...]:
            val = np.zeros(n)
            d1 = np.zeros(n)
            d2 = np.zeros(n)
            for _ in range(3):
                a = amp * rng.uniform(0.3, 1.0) / 3
                w = 2 * math.pi / rng.uniform(*periods)
                p = rng.uniform(0, 2 * math.pi)
                val += a * np.sin(w * t + p)
                d1 += a * w * np.cos(w * t + p)
                d2 -= a * w * w * np.sin(w * t + p)
            return val, d1, d2

        roll, droll, _ = jitter(math.radians(0.6), (0.4, 2.5))
        pitch, dpitch, _ = jitter(math.radians(0.5), (0.4, 2.5))
        squat = 0.004  # rad of pitch per m/s^2 (nose dips when braking: positive pitch).
        pitch = pitch - squat * dv
        dpitch = dpitch - squat * ddv
        z, dz, ddz = jitter(0.012, (0.3, 1.5))
        self.roll, self.pitch = roll, pitch
        self.z = _IMU_HEIGHT_M + z
        self.vz, self.az = dz, ddz
        # Body angular rate of ZYX Euler angles.
        cr, sr = np.cos(roll), np.sin(roll)
        cp, sp = np.cos(pitch), np.sin(pitch)
        self.omega_body = np.stack([
            droll - self.yaw_rate * sp,
            dpitch * cr + self.yaw_rate * sr * cp,
            self.yaw_rate * cr * cp - dpitch * sr], axis=1)
        self.R = euler_to_matrix(roll, pitch, yaw)

    def index(self, time_s: 'np.ndarray | float') -> np.ndarray:
        """Return fine-grid indices of times (s since the first frame; multiples of 1 ms)."""
        return np.round((np.asarray(time_s) - self.t0) / _FINE_DT_S).astype(np.int64)

    def T_enu_imu(self, idx: int) -> np.ndarray:
        """Return the 4x4 pose of the IMU in the ENU scene frame at fine index ``idx``."""
        T = np.eye(4)
        T[:3, :3] = self.R[idx]
        T[:3, 3] = (self.x[idx], self.y[idx], self.z[idx])
        return T

    def path(self, ds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the driven path resampled every ``ds`` m: (s (M,), xy (M, 2), heading (M,))."""
        steps = np.hypot(np.diff(self.x), np.diff(self.y))
        s_fine = np.concatenate([[0.0], np.cumsum(steps)])
        s_fine -= s_fine[self.index(0.0)]
        s = np.arange(s_fine[0], s_fine[-1], ds)
        xy = np.stack([np.interp(s, s_fine, self.x), np.interp(s, s_fine, self.y)], axis=1)
        return s, xy, np.interp(s, s_fine, self.yaw)


def _cumtrapz(values: np.ndarray, dt: float) -> np.ndarray:
    out = np.zeros_like(values)
    out[1:] = np.cumsum(0.5 * (values[1:] + values[:-1]) * dt)
    return out


# ---------------------------------------------------------------------------------------------
# Textures.

@dataclasses.dataclass
class _Material:
    """A repeating texture with its mip pyramid (level 0 first, RGB uint8)."""

    levels: list
    texel_m: float
    reflectance: float


def _gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    return image.astype(np.float32) / 255.0


def _noise(rng: np.random.Generator, shape: tuple[int, int], octaves: int = 5) -> np.ndarray:
    """Return tileable fractal value noise in about [-1, 1], float32 (procedural detail)."""
    height, width = shape
    # Summed at a quarter of the size (the finest octave still has > 3 px per cell), then
    # upsampled once with wrap-around padding so that the result stays tileable.
    h4, w4 = max(8, height // 4), max(8, width // 4)
    small = np.zeros((h4, w4), np.float32)
    amp = 1.0
    for octave in range(octaves):
        cells = 2 ** (octave + 2)
        grid = rng.standard_normal((cells, cells)).astype(np.float32)
        tiled = np.tile(grid, (2, 2))
        up = cv2.resize(tiled, (2 * w4, 2 * h4), interpolation=cv2.INTER_CUBIC)
        small += amp * up[h4 // 2:h4 // 2 + h4, w4 // 2:w4 // 2 + w4]
        amp *= 0.55
    padded = np.pad(small, 2, mode='wrap')
    sy, sx = height / h4, width / w4
    big = cv2.resize(padded, (int(round((w4 + 4) * sx)), int(round((h4 + 4) * sy))),
                     interpolation=cv2.INTER_LINEAR)
    oy, ox = int(round(2 * sy)), int(round(2 * sx))
    return big[oy:oy + height, ox:ox + width] / 2.0


def _tile_to(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    reps = (shape[0] // image.shape[0] + 1, shape[1] // image.shape[1] + 1)
    reps = reps + (1,) * (image.ndim - 2)
    return np.tile(image, reps)[:shape[0], :shape[1]]


def _pyramid(image: np.ndarray) -> list:
    level = np.clip(image, 0.0, 1.0).astype(np.float32)
    levels = [_to_srgb8(level)]
    while min(level.shape[:2]) > 8:
        level = cv2.pyrDown(level)
        levels.append(_to_srgb8(level))
    return levels


def _photos() -> dict:
    from skimage import data as skdata
    names = ('astronaut', 'coffee', 'chelsea', 'rocket', 'immunohistochemistry',
             'hubble_deep_field', 'retina', 'colorwheel', 'camera', 'moon', 'text', 'page',
             'clock', 'coins', 'brick', 'grass', 'gravel')
    photos = {}
    for name in names:
        image = np.asarray(getattr(skdata, name)())
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        photos[name] = np.ascontiguousarray(image[..., :3]).astype(np.float32) / 255.0
    return photos


def _facade(rng: np.random.Generator, photos: dict, texel_m: float) -> np.ndarray:
    """Bake one building façade design (20 m x 20 m, row 0 = top) with windows and shops."""
    size = int(round(20.0 / texel_m))
    brick = _gray(photos['brick'] * 255)
    scale = rng.uniform(0.25, 0.4)
    brick = cv2.resize(brick, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    wall = _tile_to(brick, (size, size))
    colour = rng.choice(np.array([[0.62, 0.33, 0.25], [0.80, 0.72, 0.58], [0.60, 0.60, 0.62],
                                  [0.86, 0.84, 0.80], [0.70, 0.55, 0.40], [0.45, 0.47, 0.52]]))
    contrast = rng.uniform(0.5, 1.0)
    grime = _noise(rng, (size, size))
    base = (0.55 + contrast * (wall - wall.mean()) + 0.08 * grime)[..., None] * colour * 1.3
    image = np.clip(base, 0, 1).astype(np.float32)
    px = 1.0 / texel_m
    floor_h = rng.uniform(2.9, 3.6)
    bays = int(rng.integers(6, 10))
    bay_w = 20.0 / bays
    win_w = bay_w * rng.uniform(0.4, 0.65)
    win_h = floor_h * rng.uniform(0.4, 0.55)
    frame = np.array(rng.choice([[0.92, 0.92, 0.9], [0.25, 0.22, 0.2], [0.55, 0.35, 0.2]]))
    glass_photo = cv2.resize(photos[str(rng.choice(['hubble_deep_field', 'moon', 'coffee']))],
                             (size, size))
    glass = (0.12 + 0.25 * glass_photo * np.array([0.7, 0.8, 1.0])).astype(np.float32)
    posters = ['astronaut', 'coffee', 'chelsea', 'rocket', 'immunohistochemistry', 'retina',
               'colorwheel', 'camera', 'text', 'page', 'clock', 'coins']

    def box(z0: float, z1: float, x0: float, x1: float) -> tuple[slice, slice]:
        return (slice(max(0, int((20.0 - z1) * px)), max(0, int((20.0 - z0) * px))),
                slice(int(x0 * px), int(x1 * px)))

    floors = int(20.0 // floor_h)
    for f in range(1, floors):
        z0 = f * floor_h + 0.9
        for b in range(bays):
            x0 = b * bay_w + (bay_w - win_w) / 2
            outer = box(z0 - 0.08, z0 + win_h + 0.08, x0 - 0.08, x0 + win_w + 0.08)
            image[outer] = frame
            inner = box(z0, z0 + win_h, x0, x0 + win_w)
            image[inner] = glass[inner]
            mid = x0 + win_w / 2
            image[box(z0, z0 + win_h, mid - 0.03, mid + 0.03)] = frame
            image[box(z0 + win_h * 0.6, z0 + win_h * 0.6 + 0.05, x0, x0 + win_w)] = frame
        image[box(f * floor_h - 0.12, f * floor_h, 0, 20.0)] *= 0.8
    # Ground floor: shop windows showing photographs, and doors.
    for b in range(bays):
        x0, x1 = b * bay_w + 0.25, (b + 1) * bay_w - 0.25
        z0, z1 = 0.5, floor_h - 0.5
        if b % 3 == 2:
            image[box(0.0, 2.2, x0 + 0.3, x0 + 1.3)] = frame * 0.6
            continue
        rows, cols = box(z0, z1, x0, x1)
        photo = photos[str(rng.choice(posters))]
        h, w = rows.stop - rows.start, cols.stop - cols.start
        image[box(z0 - 0.1, z1 + 0.1, x0 - 0.1, x1 + 0.1)] = frame
        image[rows, cols] = cv2.resize(photo, (w, h), interpolation=cv2.INTER_AREA)
    return image


_FACADES = 8
_MATERIAL_NAMES = ('asphalt', 'curb', 'sidewalk', 'grass', 'roof', 'car_body',
                   'car_glass', 'tyre', 'metal', 'bark', 'foliage') + tuple(
                       f'facade{i}' for i in range(_FACADES))


def _build_materials(rng: np.random.Generator) -> list:
    """Return the materials, indexed like ``_MATERIAL_NAMES``."""
    photos = _photos()
    materials: list = []

    def add(name: str, image: np.ndarray, texel_m: float, reflectance: float) -> None:
        assert _MATERIAL_NAMES[len(materials)] == name
        materials.append(_Material(_pyramid(image), texel_m, reflectance))

    gravel = _gray(photos['gravel'] * 255)
    grass = _gray(photos['grass'] * 255)
    brick = _gray(photos['brick'] * 255)
    n512 = _noise(rng, (512, 512))
    asphalt = 0.30 + 0.35 * (gravel - gravel.mean()) + 0.04 * n512
    add('asphalt', np.repeat(asphalt[..., None], 3, axis=2) * [1.0, 1.0, 1.04], 0.008, 0.12)
    curb = 0.68 + 0.3 * (gravel - gravel.mean())
    add('curb', np.repeat(curb[..., None], 3, axis=2), 0.004, 0.35)
    paving = 0.58 + 0.45 * (brick - brick.mean()) + 0.05 * n512
    add('sidewalk', paving[..., None] * np.array([1.0, 0.96, 0.9]), 0.006, 0.3)
    lawn = (0.45 + 0.7 * (grass - grass.mean()) + 0.1 * n512)[..., None]
    add('grass', lawn * np.array([0.42, 0.62, 0.24]), 0.005, 0.25)
    roof = 0.35 + 0.4 * (gravel - gravel.mean())
    add('roof', roof[..., None] * np.array([0.9, 0.85, 0.85]), 0.02, 0.15)
    paint = 0.8 + 0.06 * _noise(rng, (256, 512), 4)
    paint[:, 250:254] *= 0.4  # door seam
    paint[:, 360:364] *= 0.4
    paint[180:200, :] *= 0.85  # rocker panel
    add('car_body', np.repeat(paint[..., None], 3, axis=2), 0.01, 0.5)
    sky = cv2.resize(photos['hubble_deep_field'], (512, 256))
    add('car_glass', 0.08 + 0.25 * sky * np.array([0.6, 0.75, 1.0]), 0.01, 0.1)
    tyre = 0.1 + 0.05 * _noise(rng, (128, 128), 4)
    add('tyre', np.repeat(tyre[..., None], 3, axis=2), 0.01, 0.05)
    metal = 0.55 + 0.1 * _noise(rng, (128, 128), 4)
    add('metal', np.repeat(metal[..., None], 3, axis=2) * [0.95, 0.97, 1.0], 0.01, 0.4)
    bark = cv2.resize(gravel, (256, 1024))
    add('bark', (0.3 + 0.5 * (bark - bark.mean()))[..., None] * np.array([0.55, 0.42, 0.3]),
        0.004, 0.2)
    leaves = (0.35 + 0.9 * (grass - grass.mean()) + 0.15 * n512)[..., None]
    add('foliage', leaves * np.array([0.3, 0.55, 0.2]), 0.008, 0.3)
    for i in range(_FACADES):
        add(f'facade{i}', _facade(rng, photos, 0.02), 0.02, 0.3)
    return materials


def _sky_texture(rng: np.random.Generator) -> np.ndarray:
    """Return a 256 x 2048 float32 RGB cloud panorama (columns = azimuth, rows = elevation)."""
    clouds = _noise(rng, (256, 2048), 6)
    cover = np.clip((clouds - 0.1) * 2.5, 0, 1)[..., None]
    return cover.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Scene.

@dataclasses.dataclass
class _Prims:
    """A set of primitives as parallel arrays (P entries); frames: ENU metres."""

    kind: np.ndarray  # (P,) int8: 0 box, 1 vertical cylinder, 2 sphere
    centre: np.ndarray  # (P, 3) float64
    yaw: np.ndarray  # (P,) float64 (boxes)
    half: np.ndarray  # (P, 3) box half extents; cylinder (r, r, half height); sphere (r, r, r)
    mat_side: np.ndarray  # (P,) int32
    mat_top: np.ndarray  # (P,) int32
    tint: np.ndarray  # (P, 3) float32
    uoff: np.ndarray  # (P,) float64 texture offset in m
    vehicle: np.ndarray  # (P,) int32 moving vehicle id, -1 static

    @staticmethod
    def concat(parts: list) -> '_Prims':
        fields = [f.name for f in dataclasses.fields(_Prims)]
        return _Prims(*[np.concatenate([getattr(p, name) for p in parts]) for name in fields])

    def take(self, index: np.ndarray) -> '_Prims':
        fields = [f.name for f in dataclasses.fields(_Prims)]
        return _Prims(*[getattr(self, name)[index] for name in fields])

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def tables(self, origin: np.ndarray) -> dict:
        """Return per-primitive float32 lookup tables for shading, centres relative to origin."""
        key = tuple(origin)
        if getattr(self, '_tables_key', None) != key:
            self._tables = {
                'rel': (self.centre - origin).astype(np.float32),
                'cos': np.cos(self.yaw).astype(np.float32),
                'sin': np.sin(self.yaw).astype(np.float32),
                'half': self.half.astype(np.float32), 'kind': self.kind,
                'mat_top': self.mat_top, 'mat_side': self.mat_side, 'tint': self.tint,
                'uoff': self.uoff.astype(np.float32)}
            self._tables_key = key
        return self._tables

    def corners(self) -> np.ndarray:
        """Return (P, 8, 3) corners of each primitive's (yawed) bounding box."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=np.float64)
        local = signs[None] * self.half[:, None, :]
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        x = c[:, None] * local[..., 0] - s[:, None] * local[..., 1]
        y = s[:, None] * local[..., 0] + c[:, None] * local[..., 1]
        return np.stack([x, y, local[..., 2]], axis=-1) + self.centre[:, None, :]


class _PrimList:
    def __init__(self) -> None:
        self.rows: list = []

    def add(self, kind: int, centre: 'tuple | np.ndarray', yaw: float, half: tuple,
            mat_side: int, mat_top: int, tint: tuple = (1.0, 1.0, 1.0), uoff: float = 0.0,
            vehicle: int = -1) -> None:
        self.rows.append((kind, tuple(centre), yaw, tuple(half), mat_side, mat_top,
                          tuple(tint), uoff, vehicle))

    def build(self) -> _Prims:
        if not self.rows:
            return _Prims(np.zeros(0, np.int8), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)),
                          np.zeros(0, np.int32), np.zeros(0, np.int32),
                          np.zeros((0, 3), np.float32), np.zeros(0), np.zeros(0, np.int32))
        cols = list(zip(*self.rows))
        return _Prims(np.array(cols[0], np.int8), np.array(cols[1], np.float64),
                      np.array(cols[2], np.float64), np.array(cols[3], np.float64),
                      np.array(cols[4], np.int32), np.array(cols[5], np.int32),
                      np.array(cols[6], np.float32), np.array(cols[7], np.float64),
                      np.array(cols[8], np.int32))


def _car_parts(out: _PrimList, mats: dict, xy: np.ndarray, yaw: float, size: tuple,
               colour: tuple, uoff: float, vehicle: int = -1) -> None:
    """Add one car (body, cabin, four wheels) standing on the ground at ``xy``."""
    length, width, height = size
    c, s = math.cos(yaw), math.sin(yaw)

    def at(dx: float, dy: float) -> tuple:
        return xy[0] + c * dx - s * dy, xy[1] + s * dx + c * dy

    body_h = height * 0.5
    x, y = at(0.0, 0.0)
    out.add(_KIND_BOX, (x, y, 0.3 + body_h / 2), yaw, (length / 2, width / 2, body_h / 2),
            mats['car_body'], mats['car_body'], colour, uoff, vehicle)
    cab_h = height - 0.3 - body_h
    x, y = at(-0.1 * length, 0.0)
    out.add(_KIND_BOX, (x, y, 0.3 + body_h + cab_h / 2), yaw,
            (length * 0.27, width / 2 - 0.08, cab_h / 2), mats['car_glass'], mats['car_body'],
            (1.0, 1.0, 1.0), uoff, vehicle)
    for fx in (-0.33, 0.33):
        for fy in (-0.5, 0.5):
            x, y = at(fx * length, fy * (width - 0.25))
            out.add(_KIND_BOX, (x, y, 0.32), yaw, (0.32, 0.12, 0.32), mats['tyre'],
                    mats['tyre'], (1.0, 1.0, 1.0), 0.0, vehicle)


_CAR_COLOURS = np.array([[0.9, 0.9, 0.9], [0.15, 0.15, 0.17], [0.7, 0.1, 0.1], [0.2, 0.3, 0.6],
                         [0.6, 0.6, 0.62], [0.85, 0.75, 0.3], [0.2, 0.45, 0.3]], np.float32)


class _Scene:
    """The static street around a trajectory plus the moving vehicles' motion."""

    def __init__(self, rng: np.random.Generator, traj: _Trajectory, moving: int,
                 duration_s: float, texture_rng: 'np.random.Generator | None' = None) -> None:
        from scipy.spatial import cKDTree
        self.facades = _FACADES
        self.mats = {name: k for k, name in enumerate(_MATERIAL_NAMES)}
        if texture_rng is not None:
            self.materials = _build_materials(texture_rng)
            self.sky = _sky_texture(texture_rng)
        sun_az = rng.uniform(-math.pi, math.pi)
        sun_el = math.radians(rng.uniform(30.0, 60.0))
        self.sun = np.array([math.cos(sun_el) * math.cos(sun_az),
                             math.cos(sun_el) * math.sin(sun_az), math.sin(sun_el)])
        self.path_s, self.path_xy, self.path_yaw = traj.path(0.5)
        self.tree = cKDTree(self.path_xy)
        if texture_rng is not None:
            self._build_layout_map()
        prims = _PrimList()
        mats = self.mats
        s_min, s_max = self.path_s[0], self.path_s[-1]

        def place(s: float, lat: float) -> tuple[np.ndarray, float]:
            x = np.interp(s, self.path_s, self.path_xy[:, 0])
            y = np.interp(s, self.path_s, self.path_xy[:, 1])
            yaw = float(np.interp(s, self.path_s, self.path_yaw))
            return np.array([x - lat * math.sin(yaw), y + lat * math.cos(yaw)]), yaw

        # Buildings on both sides, lot by lot, with gaps (side streets, yards).
        right_walk = _ASPHALT[0] - _CURB_W - _SIDEWALK_W
        left_walk = _ASPHALT[1] + _CURB_W + _SIDEWALK_W
        for side, edge in ((-1.0, right_walk), (1.0, left_walk)):
            s = s_min
            while s < s_max:
                lot = rng.uniform(9.0, 26.0)
                if rng.uniform() < 0.15:
                    s += rng.uniform(8.0, 16.0)
                    continue
                setback = rng.uniform(0.5, 7.0)
                depth = rng.uniform(8.0, 16.0)
                height = rng.uniform(6.0, 19.5)
                lat = edge + side * (setback + depth / 2)
                xy, yaw = place(s + lot / 2, lat)
                facade = mats[f'facade{int(rng.integers(self.facades))}']
                prims.add(_KIND_BOX, (xy[0], xy[1], height / 2), yaw,
                          (lot / 2 - 0.3, depth / 2, height / 2), facade, mats['roof'],
                          tuple(rng.uniform(0.85, 1.1, 3)), rng.uniform(0, 20))
                s += lot
        # Parked cars on both parking strips.
        for lat in (_ASPHALT[0] + 1.25, _ASPHALT[1] - 1.2):
            s = s_min
            while s < s_max:
                s += rng.uniform(5.2, 8.0)
                if rng.uniform() < 0.35:
                    continue
                size = (rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.6))
                xy, yaw = place(s, lat + rng.uniform(-0.15, 0.15))
                flip = math.pi if rng.uniform() < 0.5 else 0.0
                colour = tuple(_CAR_COLOURS[rng.integers(len(_CAR_COLOURS))])
                _car_parts(prims, mats, xy, yaw + flip + rng.uniform(-0.04, 0.04), size,
                           colour, rng.uniform(0, 5))
        # Street lamps at the curb and trees on the sidewalks.
        for lat in (right_walk + 0.5, left_walk - 0.5):
            s = s_min + rng.uniform(0, 20)
            while s < s_max:
                xy, yaw = place(s, lat)
                height = rng.uniform(6.0, 8.0)
                prims.add(_KIND_CYL, (xy[0], xy[1], height / 2), 0.0, (0.09, 0.09, height / 2),
                          mats['metal'], mats['metal'])
                head, _ = place(s, lat + (1.0 if lat < 0 else -1.0))
                prims.add(_KIND_BOX, (head[0], head[1], height - 0.1), yaw, (0.35, 1.1, 0.08),
                          mats['metal'], mats['metal'], (0.8, 0.8, 0.8))
                s += rng.uniform(22.0, 32.0)
        for lat in (right_walk + 1.7, left_walk - 1.7):
            s = s_min + rng.uniform(0, 10)
            while s < s_max:
                s += rng.uniform(9.0, 18.0)
                xy, _ = place(s, lat + rng.uniform(-0.3, 0.3))
                trunk_h = rng.uniform(2.4, 3.6)
                trunk_r = rng.uniform(0.12, 0.22)
                crown = rng.uniform(1.4, 2.6)
                prims.add(_KIND_CYL, (xy[0], xy[1], trunk_h / 2), 0.0,
                          (trunk_r, trunk_r, trunk_h / 2), mats['bark'], mats['bark'],
                          uoff=rng.uniform(0, 5))
                prims.add(_KIND_SPHERE, (xy[0], xy[1], trunk_h + crown * 0.75), 0.0,
                          (crown, crown, crown), mats['foliage'], mats['foliage'],
                          tuple(rng.uniform(0.8, 1.15, 3)), rng.uniform(0, 5))
        static = prims.build()
        self.static = static.take(self._clear_of_path(static))

        # Moving vehicles: followers ahead in the ego lane and oncoming traffic.
        self.vehicles = []
        ego_s = _cumtrapz(traj.speed, _FINE_DT_S)
        ego_s -= ego_s[traj.index(0.0)]
        self._ego_s = ego_s
        self._traj = traj
        for k in range(moving):
            size = (rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.6))
            colour = tuple(_CAR_COLOURS[rng.integers(len(_CAR_COLOURS))])
            if k % 2 == 0:
                gap = rng.uniform(14.0, 35.0)
                amp = rng.uniform(2.0, 6.0)
                period = rng.uniform(6.0, 14.0)
                phase = rng.uniform(0, 2 * math.pi)
                self.vehicles.append({'kind': 'lead', 'gap': gap, 'amp': amp, 'period': period,
                                      'phase': phase, 'lat': 0.0, 'size': size,
                                      'colour': colour})
            else:
                speed = rng.uniform(6.0, 14.0)
                start = rng.uniform(40.0, 40.0 + 12.0 * duration_s)
                self.vehicles.append({'kind': 'oncoming', 'start': start, 'speed': speed,
                                      'lat': _LANE_W, 'size': size, 'colour': colour})

    def _clear_of_path(self, prims: _Prims) -> np.ndarray:
        """Return indices of primitives that keep the driven path (and lanes) free."""
        keep = np.ones(len(prims), bool)
        radius = np.hypot(prims.half[:, 0], prims.half[:, 1])
        for i in range(len(prims)):
            if prims.kind[i] == _KIND_SPHERE:
                continue
            margin = 6.0 if prims.half[i, 2] > 2.5 and prims.kind[i] == _KIND_BOX else 1.3
            near = self.tree.query_ball_point(prims.centre[i, :2], radius[i] + margin)
            if not near:
                continue
            rel = self.path_xy[near] - prims.centre[i, :2]
            c, s = math.cos(prims.yaw[i]), math.sin(prims.yaw[i])
            lx, ly = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
            if prims.kind[i] == _KIND_CYL:
                hit = np.hypot(lx, ly) < prims.half[i, 0] + margin
            else:
                hit = (np.abs(lx) < prims.half[i, 0] + margin) & \
                      (np.abs(ly) < prims.half[i, 1] + margin)
            keep[i] = not hit.any()
        return np.nonzero(keep)[0]

    def _build_layout_map(self) -> None:
        """Tabulate street coordinates (s, l) of the ground on a 0.5 m grid (bilinear later)."""
        res = 0.5
        pad = 90.0
        lo = self.path_xy.min(axis=0) - pad
        hi = self.path_xy.max(axis=0) + pad
        shape = (int((hi[1] - lo[1]) / res) + 1, int((hi[0] - lo[0]) / res) + 1)
        if max(shape) >= 32000:  # cv2.remap's limit on the source size
            raise ConfigError(f'the drive spans {max(hi - lo):.0f} m: too long for one '
                              'street map (at most ~15 km)')
        s_map = np.zeros(shape, np.float32)
        l_map = np.full(shape, 1e4, np.float32)
        tile = 32
        for r0 in range(0, shape[0], tile):
            ys = lo[1] + res * np.arange(r0, min(r0 + tile, shape[0]))
            for c0 in range(0, shape[1], tile):
                xs = lo[0] + res * np.arange(c0, min(c0 + tile, shape[1]))
                centre = (xs.mean(), ys.mean())
                dist, _ = self.tree.query(centre)
                if dist > pad + tile * res:
                    continue
                gx, gy = np.meshgrid(xs, ys)
                pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
                _, idx = self.tree.query(pts)
                rel = pts - self.path_xy[idx]
                yaw = self.path_yaw[idx]
                c, s = np.cos(yaw), np.sin(yaw)
                along = c * rel[:, 0] + s * rel[:, 1]
                lat = -s * rel[:, 0] + c * rel[:, 1]
                s_map[r0:r0 + len(ys), c0:c0 + len(xs)] = (self.path_s[idx] + along).reshape(
                    gx.shape)
                l_map[r0:r0 + len(ys), c0:c0 + len(xs)] = lat.reshape(gx.shape)
        self.map_origin = lo
        self.map_res = res
        self.s_map = s_map
        self.l_map = l_map

    def street_coords(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return street coordinates (s, l) in m of ENU ground points (float32 arrays)."""
        mx = ((x - self.map_origin[0]) / self.map_res).astype(np.float32)
        my = ((y - self.map_origin[1]) / self.map_res).astype(np.float32)
        return _remap_points(self.s_map, mx, my, cv2.BORDER_REPLICATE), \
            _remap_points(self.l_map, mx, my, cv2.BORDER_CONSTANT, 1e4)

    def vehicle_poses(self, time_s: float) -> list:
        """Return [(xy (2,), yaw)] of the moving vehicles at ``time_s`` (s since frame 0)."""
        poses = []
        idx = int(self._traj.index(time_s))
        for v in self.vehicles:
            if v['kind'] == 'lead':
                s = self._ego_s[idx] + v['gap'] + v['amp'] * math.sin(
                    2 * math.pi * time_s / v['period'] + v['phase'])
                flip = 0.0
            else:
                s = v['start'] - v['speed'] * time_s
                flip = math.pi
            x = np.interp(s, self.path_s, self.path_xy[:, 0])
            y = np.interp(s, self.path_s, self.path_xy[:, 1])
            yaw = float(np.interp(s, self.path_s, self.path_yaw))
            lat = v['lat']
            poses.append((np.array([x - lat * math.sin(yaw), y + lat * math.cos(yaw)]),
                          yaw + flip))
        return poses

    def prims_at(self, time_s: float) -> _Prims:
        """Return the static primitives plus the moving vehicles at ``time_s``."""
        if not self.vehicles:
            return self.static
        parts = _PrimList()
        for k, (v, (xy, yaw)) in enumerate(zip(self.vehicles, self.vehicle_poses(time_s))):
            _car_parts(parts, self.mats, xy, yaw, v['size'], v['colour'], 0.0, vehicle=k)
        return _Prims.concat([self.static, parts.build()])


def _remap_points(image: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int,
                  value: float = 0.0) -> np.ndarray:
    """Bilinearly sample ``image`` at N points (cv2.remap needs maps under 32767 wide)."""
    n = mx.shape[0]
    if n == 0:
        return np.zeros((0,) + image.shape[2:], image.dtype)
    cols = 1024
    rows = -(-n // cols)
    mxp = np.zeros(rows * cols, np.float32)
    myp = np.zeros(rows * cols, np.float32)
    mxp[:n] = mx
    myp[:n] = my
    mxp = mxp.reshape(rows, cols)
    myp = myp.reshape(rows, cols)
    out = cv2.remap(image, mxp, myp, cv2.INTER_LINEAR, borderMode=border, borderValue=value)
    return out.reshape((rows * cols,) + image.shape[2:])[:n]


# ---------------------------------------------------------------------------------------------
# Ray casting.

_EPS = 1e-3


def _hit(kind: int, c: np.ndarray, yaw: float, half: np.ndarray, dx: np.ndarray,
         dy: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intersect rays from the origin with one primitive whose centre is ``c`` (rel. origin).

    Returns:
        (t, face): ray parameter (inf on a miss) and face id, arrays shaped like ``dx``.
    """
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        if kind == _KIND_BOX:
            cs, sn = math.cos(yaw), math.sin(yaw)
            lx = cs * dx + sn * dy
            ly = cs * dy - sn * dx
            ox = -(cs * c[0] + sn * c[1])
            oy = -(cs * c[1] - sn * c[0])
            oz = -c[2]
            near = None
            far = None
            faces = None
            for axis, (d, o, h) in enumerate(((lx, ox, half[0]), (ly, oy, half[1]),
                                              (dz, oz, half[2]))):
                inv = np.float32(1.0) / d
                t1 = (np.float32(-h - o)) * inv
                t2 = (np.float32(h - o)) * inv
                tn = np.minimum(t1, t2)
                tf = np.maximum(t1, t2)
                face = np.where(d < 0, np.int8(2 * axis), np.int8(2 * axis + 1))
                if near is None:
                    near, far, faces = tn, tf, face
                else:
                    better = tn > near
                    near = np.where(better, tn, near)
                    faces = np.where(better, face, faces)
                    far = np.minimum(far, tf)
            ok = (near <= far) & (near > _EPS)
            return np.where(ok, near, np.float32(np.inf)), faces
        if kind == _KIND_CYL:
            ox, oy, oz = -c[0], -c[1], -c[2]
            r, hh = half[0], half[2]
            a = dx * dx + dy * dy
            b = 2.0 * (ox * dx + oy * dy)
            cc = ox * ox + oy * oy - r * r
            disc = b * b - 4.0 * a * cc
            ts = (-b - np.sqrt(disc)) / (2.0 * a)
            zs = oz + ts * dz
            side = (disc >= 0) & (ts > _EPS) & (np.abs(zs) <= hh)
            tt = (hh - oz) / dz
            xt, yt = ox + tt * dx, oy + tt * dy
            top = (tt > _EPS) & (xt * xt + yt * yt <= r * r)
            t = np.where(side, ts, np.float32(np.inf))
            use_top = top & (tt < t)
            t = np.where(use_top, tt, t).astype(np.float32)
            return t, use_top.astype(np.int8)
        ox, oy, oz = -c[0], -c[1], -c[2]
        r = half[0]
        a = dx * dx + dy * dy + dz * dz
        b = 2.0 * (ox * dx + oy * dy + oz * dz)
        cc = ox * ox + oy * oy + oz * oz - r * r
        disc = b * b - 4.0 * a * cc
        t = (-b - np.sqrt(disc)) / (2.0 * a)
        ok = (disc >= 0) & (t > _EPS)
        return np.where(ok, t, np.float32(np.inf)).astype(np.float32), np.zeros(t.shape, np.int8)


@dataclasses.dataclass
class _Hits:
    """Nearest hits of a set of rays (arrays of one shape)."""

    t: np.ndarray  # float32 ray parameter, inf = sky
    pid: np.ndarray  # int32 primitive index, -2 ground, -1 sky
    face: np.ndarray  # int8 face id


def _ground(origin_z: float, dz: np.ndarray, far: float) -> _Hits:
    with np.errstate(divide='ignore', invalid='ignore'):
        t = (np.float32(-origin_z) / dz).astype(np.float32)
    d_len_ok = (dz < 0) & (t < far)
    t = np.where(d_len_ok, t, np.float32(np.inf))
    pid = np.where(d_len_ok, np.int32(_GROUND), np.int32(_SKY))
    return _Hits(t, pid, np.zeros(t.shape, np.int8))


def _cast_grid(dirs: tuple, prims: _Prims, rel: np.ndarray, rects: np.ndarray,
               hits: _Hits) -> None:
    """Cast a grid of rays (three H x W planes) against primitives, each within its rectangle.

    Args:
        dirs: (dx, dy, dz) float32 H x W ENU ray directions.
        prims: The primitives.
        rel: (P, 3) primitive centres relative to the ray origin (ENU).
        rects: (M, 5) int rows (primitive, row0, row1, col0, col1).
        hits: Updated in place.
    """
    dx, dy, dz = dirs
    for p, r0, r1, c0, c1 in rects:
        region = (slice(r0, r1), slice(c0, c1))
        t, face = _hit(int(prims.kind[p]), rel[p], float(prims.yaw[p]), prims.half[p],
                       dx[region], dy[region], dz[region])
        best = hits.t[region]
        closer = t < best
        if not closer.any():
            continue
        best[closer] = t[closer]
        hits.pid[region][closer] = p
        hits.face[region][closer] = face[closer]


def _cast_subsamples(dirs: tuple, centre_pid: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                     per_pixel: int, prims: _Prims, rel: np.ndarray, hits: _Hits) -> None:
    """Cast sub-pixel rays against the primitives their pixel's 3x3 centre rays hit.

    A ray inside a pixel can only meet a surface that a neighbouring centre ray meets too
    (unless it is thinner than a pixel, and then no neighbour marks the pixel as an edge).

    Args:
        dirs: (dx, dy, dz) float32 (E * per_pixel,) ray directions, pixel-major.
        centre_pid: H x W primitive index of the centre rays.
        rows: (E,) edge pixel rows.
        cols: (E,) edge pixel columns.
        per_pixel: Sub-rays per edge pixel.
        prims: The primitives.
        rel: (P, 3) primitive centres relative to the ray origin.
        hits: (E * per_pixel,) hits, updated in place.
    """
    dx, dy, dz = dirs
    padded = np.pad(centre_pid, 1, constant_values=_SKY)
    cand = np.stack([padded[rows + 1 + a, cols + 1 + b] for a in (-1, 0, 1) for b in (-1, 0, 1)],
                    axis=1)
    cand.sort(axis=1)
    cand[:, 1:][cand[:, 1:] == cand[:, :-1]] = _SKY
    pixel, slot = np.nonzero(cand >= 0)
    pid = cand[pixel, slot]
    order = np.argsort(pid, kind='stable')
    pid, pixel = pid[order], pixel[order]
    starts = np.flatnonzero(np.diff(pid, prepend=-10))
    ends = np.append(starts[1:], pid.size)
    offsets = np.arange(per_pixel)
    for a, b in zip(starts, ends):
        p = int(pid[a])
        sel = (pixel[a:b, None] * per_pixel + offsets).reshape(-1)
        t, face = _hit(int(prims.kind[p]), rel[p], float(prims.yaw[p]), prims.half[p],
                       dx[sel], dy[sel], dz[sel])
        closer = t < hits.t[sel]
        sel = sel[closer]
        hits.t[sel] = t[closer]
        hits.pid[sel] = p
        hits.face[sel] = face[closer]


def _camera_rects(prims: _Prims, corners_cam: np.ndarray, K: np.ndarray, width: int,
                  height: int) -> np.ndarray:
    """Return (M, 5) (primitive, row0, row1, col0, col1) image rectangles, near-plane clipped."""
    near = 0.05
    z = corners_cam[..., 2]
    edges = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                      if bin(a ^ b).count('1') == 1])
    pa, pb = corners_cam[:, edges[:, 0]], corners_cam[:, edges[:, 1]]
    za, zb = pa[..., 2], pb[..., 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        f = (near - za) / (zb - za)
    crossing = ((za - near) * (zb - near) < 0)
    cross_pts = pa + f[..., None] * (pb - pa)
    pts = np.concatenate([corners_cam, cross_pts], axis=1)
    valid = np.concatenate([z >= near, crossing], axis=1)
    zz = np.where(valid, np.maximum(pts[..., 2], near), 1.0)
    u = K[0, 0] * pts[..., 0] / zz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
    big = 1e9
    umin = np.where(valid, u, big).min(axis=1)
    umax = np.where(valid, u, -big).max(axis=1)
    vmin = np.where(valid, v, big).min(axis=1)
    vmax = np.where(valid, v, -big).max(axis=1)
    any_valid = valid.any(axis=1)
    c0 = np.clip(np.floor(umin) - 1, 0, width).astype(np.int64)
    c1 = np.clip(np.ceil(umax) + 2, 0, width).astype(np.int64)
    r0 = np.clip(np.floor(vmin) - 1, 0, height).astype(np.int64)
    r1 = np.clip(np.ceil(vmax) + 2, 0, height).astype(np.int64)
    keep = any_valid & (c1 > c0) & (r1 > r0)
    idx = np.nonzero(keep)[0]
    return np.stack([idx, r0[idx], r1[idx], c0[idx], c1[idx]], axis=1)


def _lidar_rects(corners_velo: np.ndarray, elevations: np.ndarray, columns: int) -> np.ndarray:
    """Return (M, 5) beam x azimuth-column rectangles (conservative; seam split in two)."""
    centre = corners_velo.mean(axis=1)
    rad = np.linalg.norm(corners_velo[..., :2] - centre[:, None, :2], axis=2).max(axis=1)
    dist = np.hypot(centre[:, 0], centre[:, 1])
    dmin = np.maximum(dist - rad, 1e-3)
    dmax = dist + rad
    zmax = corners_velo[..., 2].max(axis=1)
    zmin = corners_velo[..., 2].min(axis=1)
    el_hi = np.where(zmax > 0, np.arctan2(zmax, dmin), np.arctan2(zmax, dmax))
    el_lo = np.where(zmin < 0, np.arctan2(zmin, dmin), np.arctan2(zmin, dmax))
    inside = dist <= rad
    az_c = np.arctan2(centre[:, 1], centre[:, 0])
    az = np.arctan2(corners_velo[..., 1], corners_velo[..., 0])
    rel = np.angle(np.exp(1j * (az - az_c[:, None])))
    a_lo = az_c + rel.min(axis=1)
    a_hi = az_c + rel.max(axis=1)
    full = inside | (a_hi - a_lo > math.pi)
    # Beams are sorted by decreasing elevation: rows with el in [el_lo, el_hi].
    neg = -elevations
    r0 = np.searchsorted(neg, -el_hi - 1e-4, side='left')
    r1 = np.searchsorted(neg, -el_lo + 1e-4, side='right')
    step = 2 * math.pi / columns
    # Column j looks at azimuth pi - (j + 0.5) step (clockwise spin from behind).
    c0 = np.floor((math.pi - a_hi) / step - 0.5).astype(np.int64) - 1
    c1 = np.ceil((math.pi - a_lo) / step - 0.5).astype(np.int64) + 2
    rects = []
    for p in np.nonzero(r1 > r0)[0]:
        if full[p]:
            rects.append((p, r0[p], r1[p], 0, columns))
            continue
        lo, hi = c0[p], c1[p]
        if lo < 0:
            rects.append((p, r0[p], r1[p], lo + columns, columns))
            lo = 0
        if hi > columns:
            rects.append((p, r0[p], r1[p], 0, hi - columns))
            hi = columns
        rects.append((p, r0[p], r1[p], lo, hi))
    return np.array(rects, np.int64).reshape(-1, 5)


# ---------------------------------------------------------------------------------------------
# Shading.

_FACE_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                         np.float32)
# Texture u per box face (faces +x, -x, +y, -y, top, bottom) as a combination of local x, y.
_FACE_UX = np.array([0, 0, -1, 1, 1, 1], np.float32)
_FACE_UY = np.array([1, -1, 0, 0, 0, 0], np.float32)


def _ground_surface(scene: _Scene, origin: np.ndarray, d: np.ndarray,
                    t: np.ndarray) -> dict:
    """Return street coordinates (s, l in m), zone and material of N ground hits of ``d``."""
    gx = origin[0] + t.astype(np.float64) * d[:, 0]
    gy = origin[1] + t.astype(np.float64) * d[:, 1]
    s, lat = scene.street_coords(gx, gy)
    inner, outer = _ASPHALT
    walk = _CURB_W + _SIDEWALK_W
    bounds = np.array([inner - walk, inner - _CURB_W, inner, outer, outer + _CURB_W,
                       outer + walk], np.float32)
    zones = np.array([_ZONE_GRASS, _ZONE_SIDEWALK, _ZONE_CURB, _ZONE_ASPHALT, _ZONE_CURB,
                      _ZONE_SIDEWALK, _ZONE_GRASS], np.int8)
    zone = zones[np.searchsorted(bounds, lat, side='right')]
    table = np.array([scene.mats['asphalt'], scene.mats['curb'], scene.mats['sidewalk'],
                      scene.mats['grass']], np.int32)
    return {'s': s, 'l': lat, 'zone': zone, 'mat': table[zone]}


def _object_surface(prims: _Prims, origin: np.ndarray, d: np.ndarray, hits: _Hits) -> dict:
    """Return normal (ENU), texture coords u, v (m), material and tint of N primitive hits."""
    tab = prims.tables(origin)
    pid = hits.pid
    face = hits.face
    p = hits.t[:, None] * d - tab['rel'][pid]
    cs, sn = tab['cos'][pid], tab['sin'][pid]
    lx = cs * p[:, 0] + sn * p[:, 1]
    ly = cs * p[:, 1] - sn * p[:, 0]
    lz = p[:, 2]
    half = tab['half'][pid]
    # Box formulas for all, then cylinders and spheres (few samples) overwrite theirs.
    # u runs to the viewer's right on each vertical face so photos are not mirrored.
    uu = _FACE_UX[face] * lx + _FACE_UY[face] * ly
    vv = np.where(face >= 4, ly, lz + half[:, 2])
    nl = _FACE_NORMALS[face]
    kind = tab['kind'][pid]
    other = np.nonzero(kind != _KIND_BOX)[0]
    if other.size:
        ox, oy, oz = lx[other], ly[other], lz[other]
        radius = half[other, 0]
        sphere = kind[other] == _KIND_SPHERE
        top = (face[other] == 1) & ~sphere
        ang = np.arctan2(oy, ox)
        rr = np.maximum(np.hypot(ox, oy), 1e-6)
        n_other = np.stack([ox / rr, oy / rr, np.zeros_like(rr)], axis=1)
        n_other[top] = (0.0, 0.0, 1.0)
        n_other[sphere] = np.stack([ox, oy, oz], axis=1)[sphere] / radius[sphere, None]
        u_other = np.where(top, ox, ang * radius)
        v_other = np.where(top, oy, vv[other])
        v_other = np.where(sphere, np.arcsin(np.clip(oz / radius, -1, 1)) * radius, v_other)
        uu[other] = u_other
        vv[other] = v_other
        nl[other] = n_other
    normal = np.stack([cs * nl[:, 0] - sn * nl[:, 1], sn * nl[:, 0] + cs * nl[:, 1], nl[:, 2]],
                      axis=1)
    is_top = np.where(kind == _KIND_BOX, face == 4, (kind == _KIND_CYL) & (face == 1))
    return {'normal': normal, 'u': uu + tab['uoff'][pid], 'v': vv,
            'mat': np.where(is_top, tab['mat_top'][pid], tab['mat_side'][pid]),
            'tint': tab['tint'][pid]}


def _lane_marking(s: np.ndarray, lat: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Coverage in [0, 1] of the painted lines (box-filtered over the pixel footprint)."""
    def band(x: np.ndarray, half_width: float) -> np.ndarray:
        return np.clip(0.5 + (half_width - np.abs(x)) / np.maximum(footprint, 1e-3), 0, 1)

    edge = np.maximum(band(lat + _LANE_W / 2, 0.075), band(lat - 1.5 * _LANE_W, 0.075))
    phase = np.mod(s, 9.0) - 1.5  # 3 m dashes every 9 m
    dash = band(phase, 1.5)
    centre = band(lat - _LANE_W / 2, 0.06) * dash
    return np.maximum(edge, centre)


def _sample_materials(scene: _Scene, mats: np.ndarray, u: np.ndarray, v: np.ndarray,
                      footprint: np.ndarray) -> np.ndarray:
    """Trilinearly mip-mapped texture colour (N, 3) float32 in [0, 1] at (u, v) metres."""
    n = u.shape[0]
    out = np.zeros((n, 3), np.float32)
    order = np.argsort(mats.astype(np.int16), kind='stable')
    bounds = np.searchsorted(mats[order], np.arange(len(scene.materials) + 1))
    for m, material in enumerate(scene.materials):
        sel = order[bounds[m]:bounds[m + 1]]
        if sel.size == 0:
            continue
        levels = material.levels
        h0, w0 = levels[0].shape[:2]
        x0 = np.mod(u[sel] / material.texel_m, w0)
        y0 = np.mod(-v[sel] / material.texel_m, h0)
        lod = np.log2(np.maximum(footprint[sel] / material.texel_m, 1e-6))
        lod = np.clip(lod, 0, len(levels) - 1.001)
        base = lod.astype(np.int64)
        frac = (lod - base).astype(np.float32)
        colour = np.zeros((sel.size, 3), np.float32)
        for lvl in np.nonzero(np.bincount(base))[0]:
            group = np.nonzero(base == lvl)[0]
            gx, gy, gf = x0[group] + 0.5, y0[group] + 0.5, frac[group, None]
            acc = np.zeros((group.size, 3), np.float32)
            for k, weight in ((lvl, 1.0 - gf), (lvl + 1, gf)):
                tex = levels[k]
                mx = (gx * (tex.shape[1] / w0) - 0.5).astype(np.float32)
                my = (gy * (tex.shape[0] / h0) - 0.5).astype(np.float32)
                acc += weight * _remap_points(tex, mx, my, cv2.BORDER_WRAP)
            colour[group] = acc
        out[sel] = colour
    return out * np.float32(1.0 / 255.0)


def _shade(scene: _Scene, prims: _Prims, origin: np.ndarray, d: np.ndarray, hits: _Hits,
           focal: float) -> tuple[np.ndarray, np.ndarray]:
    """Shade N rays ``d`` (N, 3) with their hits.

    Returns:
        (colour (N, 3) float32 linear RGB in [0, 1], zone (N,) int8 ground zone or -1).
    """
    n = hits.t.shape[0]
    colour = np.zeros((n, 3), np.float32)
    zone = np.full(n, -1, np.int8)
    sun = scene.sun.astype(np.float32)
    gi = np.flatnonzero(hits.pid == _GROUND)
    if gi.size:
        dg, tg = d[gi], hits.t[gi]
        ground = _ground_surface(scene, origin, dg, tg)
        d_len = np.sqrt(np.einsum('ij,ij->i', dg, dg))
        cos = np.abs(dg[:, 2]) / d_len
        # Pixel footprint on the surface; the sqrt keeps grazing ground from blurring away.
        footprint = tg * d_len / focal / np.sqrt(np.maximum(cos, 0.02))
        albedo = _sample_materials(scene, ground['mat'], ground['s'], ground['l'], footprint)
        paint = _lane_marking(ground['s'], ground['l'], footprint)
        paint *= ground['zone'] == _ZONE_ASPHALT
        white = np.array([0.9, 0.9, 0.88], np.float32)
        # Paint keeps some of the asphalt texture underneath (per sample: view-independent).
        albedo = albedo * (1 - paint[:, None]) + white * paint[:, None] * (
            0.75 + 0.8 * albedo.mean(axis=1, keepdims=True))
        light = 0.42 + 0.22 + 0.75 * max(float(sun[2]), 0.0)
        colour[gi] = albedo * np.float32(light)
        zone[gi] = ground['zone']
    oi = np.flatnonzero(hits.pid >= 0)
    if oi.size:
        do = d[oi]
        sub = _Hits(hits.t[oi], hits.pid[oi], hits.face[oi])
        obj = _object_surface(prims, origin, do, sub)
        d_len = np.sqrt(np.einsum('ij,ij->i', do, do))
        cos = np.abs(np.einsum('ij,ij->i', obj['normal'], do)) / d_len
        footprint = sub.t * d_len / focal / np.sqrt(np.maximum(cos, 0.02))
        albedo = _sample_materials(scene, obj['mat'], obj['u'], obj['v'], footprint)
        lambert = np.maximum(obj['normal'] @ sun, 0.0)
        light = 0.42 + 0.22 * (0.5 + 0.5 * obj['normal'][:, 2]) + 0.75 * lambert
        colour[oi] = albedo * obj['tint'] * light[:, None]
    si = np.flatnonzero(hits.pid == _SKY)
    if si.size:
        ds = d[si]
        colour[si] = _sky_colour(scene, ds / np.linalg.norm(ds, axis=1, keepdims=True))
    return colour, zone


def _sky_colour(scene: _Scene, d: np.ndarray) -> np.ndarray:
    el = np.clip(d[:, 2], -1, 1)
    az = np.arctan2(d[:, 1], d[:, 0])
    h = np.sqrt(np.clip(el, 0, 1))[:, None]
    horizon = np.array([0.80, 0.85, 0.90], np.float32)
    zenith = np.array([0.33, 0.52, 0.85], np.float32)
    base = horizon * (1 - h) + zenith * h
    tex = scene.sky
    mx = ((az + math.pi) / (2 * math.pi) * tex.shape[1]).astype(np.float32)
    my = ((1 - np.clip(el, 0, 1) ** 0.6) * (tex.shape[0] - 1)).astype(np.float32)
    cover = _remap_points(tex, mx, my, cv2.BORDER_WRAP).reshape(-1, 1)
    cloud = np.array([0.95, 0.95, 0.96], np.float32)
    return base * (1 - 0.8 * cover) + cloud * 0.8 * cover


def _to_srgb8(colour: np.ndarray) -> np.ndarray:
    return np.clip(colour * 255.0 + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# Sensors.

def _cull(prims: _Prims, origin: np.ndarray, far: float) -> np.ndarray:
    radius = np.linalg.norm(prims.half, axis=1)
    dist = np.linalg.norm(prims.centre - origin, axis=1)
    return np.nonzero(dist - radius < far)[0]


class _Renderer:
    """Camera and LiDAR of one drive (shared intrinsics, extrinsics, ray tables)."""

    def __init__(self, scene: _Scene, calib: kitti.KittiCalibration, cfg: SynthConfig) -> None:
        self.scene = scene
        self.cfg = cfg
        self.K = calib.K
        self.T_imu_cam2 = np.linalg.inv(calib.T_cam2_imu)
        self.T_imu_velo = np.linalg.inv(calib.T_velo_imu)
        u, v = np.meshgrid(np.arange(cfg.width, dtype=np.float64),
                           np.arange(cfg.height, dtype=np.float64))
        Kinv = np.linalg.inv(self.K)
        # Camera rays with unit z: the ray parameter of a hit is its depth.
        self.cam_dirs = np.stack([Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2],
                                  Kinv[1, 1] * v + Kinv[1, 2], np.ones_like(u)], axis=-1)
        upper = np.linspace(2.0, -8.33, 32)
        lower = np.linspace(-8.83, -24.8, 32)
        self.elevations = np.radians(np.concatenate([upper, lower]))
        step = 2 * math.pi / cfg.lidar_columns
        self.azimuths = math.pi - (np.arange(cfg.lidar_columns) + 0.5) * step
        el, az = np.meshgrid(self.elevations, self.azimuths, indexing='ij')
        self.lidar_dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                    np.sin(el)], axis=-1)

    def camera(self, prims: _Prims, T_enu_cam: np.ndarray) -> tuple:
        """Render one frame: (rgb H x W x 3 uint8, depth H x W float32, moving H x W bool)."""
        cfg = self.cfg
        R, origin = T_enu_cam[:3, :3], T_enu_cam[:3, 3]
        near = prims.take(_cull(prims, origin, cfg.camera_far_m))
        rel = near.centre - origin
        corners_cam = (near.corners() - origin) @ R
        rects = _camera_rects(near, corners_cam, self.K, cfg.width, cfg.height)
        d = (self.cam_dirs @ R.T).astype(np.float32)
        planes = (np.ascontiguousarray(d[..., 0]), np.ascontiguousarray(d[..., 1]),
                  np.ascontiguousarray(d[..., 2]))
        hits = _ground(origin[2], planes[2], 4000.0)
        _cast_grid(planes, near, rel, rects, hits)
        flat = _Hits(hits.t.reshape(-1), hits.pid.reshape(-1), hits.face.reshape(-1))
        colour, zone = _shade(self.scene, near, origin, d.reshape(-1, 3), flat, self.K[0, 0])
        # Adaptive supersampling where primitive, face or ground zone changes.
        key = (flat.pid.astype(np.int64) * 16 + np.where(
            flat.pid == _GROUND, zone, flat.face)).reshape(cfg.height, cfg.width)
        edge = np.zeros(key.shape, bool)
        edge[:, 1:] |= key[:, 1:] != key[:, :-1]
        edge[:, :-1] |= key[:, 1:] != key[:, :-1]
        edge[1:, :] |= key[1:, :] != key[:-1, :]
        edge[:-1, :] |= key[1:, :] != key[:-1, :]
        rows, cols = np.nonzero(edge)
        colour = colour.reshape(cfg.height, cfg.width, 3)
        if rows.size:
            offs = np.array([[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]])
            su = (cols[:, None] + offs[None, :, 0]).reshape(-1)
            sv = (rows[:, None] + offs[None, :, 1]).reshape(-1)
            Kinv = np.linalg.inv(self.K)
            dc = np.stack([Kinv[0, 0] * su + Kinv[0, 1] * sv + Kinv[0, 2],
                           Kinv[1, 1] * sv + Kinv[1, 2], np.ones_like(su)], axis=-1)
            ds = (dc @ R.T).astype(np.float32)
            sub_planes = (ds[:, 0].copy(), ds[:, 1].copy(), ds[:, 2].copy())
            sub = _ground(origin[2], sub_planes[2], 4000.0)
            _cast_subsamples(sub_planes, hits.pid, rows, cols, 4, near, rel, sub)
            sub_colour, _ = _shade(self.scene, near, origin, ds, sub, self.K[0, 0])
            sub_mean = sub_colour.reshape(-1, 4, 3).mean(axis=1)
            colour[rows, cols] = 0.2 * colour[rows, cols] + 0.8 * sub_mean
        depth = np.where(np.isfinite(hits.t) & (hits.pid != _SKY), hits.t, 0.0).astype(
            np.float32)
        moving = np.zeros(hits.pid.shape, bool)
        obj = hits.pid >= 0
        moving[obj] = near.vehicle[hits.pid[obj]] >= 0
        return _to_srgb8(colour), depth, moving

    def lidar(self, prims: _Prims, T_enu_velo: np.ndarray, rng: np.random.Generator) -> tuple:
        """Sweep once: (N x 4 float32 points in the velo frame, N int64 beam*cols+col keys)."""
        cfg = self.cfg
        R, origin = T_enu_velo[:3, :3], T_enu_velo[:3, 3]
        near = prims.take(_cull(prims, origin, cfg.lidar_range_m))
        rel = near.centre - origin
        corners_velo = (near.corners() - origin) @ R
        rects = _lidar_rects(corners_velo, self.elevations, cfg.lidar_columns)
        d = (self.lidar_dirs @ R.T).astype(np.float32)
        planes = (np.ascontiguousarray(d[..., 0]), np.ascontiguousarray(d[..., 1]),
                  np.ascontiguousarray(d[..., 2]))
        hits = _ground(origin[2], planes[2], cfg.lidar_range_m)
        _cast_grid(planes, near, rel, rects, hits)
        flat = _Hits(hits.t.reshape(-1), hits.pid.reshape(-1), hits.face.reshape(-1))
        valid = np.isfinite(flat.t) & (flat.t < cfg.lidar_range_m) & (flat.t > 0.9)
        idx = np.nonzero(valid)[0]
        sub = _Hits(flat.t[idx], flat.pid[idx], flat.face[idx])
        dirs = d.reshape(-1, 3)[idx]
        refl_table = np.array([m.reflectance for m in self.scene.materials], np.float32)
        refl = np.zeros(idx.shape, np.float32)
        cos = np.ones(idx.shape, np.float32)
        gi = np.flatnonzero(sub.pid == _GROUND)
        if gi.size:
            ground = _ground_surface(self.scene, origin, dirs[gi], sub.t[gi])
            paint = _lane_marking(ground['s'], ground['l'], np.full(gi.size, 0.02, np.float32))
            paint *= ground['zone'] == _ZONE_ASPHALT
            refl[gi] = refl_table[ground['mat']] * (1 - paint) + 0.85 * paint
            cos[gi] = np.abs(dirs[gi, 2])
        oi = np.flatnonzero(sub.pid >= 0)
        if oi.size:
            obj = _object_surface(near, origin, dirs[oi],
                                  _Hits(sub.t[oi], sub.pid[oi], sub.face[oi]))
            refl[oi] = refl_table[obj['mat']]
            cos[oi] = np.abs(np.einsum('ij,ij->i', obj['normal'], dirs[oi]))
        # Dropouts: weak echoes at grazing incidence, long range and on dark surfaces.
        rng_t = sub.t
        echo = refl * np.sqrt(cos) / (1.0 + (rng_t / 60.0) ** 2)
        keep = rng.uniform(size=echo.shape) < np.clip(echo * 3.3, 0.0, 0.97)
        noisy = rng_t + rng.normal(0.0, cfg.lidar_noise_m, size=rng_t.shape)
        intensity = np.clip(refl * (0.4 + 0.6 * cos) + rng.normal(0, 0.02, refl.shape), 0, 1)
        local = self.lidar_dirs.reshape(-1, 3)[idx]
        pts = np.concatenate([local * noisy[:, None], intensity[:, None]], axis=1)
        return pts[keep].astype(np.float32), idx[keep]


# ---------------------------------------------------------------------------------------------
# OXTS.

def _enu_to_latlon(east: np.ndarray, north: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Invert the devkit's Mercator projection (scale cos(lat0)) around the fixed origin."""
    scale = math.cos(math.radians(_ORIGIN_LAT_DEG))
    er = kitti.EARTH_RADIUS_M
    mx0 = scale * er * math.radians(_ORIGIN_LON_DEG)
    my0 = scale * er * math.log(math.tan(math.pi * (90.0 + _ORIGIN_LAT_DEG) / 360.0))
    lon = np.degrees((mx0 + east) / (scale * er))
    lat = 360.0 / math.pi * np.arctan(np.exp((my0 + north) / (scale * er))) - 90.0
    return lat, lon


def _oxts_records(traj: _Trajectory, idx: np.ndarray, gyro: np.ndarray,
                  accel: np.ndarray, rng: np.random.Generator) -> list:
    """Build OXTS records at fine indices ``idx`` with measured (noisy) ``gyro``/``accel``."""
    lat, lon = _enu_to_latlon(traj.x[idx], traj.y[idx])
    lat[idx == traj.index(0.0)] = _ORIGIN_LAT_DEG
    roll, pitch, yaw = traj.roll[idx], traj.pitch[idx], traj.yaw[idx]
    ve = traj.speed[idx] * np.cos(yaw)
    vn = traj.speed[idx] * np.sin(yaw)
    tilt = _tilt(roll, pitch)
    acc_level = np.einsum('nij,nj->ni', tilt, accel)
    gyro_level = np.einsum('nij,nj->ni', tilt, gyro)
    records = []
    yaw_wrapped = np.angle(np.exp(1j * yaw))
    for k in range(idx.shape[0]):
        values = [lat[k], lon[k], _ORIGIN_ALT_M + traj.z[idx[k]], roll[k], pitch[k],
                  yaw_wrapped[k], vn[k], ve[k], traj.speed[idx[k]], 0.0, traj.vz[idx[k]],
                  *accel[k], *acc_level[k], *gyro[k], *gyro_level[k],
                  0.05 + 0.02 * rng.uniform(), 0.02 + 0.01 * rng.uniform(), 4, 9, 5, 5, 0]
        records.append(kitti.OxtsRecord.from_array(values))
    return records


def _imu_truth(traj: _Trajectory, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the true body angular rate (rad/s) and specific force (m/s^2, with gravity)."""
    acc_world = np.concatenate([traj.accel_xy[idx], traj.az[idx, None]], axis=1)
    acc_world[:, 2] += GRAVITY_MPS2
    f_body = np.einsum('nji,nj->ni', traj.R[idx], acc_world)
    return traj.omega_body[idx], f_body


# ---------------------------------------------------------------------------------------------
# Drive writer.

_GT_README = """\
# Ground truth of a synthetic sparse_enhance drive

Generated by `sparse_enhance.data.synthetic` (see `meta.json` for the seed, version and
parameters). Frame `i` of every folder is the file `%010d` of the KITTI layout next to this
folder; all sensors of frame `i` share the stamp in `image_02/timestamps.txt`.

Frames: `world` = the OXTS/IMU frame of frame 0 (x forward, y left, z up; exactly the frame
`kitti.oxts_poses` expresses poses in); `cam2` = rectified colour camera 2 (x right, y down,
z forward); `velo` = Velodyne. Extrinsics are KITTI 2011_09_26 (the calib_*.txt files).

- `poses_cam2.txt`: one line per frame, the 12 values of the 3x4 `T_world_cam2` row-major
  (KITTI odometry style; p_world = T_world_cam2 p_cam2, metres). Consistency:
  `oxts_poses(records)[i] @ inv(T_cam2_imu) == T_world_cam2[i]` to float precision.
- `depth/%010d.npy`: float32 H x W, z in the cam2 frame (metres) of the surface seen through
  the pixel centre (pixel (u, v) has centre (u, v) in K's convention); 0 where only sky is seen.
  Near the horizon values get large: the ground plane is cast out to 4 km, while objects
  farther than `camera_far_m` (220 m) are not rendered.
- `moving/%010d.png`: uint8 H x W, 255 where the pixel centre sees a moving vehicle, else 0.
- `moving_boxes.json`: per moving vehicle its `size_m` [length, width, height] and per frame
  `T_world_vehicle` (16 values of a row-major 4x4; vehicle frame: x forward, y left, z up,
  origin at the ground centre of the footprint).
- `meta.json`: seed, frames, moving count, generator version, configuration, sun direction,
  IMU biases (true values), geodetic origin.

Sensor models:
- Camera: pinhole K of P_rect_02, one ray per pixel centre plus 4 sub-pixel rays on geometry
  and material edges, trilinear mip-mapped textures, Lambertian sun + sky light.
- LiDAR (`velodyne_points/data/*.bin`, float32 x, y, z, reflectance in the velo frame):
  64 beams (32 from +2.0 to -8.33 deg, 32 from -8.83 to -24.8 deg), `lidar_columns` azimuths
  (column j at azimuth pi - (j + 0.5) 2 pi / columns, so the spin is clockwise starting behind
  the car), points ordered beam by beam (top beam first) then by column. The sweep is
  instantaneous at the frame stamp (no motion distortion: like a motion-compensated sweep).
  Gaussian range noise (sigma `lidar_noise_m`), dropouts from weak echoes, range 0.9 m to
  `lidar_range_m`.
- OXTS (`oxts/` at the frame rate, `oxts_100hz/` at `imu_rate_hz`, both KITTI format; the
  10 Hz records are exactly every 10th 100 Hz record): lat/lon by inverting the devkit Mercator
  projection around the geodetic origin, alt, roll/pitch/yaw, velocities and the `pos/vel
  accuracy` and status fields are the true state; ax..az and wx..wz are the body-frame
  specific force (gravity included, 9.81 m/s^2 up) and angular rate plus a constant bias and
  white noise; af..au and wf..wu are the same measurements rotated into the level frame.
"""


def _write_png(path: Path, image: np.ndarray, compression: int) -> None:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, compression]):
        raise DataError(path, 'cannot write PNG')


def _prepare_out(out_dir: Path, force: bool) -> None:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise DataError(out_dir, 'exists and is not a folder')
        if any(out_dir.iterdir()) and not force:
            raise DataError(out_dir, 'exists and is not empty (use --force to replace it)')


def generate_drive(out_dir: Path, *, frames: int, seed: int, moving: int = 0,
                   progress: bool = True, force: bool = False,
                   config: 'SynthConfig | None' = None, workers: 'int | None' = None) -> Path:
    """Synthesize a KITTI-layout drive with ground truth (atomically: temp folder + rename).

    Args:
        out_dir: The drive folder to create (must be absent or empty unless ``force``).
        frames: Number of frames (>= 2).
        seed: Seed; the same seed, frames, moving and config give byte-identical files.
        moving: Number of moving vehicles (alternately leading in the ego lane and oncoming).
        progress: Show a tqdm progress bar on stderr.
        force: Replace an existing non-empty ``out_dir``.
        config: Sensor and scene parameters (default ``SynthConfig()``).
        workers: Rendering processes (default: 2 where the machine has 2 or more CPUs and
            there are at least 8 frames, else 1); the output does not depend on it.

    Returns:
        ``out_dir``.

    Raises:
        ConfigError: On bad arguments.
        DataError: If ``out_dir`` exists and is not empty (without ``force``) or a write fails.
    """
    cfg = config or SynthConfig()
    cfg.validate()
    if frames < 2:
        raise ConfigError(f'frames must be >= 2, got {frames}')
    if moving < 0:
        raise ConfigError(f'moving must be >= 0, got {moving}')
    out_dir = Path(out_dir)
    _prepare_out(out_dir, force)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{out_dir.name}.tmp-', dir=out_dir.parent))
    try:
        if workers is None:
            workers = min(2, os.cpu_count() or 1) if frames >= 8 else 1
        _generate(tmp, frames, seed, moving, progress, cfg, max(1, int(workers)))
        if out_dir.exists():
            trash = Path(tempfile.mkdtemp(prefix=f'.{out_dir.name}.old-', dir=out_dir.parent))
            out_dir.rename(trash / 'old')
            tmp.rename(out_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _streams(seed: int) -> list:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5)]


def _drive_calibration(cfg: SynthConfig) -> kitti.KittiCalibration:
    calib = kitti.kitti_2011_09_26_calibration()
    if (cfg.width, cfg.height) != calib.image_size:
        # A smaller image is a top-left crop: same K, smaller S_rect_02.
        calib = kitti.KittiCalibration.from_matrices(
            P_rect_02=calib.P_rect_02, R_rect_00=calib.R_rect_00, T_cam0_velo=calib.T_cam0_velo,
            T_velo_imu=calib.T_velo_imu, image_size=(cfg.width, cfg.height))
    return calib


class _FrameWriter:
    """Renders and writes the sensor and ground-truth files of single frames."""

    def __init__(self, root: Path, frames: int, seed: int, moving: int,
                 cfg: SynthConfig) -> None:
        rng_traj, rng_layout, rng_texture, _, _ = _streams(seed)
        duration = (frames - 1) / cfg.frame_rate_hz
        self.traj = _Trajectory(rng_traj, duration, cfg)
        self.scene = _Scene(rng_layout, self.traj, moving, duration, texture_rng=rng_texture)
        self.renderer = _Renderer(self.scene, _drive_calibration(cfg), cfg)
        self.root, self.seed, self.cfg = root, seed, cfg

    def write(self, i: int) -> int:
        """Render frame ``i`` and write its files; return ``i``."""
        time_s = i / self.cfg.frame_rate_hz
        T_enu_imu = self.traj.T_enu_imu(int(self.traj.index(time_s)))
        prims = self.scene.prims_at(time_s)
        rgb, depth, moving_mask = self.renderer.camera(prims, T_enu_imu @ self.renderer.T_imu_cam2)
        frame_rng = np.random.default_rng([self.seed, i, 7])
        points, _ = self.renderer.lidar(prims, T_enu_imu @ self.renderer.T_imu_velo, frame_rng)
        name = f'{i:010d}'
        root, gt = self.root, self.root / 'ground_truth'
        _write_png(root / 'image_02' / 'data' / f'{name}.png', rgb, self.cfg.png_compression)
        points.astype('<f4').tofile(root / 'velodyne_points' / 'data' / f'{name}.bin')
        np.save(gt / 'depth' / f'{name}.npy', depth)
        _write_png(gt / 'moving' / f'{name}.png', moving_mask.astype(np.uint8) * 255, 1)
        return i


_WORKER: 'list[_FrameWriter]' = []


def _worker_init(*args: object) -> None:
    import cv2 as cv
    cv.setNumThreads(1)
    _WORKER.append(_FrameWriter(*args))


def _worker_write(i: int) -> int:
    return _WORKER[0].write(i)


def _render_all(root: Path, frames: int, seed: int, moving: int, cfg: SynthConfig,
                workers: int, progress: bool) -> None:
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=frames, desc='synth', unit='frame', leave=False)
    try:
        if workers <= 1:
            writer = _FrameWriter(root, frames, seed, moving, cfg)
            for i in range(frames):
                writer.write(i)
                if bar is not None:
                    bar.update(1)
            return
        import multiprocessing
        # spawn, not fork: a forked OpenCV thread pool can deadlock the children.
        ctx = multiprocessing.get_context('spawn')
        with ctx.Pool(workers, initializer=_worker_init,
                      initargs=(root, frames, seed, moving, cfg)) as pool:
            for _ in pool.imap_unordered(_worker_write, range(frames)):
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()


def _generate(root: Path, frames: int, seed: int, moving: int, progress: bool,
              cfg: SynthConfig, workers: int) -> None:
    rng_traj, rng_layout, _, rng_imu, rng_misc = _streams(seed)
    period = 1.0 / cfg.frame_rate_hz
    duration = (frames - 1) * period
    traj = _Trajectory(rng_traj, duration, cfg)
    scene = _Scene(rng_layout, traj, moving, duration)  # geometry only: no textures
    calib = _drive_calibration(cfg)

    kitti.write_calibration(root, calib)
    frame_ns = int(round(1e9 * period))
    stamps = _START_STAMP_NS + frame_ns * np.arange(frames, dtype=np.int64)
    ratio = int(round(cfg.imu_rate_hz / cfg.frame_rate_hz))
    imu_count = (frames - 1) * ratio + 1
    imu_ns = _START_STAMP_NS + (frame_ns // ratio) * np.arange(imu_count, dtype=np.int64)
    imu_idx = traj.index(np.arange(imu_count) * (period / ratio))
    gyro_true, acc_true = _imu_truth(traj, imu_idx)
    gyro_bias = rng_imu.normal(0.0, cfg.gyro_bias_rps, 3)
    acc_bias = rng_imu.normal(0.0, cfg.accel_bias_mps2, 3)
    gyro = gyro_true + gyro_bias + rng_imu.normal(0.0, cfg.gyro_noise_rps, gyro_true.shape)
    acc = acc_true + acc_bias + rng_imu.normal(0.0, cfg.accel_noise_mps2, acc_true.shape)
    records = _oxts_records(traj, imu_idx, gyro, acc, rng_misc)
    kitti.write_oxts_dir(root / 'oxts_100hz', imu_ns, records)
    kitti.write_oxts_dir(root / 'oxts', stamps, records[::ratio])

    gt = root / 'ground_truth'
    for sub in ('image_02/data', 'velodyne_points/data'):
        (root / sub).mkdir(parents=True)
    for sub in ('depth', 'moving'):
        (gt / sub).mkdir(parents=True)
    kitti.write_timestamps(root / 'image_02' / 'timestamps.txt', stamps)
    kitti.write_timestamps(root / 'velodyne_points' / 'timestamps.txt', stamps)

    T_imu_cam2 = np.linalg.inv(calib.T_cam2_imu)
    T_world_enu = np.linalg.inv(traj.T_enu_imu(int(traj.index(0.0))))
    poses = []
    boxes = [{'id': k, 'kind': v['kind'], 'size_m': list(v['size']), 'T_world_vehicle': []}
             for k, v in enumerate(scene.vehicles)]
    for i in range(frames):
        time_s = i * period
        poses.append(T_world_enu @ traj.T_enu_imu(int(traj.index(time_s))) @ T_imu_cam2)
        for k, (xy, yaw) in enumerate(scene.vehicle_poses(time_s)):
            T = np.eye(4)
            T[:3, :3] = _rot_z(yaw)
            T[:3, 3] = (xy[0], xy[1], 0.0)
            boxes[k]['T_world_vehicle'].append((T_world_enu @ T).reshape(-1).tolist())
    with open(gt / 'poses_cam2.txt', 'w', encoding='ascii') as f:
        for T in poses:
            f.write(' '.join(repr(float(x)) for x in T[:3].reshape(-1)) + '\n')
    (gt / 'moving_boxes.json').write_text(
        json.dumps({'world': 'imu of frame 0', 'vehicles': boxes}), encoding='ascii')
    meta = {'generator': 'sparse_enhance.data.synthetic', 'version': GENERATOR_VERSION,
            'seed': seed, 'frames': frames, 'moving': moving,
            'config': dataclasses.asdict(cfg), 'sun_direction_enu': scene.sun.tolist(),
            'gyro_bias_rps': gyro_bias.tolist(), 'accel_bias_mps2': acc_bias.tolist(),
            'gravity_mps2': GRAVITY_MPS2,
            'origin': {'lat_deg': _ORIGIN_LAT_DEG, 'lon_deg': _ORIGIN_LON_DEG,
                       'alt_m': _ORIGIN_ALT_M},
            'start_stamp_ns': int(_START_STAMP_NS), 'static_primitives': len(scene.static),
            'image_size': [cfg.width, cfg.height]}
    (gt / 'meta.json').write_text(json.dumps(meta, indent=2) + '\n', encoding='ascii')
    (gt / 'README.md').write_text(_GT_README, encoding='ascii')
    _render_all(root, frames, seed, moving, cfg, workers, progress)


# ---------------------------------------------------------------------------------------------
# Loader.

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
