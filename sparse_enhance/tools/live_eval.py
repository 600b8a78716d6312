"""``sparse-enhance live-eval``: the real enhance_node scored live with an independent publisher.

The check of issues 9 and 10, as a new user would run it: no converter bag is involved.

* **Reader** (this module's own): ``image_02/data/*.png`` through cv2, ``velodyne_points/data/
  *.bin`` as x, y, z, intensity float32, ``oxts/data/*.txt`` (30 numbers a line) and
  ``oxts/timestamps.txt``; only the calibration loader and ``regular_stamps`` come from
  :mod:`sparse_enhance.data.kitti`. Frame ``i`` is stamped ``s0 + i x 100 ms`` exactly, with
  ``s0`` the least-squares regular grid through the OXTS stamps at frame 0 (frame ``i``'s OXTS
  record is taken at frame ``i``'s stamp).
* **Degradations** (this module's own, not :mod:`sparse_enhance.data.degrade`), by
  ``--kernel``: denoise, Gaussian noise sigma 25/255 (``gaussian``, the default) or
  Poisson-Gaussian noise (``poisson``: 0.3 photons per grey level, read noise sigma 5/255;
  sigma 20.7 at grey 128), seeded per frame index; deblur, ``cv2.GaussianBlur`` sigma 2 px,
  kernel ``2 ceil(3 sigma) + 1`` (``gaussian``), a defocus disk of radius 3 px (``disk``) or
  an 11-pixel linear motion blur at 22 degrees (``motion``); SR, the top-left 1240x372 crop
  downscaled 4x with ``cv2.resize`` and the chosen kernel (``cubic``: ``INTER_CUBIC``,
  aliased, the default; ``area``; ``lanczos``; ``linear``), the crop being the clean target.
  Against the training family (:mod:`sparse_enhance.data.degrade`: a Gaussian blur, a third of
  the samples with a 3-9 px motion blur after it; Gaussian noise up to sigma 50, half the
  samples with a signal-dependent part of gain up to 0.03): the disk is a kind it never saw,
  the 11 px motion blur alone is longer than any, and the Poisson-Gaussian noise (gain 0.013,
  read sigma 5) lies inside it.
* **Publisher**: rclpy in a private context with the shipped Fast DDS profile, reliable, paced
  at ``--rate`` camera frames per wall second: rgb8 Image, CameraInfo (K = P_rect_02[:3, :3],
  scaled for the SR input), PointCloud2 (x/y/z/intensity float32, the image's stamp), Imu at
  ``--imu-rate`` Hz (OXTS ``wx, wy, wz`` and ``ax, ay, az`` linearly interpolated between the
  10 Hz records, no orientation: ``orientation_covariance[0] = -1``) and, with ``--velocity
  on``, the OXTS velocity rotated into the body frame as TwistStamped at the IMU rate.
* **Node**: ``enhance_node`` as its own process, ``--params-file config/<task>.yaml``, then the
  ``-p`` overrides (the ROS rule: a ``-p`` before the params file loses), ``diagnostics_period
  0.1`` so that each output is followed by a /diagnostics message naming the network that ran.
* **Scores**: PSNR (uint8, peak 255, whole frame) of the output and of the input (SR: its
  bicubic ``INTER_CUBIC`` upsampling) against the clean frame, and of a classical baseline
  computed in the same run: 3-frame ``fastNlMeansDenoisingColoredMulti`` (denoise), unsharp
  masking (deblur), bicubic (SR).
"""

import argparse
from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Callable, Sequence

import numpy as np

from sparse_enhance.config import PRIOR_TASKS, TASKS
from sparse_enhance.metrics import psnr
from sparse_enhance.tools.demo import wait_until as _wait

HELP = ('Score the real node live over DDS on a KITTI drive with an independent publisher '
        '(own reader and degradations; issues 9, 10).')

#: The degradation kernels of each task (``--kernel``), the first the default.
KERNELS = {'sr': ('cubic', 'area', 'lanczos', 'linear'),
           'deblur': ('gaussian', 'disk', 'motion'),
           'denoise': ('gaussian', 'poisson')}
SR_SCALE = 4
NOISE_SIGMA = 25.0
BLUR_SIGMA = 2.0
#: Defocus disk radius (px), motion blur length (px) and angle (degrees).
DISK_RADIUS = 3.0
MOTION_LENGTH = 11
MOTION_ANGLE = 22.0
#: Poisson-Gaussian noise: photons per grey level, read noise sigma (of 255).
POISSON_PHOTONS = 0.3
READ_NOISE = 5.0
FRAME_PERIOD_NS = 100_000_000
#: fastNlMeansDenoisingColoredMulti: h = hColor, template and search windows. h is the best of
#: 8, 10, 12, 15, 18, 21, 25, 30 on training frames 2, 5, 8 of drive 0052 at sigma 25 (21: 25.44
#: dB, 18: 25.41, 12: 22.80, 10: 22.18; docs/results.md).
NLM_PARAMS = {'h': 21.0, 'hColor': 21.0, 'templateWindowSize': 7, 'searchWindowSize': 21}
#: Unsharp masking ``x + amount (x - G_sigma * x)``: the best of a grid (sigma 1 to 3 px, amount
#: 0.5 to 10) on training frames 0-9 of drive 0052 blurred with sigma 2 (27.24 dB, input 24.29).
UNSHARP_AMOUNT = 8.0
UNSHARP_SIGMA = 1.0
_NS = 1_000_000_000
_TOPIC = '/live_eval'
_FRAME_CAMERA = 'camera_color_left'
_FRAME_VELO = 'velo_link'
_FRAME_IMU = 'imu_link'
# OXTS columns (KITTI dataformat.txt).
_ROLL, _PITCH, _VF, _VL, _VU, _AX, _WX = 3, 4, 8, 9, 10, 11, 17


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``live-eval``."""
    parser.add_argument('drive', type=Path, metavar='DRIVE',
                        help='KITTI raw drive folder (.../2011_09_26_drive_0052_sync)')
    parser.add_argument('--task', choices=TASKS, required=True)
    parser.add_argument('--frames', default=None, metavar='A:B',
                        help='frames t with A <= t < B (default: the whole drive)')
    parser.add_argument('--rate', type=float, default=2.0, metavar='HZ',
                        help='camera frames published per wall-clock second (default 2: slow '
                             'enough that the node drops none on a 2-core machine)')
    parser.add_argument('--velocity', choices=('on', 'off'), default='off',
                        help='also publish the OXTS velocity as TwistStamped (default off: '
                             'Image + PointCloud2 + Imu only)')
    parser.add_argument('--imu-rate', type=float, default=100.0, metavar='HZ',
                        help='Imu (and velocity) messages per second of drive time (default 100)')
    parser.add_argument('--kernel', default=None,
                        choices=sorted({k for ks in KERNELS.values() for k in ks}),
                        help='the degradation: SR downscale ' + '|'.join(KERNELS['sr']) +
                             ' (default cubic: cv2.INTER_CUBIC, aliased), deblur ' +
                             '|'.join(KERNELS['deblur']) + ', denoise ' +
                             '|'.join(KERNELS['denoise']) + ' (default gaussian)')
    parser.add_argument('--weights', default=None,
                        help="the node's weights file (default: the shipped Ours-M weights)")
    parser.add_argument('--params', nargs='+', default=[], metavar='K:=V',
                        help='more node parameters, given with -p after --params-file')
    parser.add_argument('--compare', nargs='+', choices=('single', 'velocity'), default=[],
                        help='extra passes in the same run: single (weights:= the shipped '
                             '<task>_single.pt), velocity (the other --velocity setting)')
    parser.add_argument('--seed', type=int, default=0, help='noise seed (default 0)')
    parser.add_argument('--nlm-h', type=float, default=NLM_PARAMS['h'],
                        help=f"h and hColor of the NLM baseline (default {NLM_PARAMS['h']:g})")
    parser.add_argument('--unsharp', default=f'{UNSHARP_AMOUNT:g}:{UNSHARP_SIGMA:g}',
                        metavar='AMOUNT:SIGMA',
                        help='unsharp masking baseline (default '
                             f'{UNSHARP_AMOUNT:g}:{UNSHARP_SIGMA:g})')
    parser.add_argument('--node-timeout', type=float, default=180.0,
                        help='seconds to wait for the node to come up (default 180)')
    parser.add_argument('--json', type=Path, help='also write the results to this JSON file')


# ---------------------------------------------------------------------- reader
@dataclass
class LiveDrive:
    """A KITTI raw drive as this tool reads it.

    Attributes:
        folder: The drive folder.
        calib_dir: Folder of the calibration files.
        K: 3x3 float64 ``P_rect_02[:3, :3]`` (pixels, the 1242x375 frame).
        image_size: (width, height) of the frames.
        image_paths: ``image_02/data/*.png`` in order.
        scan_paths: ``velodyne_points/data/*.bin``, one per frame.
        oxts: (N, 30) float64 OXTS records, one per frame.
        stamps_ns: (N,) int64 frame stamps: exact 100 ms steps.
        synthetic: Whether the drive has a ``ground_truth/`` folder (exact velocities).
    """

    folder: Path
    calib_dir: Path
    K: np.ndarray
    image_size: tuple[int, int]
    image_paths: list[Path]
    scan_paths: list[Path]
    oxts: np.ndarray
    stamps_ns: np.ndarray
    synthetic: bool


def parse_timestamps(text: str) -> np.ndarray:
    """Parse KITTI ``timestamps.txt`` lines (``2011-09-26 13:02:44.334218817``) to int64 ns."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return np.array([line.replace(' ', 'T') for line in lines],
                    dtype='datetime64[ns]').astype(np.int64)


def frame_stamps(oxts_stamps_ns: np.ndarray) -> np.ndarray:
    """Exact 100 ms steps from the drive's regular grid at frame 0.

    Args:
        oxts_stamps_ns: (N,) int64 OXTS stamps of the frames.

    Returns:
        (N,) int64 ``s0 + i x 100 ms``, ``s0`` the least-squares grid's first stamp
        (:func:`sparse_enhance.data.kitti.regular_stamps`).
    """
    from sparse_enhance.data.kitti import regular_stamps
    start = int(regular_stamps(np.asarray(oxts_stamps_ns, np.int64))[0])
    return start + FRAME_PERIOD_NS * np.arange(len(oxts_stamps_ns), dtype=np.int64)


def read_drive(folder: Path) -> LiveDrive:
    """Read a drive's file lists, OXTS records and calibration (images and scans lazily).

    Raises:
        DataError: A missing folder, mismatched counts, or a malformed OXTS line.
    """
    from sparse_enhance.data.kitti import CAM_TO_CAM, load_calibration
    from sparse_enhance.errors import DataError
    folder = Path(folder)
    calib_dir = folder if (folder / CAM_TO_CAM).is_file() else folder.parent
    calib = load_calibration(calib_dir)
    lists = {}
    for sensor, pattern in (('image_02', '*.png'), ('velodyne_points', '*.bin'),
                            ('oxts', '*.txt')):
        data = folder / sensor / 'data'
        if not data.is_dir():
            raise DataError(data, 'folder not found')
        lists[sensor] = sorted(data.glob(pattern))
    counts = {k: len(v) for k, v in lists.items()}
    if len(set(counts.values())) != 1 or counts['image_02'] == 0:
        raise DataError(folder, f'frame counts differ or are zero: {counts}')
    rows = []
    for path in lists['oxts']:
        values = path.read_text().split()
        if len(values) != 30:
            raise DataError(path, f'expected 30 OXTS values, got {len(values)}')
        rows.append([float(v) for v in values])
    stamps_path = folder / 'oxts' / 'timestamps.txt'
    try:
        oxts_stamps = parse_timestamps(stamps_path.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(stamps_path, f'cannot read the OXTS stamps: {exc}') from None
    if len(oxts_stamps) != counts['oxts']:
        raise DataError(stamps_path, f'{len(oxts_stamps)} stamps for {counts["oxts"]} records')
    return LiveDrive(folder=folder, calib_dir=calib_dir, K=np.array(calib.K, np.float64),
                     image_size=tuple(calib.image_size), image_paths=lists['image_02'],
                     scan_paths=lists['velodyne_points'], oxts=np.array(rows, np.float64),
                     stamps_ns=frame_stamps(oxts_stamps),
                     synthetic=(folder / 'ground_truth').is_dir())


def read_image(path: Path) -> np.ndarray:
    """Read a PNG as (H, W, 3) uint8 RGB (cv2).

    Raises:
        DataError: An unreadable file.
    """
    import cv2

    from sparse_enhance.errors import DataError
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DataError(path, 'unreadable image')
    return np.ascontiguousarray(bgr[..., ::-1])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def imu_series(stamps_ns: np.ndarray, oxts: np.ndarray, rate_hz: float, start_ns: int,
               end_ns: int) -> dict[str, np.ndarray]:
    """Resample the 10 Hz OXTS records to an IMU stream by linear interpolation.

    Args:
        stamps_ns: (N,) int64 stamp of each OXTS record.
        oxts: (N, 30) float64 records.
        rate_hz: Samples per second of drive time.
        start_ns: First sample stamp.
        end_ns: No sample after this stamp.

    Returns:
        ``stamps_ns`` (M,) int64 every 1/rate from ``start_ns``, and (M, 3) float64 ``gyro``
        (wx, wy, wz rad/s), ``accel`` (ax, ay, az m/s^2) and ``velocity`` (m/s): all in the
        IMU body frame (x forward, y left, z up); the velocity is ``vf, vl, vu`` (level frame)
        rotated by ``(Ry(pitch) Rx(roll))^T``, interpolated the same way. Held constant
        outside the records.
    """
    step = int(round(_NS / rate_hz))
    t = np.arange(int(start_ns), int(end_ns) + 1, step, dtype=np.int64)
    rel = (t - stamps_ns[0]).astype(np.float64)
    knots = (np.asarray(stamps_ns) - stamps_ns[0]).astype(np.float64)
    body = np.stack([(_rot_y(r[_PITCH]) @ _rot_x(r[_ROLL])).T @ r[_VF:_VU + 1] for r in oxts])

    def interp(columns: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(rel, knots, columns[:, k]) for k in range(3)], axis=1)
    return {'stamps_ns': t, 'gyro': interp(oxts[:, _WX:_WX + 3]),
            'accel': interp(oxts[:, _AX:_AX + 3]), 'velocity': interp(body)}


# ---------------------------------------------------------------------- degradations
def blur_kernel_size(sigma: float) -> int:
    """Return the Gaussian kernel size ``2 ceil(3 sigma) + 1`` (odd, px)."""
    return 2 * int(math.ceil(3.0 * sigma)) + 1


def add_noise(image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Add Gaussian noise of ``sigma`` (of 255), round and clip to uint8."""
    noisy = image.astype(np.float64) + rng.normal(0.0, sigma, image.shape)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def add_poisson_noise(image: np.ndarray, rng: np.random.Generator,
                      photons: float = POISSON_PHOTONS, read: float = READ_NOISE
                      ) -> np.ndarray:
    """Poisson-Gaussian noise: ``Poisson(photons x) / photons + N(0, read)``, uint8."""
    shot = rng.poisson(image.astype(np.float64) * photons) / photons
    return np.clip(np.rint(shot + rng.normal(0.0, read, image.shape)), 0, 255).astype(np.uint8)


def disk_kernel(radius: float = DISK_RADIUS) -> np.ndarray:
    """Return the defocus disk: each tap its pixel's area inside the circle (about), sum 1."""
    n = 2 * int(math.ceil(radius)) + 1
    y, x = np.mgrid[:n, :n] - n // 2
    kernel = np.clip(radius + 0.5 - np.hypot(x, y), 0.0, 1.0)
    return (kernel / kernel.sum()).astype(np.float32)


def motion_kernel(length: int = MOTION_LENGTH, angle_deg: float = MOTION_ANGLE) -> np.ndarray:
    """Return a linear motion blur: an anti-aliased line of ``length`` px through the centre."""
    import cv2
    kernel = np.zeros((length, length), np.float32)
    c, half = length // 2, (length - 1) / 2
    dx, dy = half * math.cos(math.radians(angle_deg)), half * math.sin(math.radians(angle_deg))
    shift = 8   # sub-pixel end points (cv2.line's fixed point)
    ends = [(int(round((c + sx * dx) * 2 ** shift)), int(round((c - sx * dy) * 2 ** shift)))
            for sx in (-1, 1)]
    cv2.line(kernel, ends[0], ends[1], 1.0, 1, cv2.LINE_AA, shift)
    return kernel / kernel.sum()


def filter_blur(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Convolve with ``kernel`` (``cv2.filter2D``, reflected borders), as the input's type."""
    import cv2
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT_101)


def blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Apply ``cv2.GaussianBlur``: ``sigma`` px in x and y, a ``2 ceil(3 sigma) + 1`` kernel."""
    import cv2
    k = blur_kernel_size(sigma)
    return cv2.GaussianBlur(image, (k, k), sigmaX=sigma, sigmaY=sigma,
                            borderType=cv2.BORDER_REFLECT_101)


def sr_crop(image: np.ndarray, scale: int = SR_SCALE) -> np.ndarray:
    """Top-left crop to multiples of ``scale`` (1242x375 -> 1240x372 for 4): the SR target."""
    h, w = image.shape[:2]
    return np.ascontiguousarray(image[:h - h % scale, :w - w % scale])


def downscale(image: np.ndarray, kernel: str, scale: int = SR_SCALE) -> np.ndarray:
    """Downscale the SR crop ``scale`` times with a cv2 kernel (cubic: INTER_CUBIC, aliased)."""
    import cv2
    flags = {'cubic': cv2.INTER_CUBIC, 'area': cv2.INTER_AREA,
             'lanczos': cv2.INTER_LANCZOS4, 'linear': cv2.INTER_LINEAR}
    h, w = image.shape[:2]
    return cv2.resize(image, (w // scale, h // scale), interpolation=flags[kernel])


def upscale_bicubic(image: np.ndarray, scale: int = SR_SCALE) -> np.ndarray:
    """Bicubic (``cv2.INTER_CUBIC``) upsampling by ``scale``: SR's input reference."""
    import cv2
    h, w = image.shape[:2]
    return cv2.resize(image, (w * scale, h * scale), interpolation=cv2.INTER_CUBIC)


def degrade_frame(task: str, image: np.ndarray, *, index: int, seed: int = 0,
                  kernel: 'str | None' = None) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(input, clean)`` of one frame for a task (this tool's degradations).

    Args:
        task: sr, deblur or denoise.
        image: (H, W, 3) uint8 RGB clean frame.
        index: Frame index (seeds the noise with ``[seed, index]``, so a frame's noise does
            not depend on the frame range).
        seed: Noise seed.
        kernel: One of the task's :data:`KERNELS` (None: its first).

    Returns:
        uint8 input (SR: (H // 4, W // 4, 3)) and the clean target (SR: the crop).
    """
    kernel = kernel or KERNELS[task][0]
    if task == 'denoise':
        rng = np.random.default_rng([seed, index])
        if kernel == 'poisson':
            return add_poisson_noise(image, rng), image
        return add_noise(image, NOISE_SIGMA, rng), image
    if task == 'deblur':
        if kernel == 'disk':
            return filter_blur(image, disk_kernel()), image
        if kernel == 'motion':
            return filter_blur(image, motion_kernel()), image
        return blur(image, BLUR_SIGMA), image
    clean = sr_crop(image)
    return downscale(clean, kernel), clean


def input_reference(task: str, degraded: np.ndarray) -> np.ndarray:
    """Return the input as compared with the clean frame (SR: bicubic upsampling)."""
    return upscale_bicubic(degraded) if task == 'sr' else degraded


def scale_intrinsics(K: np.ndarray, scale: int) -> np.ndarray:
    """Return K of a ``scale``-times downscaled image (``c' = (c + 0.5) / s - 0.5``)."""
    out = np.array(K, np.float64)
    out[0, 0] /= scale
    out[1, 1] /= scale
    out[0, 2] = (out[0, 2] + 0.5) / scale - 0.5
    out[1, 2] = (out[1, 2] + 0.5) / scale - 0.5
    return out


# ---------------------------------------------------------------------- scores
def unsharp_mask(image: np.ndarray, amount: float, sigma: float) -> np.ndarray:
    """Sharpen: ``x + amount (x - G_sigma * x)`` (:func:`blur`'s Gaussian), rounded, uint8."""
    x = image.astype(np.float64)
    sharp = x + amount * (x - blur(image.astype(np.float64), sigma))
    return np.clip(np.rint(sharp), 0, 255).astype(np.uint8)


def nlm_denoise(frames: Sequence[np.ndarray], index: int, h: float = NLM_PARAMS['h']
                ) -> np.ndarray:
    """Denoise with OpenCV's non-local means over frames ``index - 1, index, index + 1``.

    ``fastNlMeansDenoisingColoredMulti`` with ``temporalWindowSize`` 3 (the window shrinks to
    the frame alone at either end of the sequence), ``hColor = h``, template 7, search 21.
    """
    import cv2
    bgr = [np.ascontiguousarray(f[..., ::-1]) for f in frames]
    kwargs = {'h': h, 'hColor': h, 'templateWindowSize': NLM_PARAMS['templateWindowSize'],
              'searchWindowSize': NLM_PARAMS['searchWindowSize']}
    if 0 < index < len(frames) - 1:
        out = cv2.fastNlMeansDenoisingColoredMulti(bgr[index - 1:index + 2], 1, 3, **kwargs)
    else:
        out = cv2.fastNlMeansDenoisingColored(bgr[index], **kwargs)
    return np.ascontiguousarray(out[..., ::-1])


def classical(task: str, inputs: Sequence[np.ndarray], index: int, *,
              nlm_h: float = NLM_PARAMS['h'], unsharp: tuple[float, float] = (
                  UNSHARP_AMOUNT, UNSHARP_SIGMA)) -> np.ndarray:
    """Return the classical baseline's output for frame ``index`` of the degraded frames."""
    if task == 'denoise':
        return nlm_denoise(inputs, index, nlm_h)
    if task == 'deblur':
        return unsharp_mask(inputs[index], *unsharp)
    return upscale_bicubic(inputs[index])


def classical_name(task: str, nlm_h: float, unsharp: tuple[float, float]) -> str:
    """Describe the classical baseline and its parameters."""
    if task == 'denoise':
        return (f'cv2.fastNlMeansDenoisingColoredMulti, frames t-1, t, t+1, h = hColor = '
                f'{nlm_h:g}, template 7, search 21')
    if task == 'deblur':
        return f'unsharp masking, amount {unsharp[0]:g}, Gaussian sigma {unsharp[1]:g} px'
    return 'bicubic upsampling (cv2.INTER_CUBIC)'


def attribute_diagnostics(received: Sequence[tuple[int, int]],
                          diagnostics: Sequence[tuple[int, dict]]) -> dict[int, dict]:
    """Name the node's state after each output from the /diagnostics that followed it.

    Args:
        received: (stamp, receive time ns) of each output, in arrival order.
        diagnostics: (receive time ns, key -> value) of each /diagnostics status.

    Returns:
        stamp -> the values of the last diagnostics received after that output and before
        the next one ({} when none came in between).
    """
    out = {}
    for i, (stamp, recv) in enumerate(received):
        until = received[i + 1][1] if i + 1 < len(received) else math.inf
        inside = [values for t, values in diagnostics if recv <= t < until]
        out[stamp] = inside[-1] if inside else {}
    return out


def summarize(per_frame: Sequence[dict]) -> dict[str, Any]:
    """Return the mean PSNRs over the frames out (those with ``psnr_out``) and the gains."""
    done = [f for f in per_frame if f.get('psnr_out') is not None]
    if not done:
        return {'frames_out': 0}

    def mean(key: str) -> float:
        return float(np.mean([f[key] for f in done]))
    out = {'frames_out': len(done), 'psnr_out': mean('psnr_out'), 'psnr_in': mean('psnr_in'),
           'psnr_classical': mean('psnr_classical')}
    out['gain'] = out['psnr_out'] - out['psnr_in']
    out['vs_classical'] = out['psnr_out'] - out['psnr_classical']
    lat = [f['latency_ms'] for f in done if f.get('latency_ms') is not None]
    if lat:
        out['latency_p50_ms'] = float(np.median(lat))
        out['latency_max_ms'] = float(np.max(lat))
    return out


# ---------------------------------------------------------------------- messages
def _header(stamp_ns: int, frame_id: str) -> Any:
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header
    return Header(stamp=Time(sec=int(stamp_ns // _NS), nanosec=int(stamp_ns % _NS)),
                  frame_id=frame_id)


def image_message(rgb: np.ndarray, stamp_ns: int) -> Any:
    """Build an rgb8 ``sensor_msgs/Image`` of an (H, W, 3) uint8 array."""
    from sensor_msgs.msg import Image
    h, w = rgb.shape[:2]
    return Image(header=_header(stamp_ns, _FRAME_CAMERA), height=h, width=w, encoding='rgb8',
                 is_bigendian=0, step=3 * w, data=np.ascontiguousarray(rgb).tobytes())


def image_array(msg: Any) -> np.ndarray:
    """Return the (H, W, 3) uint8 pixels of an rgb8 Image (its step may pad the rows)."""
    rows = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.step)
    return rows[:, :3 * msg.width].reshape(msg.height, msg.width, 3).copy()


def cloud_message(raw: bytes, stamp_ns: int) -> Any:
    """Build a PointCloud2 of a KITTI ``.bin`` (x, y, z, intensity float32, 16 B a point)."""
    from sensor_msgs.msg import PointCloud2, PointField
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate(('x', 'y', 'z', 'intensity'))]
    n = len(raw) // 16
    return PointCloud2(header=_header(stamp_ns, _FRAME_VELO), height=1, width=n, fields=fields,
                       is_bigendian=False, point_step=16, row_step=16 * n, data=raw[:16 * n],
                       is_dense=True)


def imu_message(stamp_ns: int, gyro: np.ndarray, accel: np.ndarray) -> Any:
    """Build an Imu of rates and specific force, no orientation (covariance[0] = -1)."""
    from geometry_msgs.msg import Vector3
    from sensor_msgs.msg import Imu
    msg = Imu(header=_header(stamp_ns, _FRAME_IMU))
    msg.orientation.w = 0.0
    cov = np.zeros(9)
    cov[0] = -1.0
    msg.orientation_covariance = cov
    msg.angular_velocity = Vector3(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2]))
    msg.linear_acceleration = Vector3(x=float(accel[0]), y=float(accel[1]), z=float(accel[2]))
    return msg


def twist_message(stamp_ns: int, linear: np.ndarray, angular: np.ndarray) -> Any:
    """Build a TwistStamped in the IMU frame."""
    from geometry_msgs.msg import TwistStamped, Vector3
    msg = TwistStamped(header=_header(stamp_ns, _FRAME_IMU))
    msg.twist.linear = Vector3(x=float(linear[0]), y=float(linear[1]), z=float(linear[2]))
    msg.twist.angular = Vector3(x=float(angular[0]), y=float(angular[1]), z=float(angular[2]))
    return msg


def camera_info_message(K: np.ndarray, size: tuple[int, int], stamp_ns: int) -> Any:
    """Build the CameraInfo of a rectified image: K, P = [K | 0], R = I, D = 0."""
    from sensor_msgs.msg import CameraInfo
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraInfo(header=_header(stamp_ns, _FRAME_CAMERA), width=int(size[0]),
                      height=int(size[1]), distortion_model='plumb_bob', d=[0.0] * 5,
                      k=K.ravel().tolist(), r=np.eye(3).ravel().tolist(),
                      p=P.ravel().tolist())


# ---------------------------------------------------------------------- one pass
@dataclass
class Frame:
    """One frame to play: its index, stamp, degraded input, clean target, and LiDAR sweep."""

    index: int
    stamp_ns: int
    degraded: np.ndarray
    clean: np.ndarray
    scan: bytes


def topics(task: str) -> dict[str, str]:
    """Map the node's relative names to this tool's topic names (the ``-r`` remaps)."""
    image = f'{_TOPIC}/image_{task}_input'
    return {'image': image, 'camera_info': f'{image}/camera_info',
            'points': f'{_TOPIC}/points', 'imu': f'{_TOPIC}/imu',
            'velocity': f'{_TOPIC}/velocity', 'odometry': f'{_TOPIC}/odometry',
            'image_enhanced': f'{_TOPIC}/image_{task}_enhanced',
            'camera_info_enhanced': f'{_TOPIC}/image_{task}_enhanced/camera_info'}


def node_command(task: str, drive: LiveDrive, params: Sequence[str]) -> list[str]:
    """Return enhance_node's argv: ``--params-file config/<task>.yaml``, ``-p``, ``-r``.

    Args:
        task: sr, deblur or denoise.
        drive: The drive (its calibration folder; a synthetic drive's exact velocities).
        params: ``K:=V`` overrides, after the params file (so they win).
    """
    config = Path(__file__).resolve().parents[2] / 'config' / f'{task}.yaml'
    args = [sys.executable, '-m', 'sparse_enhance.ros.node', '--ros-args',
            '--params-file', str(config), '-p', f'task:={task}',
            '-p', f'calibration:={drive.calib_dir}', '-p', 'diagnostics_period:=0.1']
    if drive.synthetic:
        args += ['-p', 'velocity_model:=measured']
    for p in params:
        args += ['-p', p]
    for name, topic in topics(task).items():
        args += ['-r', f'{name}:={topic}']
    return args


class _Graph:
    """This process's DDS side: the input publishers, the output and /diagnostics listeners."""

    def __init__(self, task: str, velocity: bool) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, Image, Imu, PointCloud2

        from sparse_enhance.ros.rosutil import NodeSpinner
        names = topics(task)
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node('sparse_enhance_live_eval', context=self.context)

        def qos(depth: int) -> Any:
            return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        make = self.node.create_publisher
        self.publishers = {'image': make(Image, names['image'], qos(10)),
                           'camera_info': make(CameraInfo, names['camera_info'], qos(10)),
                           'points': make(PointCloud2, names['points'], qos(10)),
                           'imu': make(Imu, names['imu'], qos(200))}
        if velocity:
            self.publishers['velocity'] = make(TwistStamped, names['velocity'], qos(200))
        self.out_topic = names['image_enhanced']
        self.outputs: dict[int, np.ndarray] = {}
        self.received: list[tuple[int, int]] = []
        self.diagnostics: list[tuple[int, dict]] = []
        self.lock = threading.Lock()
        self.node.create_subscription(Image, self.out_topic, self._on_output, qos(50))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      qos(50))
        self._spinner = NodeSpinner(self.node, self.context)

    def _on_output(self, msg: Any) -> None:
        now = time.monotonic_ns()
        stamp = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
        image = image_array(msg)
        with self.lock:
            self.outputs.setdefault(stamp, image)
            self.received.append((stamp, now))

    def _on_diagnostics(self, msg: Any) -> None:
        now = time.monotonic_ns()
        for status in msg.status:
            if status.name.endswith(': enhancement'):
                with self.lock:
                    self.diagnostics.append((now, {kv.key: kv.value for kv in status.values}))

    def ready(self) -> bool:
        """Whether the node's output is up and every input publisher is matched."""
        return (self.node.count_publishers(self.out_topic) > 0
                and all(p.get_subscription_count() > 0 for p in self.publishers.values()))

    def close(self) -> None:
        self._spinner.close()


def schedule(frames: Sequence[Frame], drive: LiveDrive, task: str, *, imu_rate: float,
             velocity: bool) -> list[tuple[int, int, str, Any]]:
    """List every message to publish in stamp order: (stamp_ns, order, key, message).

    At one stamp the IMU (and velocity) come first, then the sweep, the camera_info and the
    image. The IMU covers the frames' stamps and half a frame period past the last.
    """
    K = drive.K if task != 'sr' else scale_intrinsics(drive.K, SR_SCALE)
    out = []
    for f in frames:
        size = (f.degraded.shape[1], f.degraded.shape[0])
        out += [(f.stamp_ns, 2, 'points', cloud_message(f.scan, f.stamp_ns)),
                (f.stamp_ns, 3, 'camera_info', camera_info_message(K, size, f.stamp_ns)),
                (f.stamp_ns, 4, 'image', image_message(f.degraded, f.stamp_ns))]
    series = imu_series(drive.stamps_ns, drive.oxts, imu_rate, frames[0].stamp_ns,
                        frames[-1].stamp_ns + FRAME_PERIOD_NS // 2)
    for i, stamp in enumerate(series['stamps_ns']):
        out.append((int(stamp), 0, 'imu', imu_message(stamp, series['gyro'][i],
                                                      series['accel'][i])))
        if velocity:
            out.append((int(stamp), 1, 'velocity', twist_message(
                stamp, series['velocity'][i], series['gyro'][i])))
    out.sort(key=lambda m: (m[0], m[1]))
    return out


def _play(graph: _Graph, messages: list, rate_hz: float) -> dict[int, int]:
    """Publish the schedule paced at ``rate_hz`` frames per wall second; image send times."""
    first = messages[0][0]
    wall_per_ns = 1.0 / (rate_hz * FRAME_PERIOD_NS)
    sent = {}
    start = time.monotonic()
    for stamp, _, key, msg in messages:
        delay = start + (stamp - first) * wall_per_ns - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if key == 'image':
            sent[stamp] = time.monotonic_ns()
        graph.publishers[key].publish(msg)
    return sent


def run_pass(frames: Sequence[Frame], drive: LiveDrive, task: str, *, velocity: bool,
             rate_hz: float, imu_rate: float, params: Sequence[str] = (),
             node_timeout: float = 180.0) -> dict[str, Any]:
    """Start the node, play the frames, record its outputs and diagnostics, stop it.

    Returns:
        ``outputs`` (stamp -> uint8 image), ``sent`` (stamp -> send time ns), ``received``,
        ``per_stamp`` (stamp -> diagnostics after that output), ``final`` (the last
        diagnostics), ``warnings`` (the node's WARN / ERROR log lines, first 20) and
        ``command``.

    Raises:
        ConfigError: Bad arguments or a node that does not come up (its log's end in the
            message).
    """
    from sparse_enhance.tools.demo import stop_node

    from sparse_enhance.errors import ConfigError
    from sparse_enhance.ros.transport import apply_transport_profile, transport_env
    if not rate_hz > 0 or not imu_rate > 0:
        raise ConfigError(f'--rate and --imu-rate must be > 0, got {rate_hz}, {imu_rate}')
    messages = schedule(frames, drive, task, imu_rate=imu_rate, velocity=velocity)
    cmd = node_command(task, drive, params)
    apply_transport_profile()
    with tempfile.TemporaryDirectory(prefix='live_eval_') as tmp:
        log_path = Path(tmp) / 'node.log'
        with open(log_path, 'w') as log:
            node = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                    env=transport_env())
        graph = None
        try:
            graph = _Graph(task, velocity)
            if not _wait(graph.ready, node_timeout, node=node):
                raise ConfigError(f'enhance_node did not come up in {node_timeout:g} s (exit '
                                  f'code {node.poll()}); its log ends:\n'
                                  f'{log_path.read_text()[-2000:]}')
            sent = _play(graph, messages, rate_hz)
            last = [time.monotonic(), 0]

            def drained() -> bool:
                n = len(graph.received)
                if n != last[1]:
                    last[:] = [time.monotonic(), n]
                idle = time.monotonic() - last[0]
                return set(graph.outputs) >= set(sent) or idle > max(8.0, 4.0 / rate_hz)
            _wait(drained, 60.0)
            settled = time.monotonic_ns()
            _wait(lambda: any(t > settled for t, _ in graph.diagnostics), 5.0)
            with graph.lock:
                received, diagnostics = list(graph.received), list(graph.diagnostics)
                outputs = dict(graph.outputs)
        finally:
            if graph is not None:
                graph.close()
            stop_node(node)
        log_lines = log_path.read_text().splitlines()
    warnings = [line for line in log_lines if '[WARN]' in line or '[ERROR]' in line]
    return {'outputs': outputs, 'sent': sent, 'received': received,
            'per_stamp': attribute_diagnostics(received, diagnostics),
            'final': diagnostics[-1][1] if diagnostics else {},
            'warnings': warnings[:20], 'command': cmd}


# ---------------------------------------------------------------------- the evaluation
def load_frames(drive: LiveDrive, task: str, start: int, stop: int, *, seed: int = 0,
                kernel: 'str | None' = None) -> list[Frame]:
    """Read and degrade frames ``start <= t < stop`` of the drive.

    Raises:
        DataError: An unreadable file, or a frame whose size is not the calibration's.
    """
    from sparse_enhance.errors import DataError
    frames = []
    for i in range(start, stop):
        image = read_image(drive.image_paths[i])
        if (image.shape[1], image.shape[0]) != drive.image_size:
            raise DataError(drive.image_paths[i], f'{image.shape[1]}x{image.shape[0]}, the '
                            f'calibration says {drive.image_size[0]}x{drive.image_size[1]}')
        degraded, clean = degrade_frame(task, image, index=i, seed=seed, kernel=kernel)
        frames.append(Frame(index=i, stamp_ns=int(drive.stamps_ns[i]), degraded=degraded,
                            clean=clean, scan=drive.scan_paths[i].read_bytes()))
    return frames


def score_pass(frames: Sequence[Frame], result: dict, classical_psnr: Sequence[float]
               ) -> dict[str, Any]:
    """Score one pass per frame and on average (``result`` from :func:`run_pass`)."""
    per_frame = []
    first_recv = {}
    for stamp, recv in result['received']:
        first_recv.setdefault(stamp, recv)
    for f, base in zip(frames, classical_psnr):
        out = result['outputs'].get(f.stamp_ns)
        row = {'frame': f.index, 'stamp_ns': f.stamp_ns,
               'psnr_in': psnr(input_reference(result['task'], f.degraded), f.clean),
               'psnr_classical': base, 'psnr_out': None, 'latency_ms': None}
        if out is not None and out.shape == f.clean.shape:
            row['psnr_out'] = psnr(out, f.clean)
            row['latency_ms'] = (first_recv[f.stamp_ns] - result['sent'][f.stamp_ns]) / 1e6
        elif out is not None:
            row['error'] = f'output {out.shape} differs from the clean frame {f.clean.shape}'
        diag = result['per_stamp'].get(f.stamp_ns, {})
        for key in ('network', 'fallback_state', 'velocity_source', 'lidar_odometry'):
            row[key] = diag.get(key, 'unknown')
        per_frame.append(row)
    final = result['final']
    counts = {k: final[k] for k in ('frames_in', 'frames_out', 'fallback_frames',
                                    'missing_neighbour_frames', 'dropped_frames', 'resets',
                                    'missing_image', 'missing_points', 'missing_imu',
                                    'missing_velocity', 'fallback_network',
                                    'lidar_odometry_failures', 'feedback_frames') if k in final}
    summary = summarize(per_frame)
    summary['frames_in'] = len(result['sent'])
    temporal = [r for r in per_frame if r['psnr_out'] is not None
                and r['fallback_state'] == 'none']
    summary['temporal_frames'] = len(temporal)
    return {'label': result['label'], 'params': result['params'], 'summary': summary,
            'node': counts, 'per_frame': per_frame, 'node_warnings': result['warnings'],
            'command': ' '.join(result['command'])}


def live_eval(drive_dir: Path, task: str, *, frames: 'tuple[int, int] | None' = None,
              rate_hz: float = 2.0, velocity: bool = False, imu_rate: float = 100.0,
              kernel: 'str | None' = None, weights: 'str | None' = None,
              params: Sequence[str] = (), compare: Sequence[str] = (), seed: int = 0,
              nlm_h: float = NLM_PARAMS['h'],
              unsharp: tuple[float, float] = (UNSHARP_AMOUNT, UNSHARP_SIGMA),
              node_timeout: float = 180.0,
              progress: 'Callable[[str], None] | None' = None) -> dict[str, Any]:
    """Score the node on a drive's frames: the main pass and the ``compare`` passes.

    Args:
        drive_dir: KITTI raw drive folder.
        task: sr, deblur or denoise.
        frames: (A, B): frames A <= t < B (default all); at least 3.
        rate_hz: Camera frames per wall second.
        velocity: Publish the OXTS velocity (TwistStamped) in the main pass.
        imu_rate: Imu messages per second of drive time.
        kernel: One of the task's :data:`KERNELS` (None: its first, the default).
        weights: The node's weights (default its shipped Ours-M).
        params: More ``K:=V`` node parameters.
        compare: ``single`` (a pass with the shipped single-frame weights), ``velocity`` (a
            pass with the other velocity setting).
        seed: Noise seed.
        nlm_h: h and hColor of the NLM baseline.
        unsharp: (amount, sigma px) of the unsharp-masking baseline.
        node_timeout: Seconds to wait for the node to come up.
        progress: Called with one line per step (the CLI prints them).

    Returns:
        JSON-ready results: the setup, the baseline, and one entry per pass.

    Raises:
        ConfigError: Bad arguments, or a node that does not come up.
        DataError: An unreadable drive.
    """
    from sparse_enhance.errors import ConfigError
    say = progress or (lambda line: None)
    if task not in TASKS:
        raise ConfigError(f'task must be one of {TASKS}, got {task!r}')
    kernel = kernel or KERNELS[task][0]
    if kernel not in KERNELS[task]:
        raise ConfigError(f'--kernel for {task} must be one of {KERNELS[task]}, got {kernel!r}')
    drive = read_drive(drive_dir)
    start, stop = frames if frames is not None else (0, len(drive.image_paths))
    if stop > len(drive.image_paths) or stop - start < 3:
        raise ConfigError(f'--frames {start}:{stop}: the drive has {len(drive.image_paths)} '
                          'frames; at least 3 are needed')
    data = load_frames(drive, task, start, stop, seed=seed, kernel=kernel)
    say(f'classical baseline: {classical_name(task, nlm_h, unsharp)}')
    inputs = [f.degraded for f in data]
    base = [psnr(classical(task, inputs, i, nlm_h=nlm_h, unsharp=unsharp), f.clean)
            for i, f in enumerate(data)]
    prior_psnr = None
    if task in PRIOR_TASKS:
        # What the networks read as frame t, alone (core/deconvolve.py): the bar they must
        # clear on top of their own input.
        from sparse_enhance.nets.inputs import frame_prior
        prior_psnr = float(np.mean([psnr(frame_prior(task, f.degraded), f.clean)
                                    for f in data]))
        say("frame prior alone (blind deconvolution, the networks' frame t): "
            f'{prior_psnr:.2f} dB')
    base_params = [f'weights:={weights}'] if weights else []
    passes = [('ours', velocity, base_params)]
    if 'velocity' in compare:
        passes.append(('ours', not velocity, base_params))
    if 'single' in compare:
        single = Path(__file__).resolve().parents[1] / 'weights' / f'{task}_single.pt'
        passes.append(('single', velocity, [f'weights:={single}']))
    results = []
    for name, vel, extra in passes:
        label = f"{name}, velocity {'on' if vel else 'off'}"
        say(f'pass {label}: enhance_node on frames {start}:{stop} at {rate_hz:g} Hz')
        result = run_pass(data, drive, task, velocity=vel, rate_hz=rate_hz, imu_rate=imu_rate,
                          params=[*extra, *params], node_timeout=node_timeout)
        result.update(label=label, params=[*extra, *params], task=task)
        scored = score_pass(data, result, base)
        scored['velocity'] = vel
        results.append(scored)
        for line in pass_lines(scored):
            say(line)
    return {'drive': str(drive_dir), 'task': task, 'frames': [start, stop],
            'rate_hz': rate_hz, 'imu_rate_hz': imu_rate,
            'degradation': degradation_name(task, kernel, seed),
            'classical': classical_name(task, nlm_h, unsharp),
            'classical_psnr': float(np.mean(base)), 'prior_psnr': prior_psnr,
            'passes': results,
            'cpus': os.cpu_count(), 'load_after': list(os.getloadavg())}


def degradation_name(task: str, kernel: 'str | None', seed: int) -> str:
    """Describe this tool's degradation of a task."""
    kernel = kernel or KERNELS[task][0]
    if task == 'denoise' and kernel == 'poisson':
        return (f'Poisson-Gaussian noise, {POISSON_PHOTONS:g} photons per grey level, read '
                f'noise sigma {READ_NOISE:g}/255, seed [{seed}, frame index]')
    if task == 'denoise':
        return f'Gaussian noise sigma {NOISE_SIGMA:g}/255, seed [{seed}, frame index]'
    if task == 'deblur' and kernel == 'disk':
        return f'defocus disk, radius {DISK_RADIUS:g} px (cv2.filter2D)'
    if task == 'deblur' and kernel == 'motion':
        return (f'linear motion blur, {MOTION_LENGTH} px at {MOTION_ANGLE:g} degrees '
                '(cv2.filter2D)')
    if task == 'deblur':
        return (f'cv2.GaussianBlur sigma {BLUR_SIGMA:g} px, kernel '
                f'{blur_kernel_size(BLUR_SIGMA)}')
    return f'top-left crop to multiples of 4, cv2.resize 1/4 with {kernel}'


# ---------------------------------------------------------------------- report
def pass_lines(p: dict) -> list[str]:
    """Format one pass: per-frame rows and the means."""
    s = p['summary']
    node = p['node']
    lines = [f"  {p['label']}: frames in {s['frames_in']}, out {s['frames_out']} (node: "
             f"dropped {node.get('dropped_frames', '?')}, fallback "
             f"{node.get('fallback_frames', '?')}, without a neighbour "
             f"{node.get('missing_neighbour_frames', '?')}, with the feedback "
             f"{node.get('feedback_frames', '?')}, missing in transit image/points/"
             f"imu {node.get('missing_image', '?')}/{node.get('missing_points', '?')}/"
             f"{node.get('missing_imu', '?')})",
             '    frame  input  classical  output   gain  network                 fallback'
             '          velocity   latency']
    for r in p['per_frame']:
        out = '   -  ' if r['psnr_out'] is None else f"{r['psnr_out']:6.2f}"
        gain = '   -  ' if r['psnr_out'] is None else f"{r['psnr_out'] - r['psnr_in']:+6.2f}"
        lat = '-' if r['latency_ms'] is None else f"{r['latency_ms']:.0f} ms"
        lines.append(f"    {r['frame']:5d} {r['psnr_in']:6.2f} {r['psnr_classical']:9.2f}  "
                     f"{out} {gain}  {r['network'][:22]:22s}  {r['fallback_state'][:16]:16s}"
                     f"  {r['velocity_source'][:9]:9s}  {lat}")
    if s['frames_out']:
        lines.append(f"    mean over {s['frames_out']} frames out: input {s['psnr_in']:.2f}, "
                     f"classical {s['psnr_classical']:.2f}, output {s['psnr_out']:.2f} dB: "
                     f"gain {s['gain']:+.2f}, vs classical {s['vs_classical']:+.2f} dB; "
                     f"{s['temporal_frames']} on the temporal path; latency p50 "
                     f"{s.get('latency_p50_ms', float('nan')):.0f} ms")
    return lines


def comparison_lines(r: dict) -> list[str]:
    """Format the passes side by side (differences of the mean output PSNR)."""
    passes = [p for p in r['passes'] if p['summary']['frames_out']]
    if not passes:
        return ['  no output in any pass']
    lines = [f"  {r['task']} on {r['drive']} frames {r['frames'][0]}:{r['frames'][1]} "
             f"({r['degradation']}); classical: {r['classical']}"]
    if r.get('prior_psnr') is not None:
        lines.append(f"    frame prior alone (the networks' frame t) {r['prior_psnr']:6.2f} dB")
    for p in passes:
        s = p['summary']
        lines.append(f"    {p['label']:24s} {s['psnr_out']:6.2f} dB, gain {s['gain']:+.2f}, "
                     f"vs classical {s['vs_classical']:+.2f}, out {s['frames_out']}/"
                     f"{s['frames_in']}")
    ref = passes[0]['summary']['psnr_out']
    for p in passes[1:]:
        lines.append(f"    {passes[0]['label']} - {p['label']}: "
                     f"{ref - p['summary']['psnr_out']:+.2f} dB")
    return lines


def run(args: argparse.Namespace) -> int:
    """Run ``live-eval``, print the report, write the JSON."""
    from sparse_enhance.errors import ConfigError
    from sparse_enhance.tools.demo import check_node_params
    from sparse_enhance.tools.evaluate import parse_frames
    frames = parse_frames(args.frames) if args.frames else None
    try:
        amount, sigma = (float(v) for v in args.unsharp.split(':'))
    except ValueError:
        raise ConfigError(f'--unsharp must be AMOUNT:SIGMA, got {args.unsharp!r}') from None
    check_node_params(args.params)
    print(f'== live-eval {args.task}: {args.drive} ==', flush=True)
    result = live_eval(args.drive, args.task, frames=frames, rate_hz=args.rate,
                       velocity=args.velocity == 'on', imu_rate=args.imu_rate,
                       kernel=args.kernel, weights=args.weights, params=args.params,
                       compare=args.compare, seed=args.seed, nlm_h=args.nlm_h,
                       unsharp=(amount, sigma), node_timeout=args.node_timeout,
                       progress=lambda line: print(line, flush=True))
    print('== summary ==')
    for line in comparison_lines(result):
        print(line)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + '\n')
    return 0
