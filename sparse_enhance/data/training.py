"""Training samples of the enhancement networks: degraded frame triples with their flows.

A sample is built from three consecutive frames t-1, t, t+1 of a KITTI-layout drive (real or
synthetic): all three are degraded for the task (one degradation strength drawn per sample, so
the three frames look like one video; noise is independent per frame), the flow front-end runs
on the degraded resolution exactly as at inference (``core.frontend.FlowFrontEnd`` fed with the
drive's OXTS IMU / velocities and Velodyne sweeps as they would arrive), and the arrays of the
network input contract (sparse_enhance/nets/__init__.py) are stored with the clean target in
one ``.npz`` per sample under a cache folder, so that epochs only read and crop.

Flow sources: ``'depth'`` (the paper's depth flow, Ours-S / Ours-M, with ``num_sweeps`` and
``block_size``; optionally completed by ``core.fill`` where no LiDAR block covers a pixel),
``'dis'`` (OpenCV DIS optical flow between the degraded frames, confidence 1 where the flow
lands inside frame k), ``'none'`` (single-frame and VEFusion, which need no
warp; the sparse depth of the merged sweeps is stored for VEFusion all the same).

Degradations (``SampleSpec.degradation``): ``'fixed'`` (the fixed protocol of data/degrade.py,
as before), ``'family'`` (each sample drawn from the degradation family by
``degrade.sample_degradations``; ``copies`` samples per frame t, each its own draw) or the
name of one entry of ``degrade.degradation_grid`` (every sample that degradation: ``eval
--degradation-grid`` and validation). An SR shift moves the LR principal point
(``degrade.degradation_intrinsics``): the front-end projects with each sample's own K.

Arrays of a sample (h x w: the degraded input size; H x W: the target size), the network inputs
quantised by ``nets.inputs.quantize_inputs`` as the Enhancer quantises them at inference::

    current (h, w, 3) uint8, unwarped / warped (T, h, w, 3) uint8, mask (T, h, w) bool,
    confidence (T, h, w) uint8 (x 255), depth (h, w) float16 (metres / 80, 0 where none),
    target (H, W, 3) uint8, frame () int (index of frame t in the drive); not under the fixed
    protocol also copy () int and degradation () str (the sample's ``Degradation.name``);
    for the tasks of ``config.PRIOR_TASKS`` also prior (h, w, 3) uint8 (what the network
    reads as frame t: ``nets.inputs.frame_prior`` of ``current``)
"""

import dataclasses
from dataclasses import dataclass
import hashlib
import json
import logging
import os
from pathlib import Path
import tempfile
import time
from typing import Iterator, Optional, Sequence

import cv2
import numpy as np

from sparse_enhance.config import (BLOCK_SPREADS, DEFAULT_BLOCK_SIZE, DEFAULT_BLOCK_SPREAD,
                                   MODE_OFFSETS, MODES, PRIOR_TASKS, REFINE_MODES)
from sparse_enhance.data import degrade as deg
from sparse_enhance.data.kitti import feed_oxts, KittiDrive
from sparse_enhance.errors import ConfigError, DataError, EgoMotionError

_LOG = logging.getLogger(__name__)

FLOW_SOURCES = ('depth', 'dis', 'none')
SAMPLE_VERSION = 2
#: Version of core.fill's output, part of the cache key of filled samples.
FILL_VERSION = 1
#: Version of the fill's epipolar search (core/epipolar.py), part of the cache key of samples
#: made with it (2: the standstill's virtual translation).
SEARCH_VERSION = 2
#: Version of the photometric ego-motion refinement (core/refine.py), part of the cache key of
#: samples made with it.
REFINE_VERSION = 1
#: Methods whose samples use the depth flow (and so its fill).
DEPTH_FLOW_VARIANTS = ('ours_s', 'ours_m')
#: Deblurring protocols (data/degrade.py): each frame its own blur, or one for all.
BLUR_PROTOCOLS = ('per-frame', 'fixed')
#: Version of the degradation family (data/degrade.py) per task, part of the cache key of its
#: samples (deblur 2: the steady-blur share of the samples).
FAMILY_VERSION = {'sr': 1, 'deblur': 2, 'denoise': 1}
_KEYS = ('current', 'unwarped', 'warped', 'mask', 'confidence', 'depth', 'target')
#: Version of the frame prior (nets/inputs.py ``frame_prior``: the deblur samples' ``prior``,
#: core/deconvolve.py), part of the cache key of the samples of the tasks that have one (2:
#: the deconvolution kept only where it does not ring).
PRIOR_VERSION = 2


@dataclass(frozen=True)
class SampleSpec:
    """How the samples of one training run are made (part of the cache key).

    Attributes:
        task: 'sr', 'deblur' or 'denoise'.
        flow: Flow source: 'depth', 'dis' or 'none'.
        num_sweeps: LiDAR sweeps the depth front-end merges (1 = Ours-S, 5 = Ours-M).
        block_size: Blocked-warping block b (odd).
        egomotion: Ego-motion source of the front-end ('paper', 'velocity' or 'pose').
        mode: 'centered' (t-1, t+1), 'causal' (t-1, t-2) or 'centered5' (t-1, t+1, t-2, t+2).
        seed: Seed of the degradations (one stream per sample, from (seed, frame)).
        evaluation: Use the evaluation degradations (see data/degrade.py) instead of the
            training ranges, for ``eval`` and validation.
        fill: Depth flow only: how pixels without a LiDAR block get a flow
            (``core.fill``): ``'none'`` (they stay invalid), ``'rotation'`` or ``'column'``.
        fill_confidence: Largest confidence of a filled pixel (``core.fill.densify``).
        fill_search: With a fill: its inverse depth searched along epipolar lines, LiDAR
            pixels refilled where the search matches clearly better (``core.epipolar``, as
            the Enhancer's ``fill_search``).
        blur: Deblurring only: ``'per-frame'`` (each frame its own blur sigma, the default)
            or ``'fixed'`` (one sigma for all frames; see data/degrade.py).
        degradation: ``'fixed'`` (the fixed protocol; ``evaluation`` and ``blur`` apply),
            ``'family'`` (drawn per sample from the family) or the name of a
            ``degrade.degradation_grid`` entry of the task.
        copies: Samples per frame t, each its own degradation draw (``'family'`` only).
        refine: Depth flow only: the front-end's photometric ego-motion refinement
            (``FrontEndConfig.refine``: ``'none'``, ``'rotation'``, ``'rotation_scale'``).
        block_spread: Depth flow only: what a LiDAR point's block copies
            (``FrontEndConfig.block_spread``: ``'depth'`` or ``'flow'``, the paper's and every
            sample's before it existed); empty: the task's (``config.DEFAULT_BLOCK_SPREAD``,
            as the node's).
    """

    task: str
    flow: str = 'depth'
    num_sweeps: int = 5
    block_size: int = DEFAULT_BLOCK_SIZE['sr']
    egomotion: str = 'paper'
    mode: str = 'centered'
    seed: int = 0
    evaluation: bool = False
    fill: str = 'none'
    fill_confidence: float = 0.5
    fill_search: bool = False
    blur: str = 'per-frame'
    degradation: str = 'fixed'
    copies: int = 1
    refine: str = 'none'
    block_spread: str = ''

    def __post_init__(self) -> None:
        from sparse_enhance.core.fill import FILL_MODES
        if not self.block_spread:
            object.__setattr__(self, 'block_spread', DEFAULT_BLOCK_SPREAD.get(self.task, 'flow'))
        if self.refine not in REFINE_MODES:
            raise ConfigError(f'refine must be one of {REFINE_MODES}, got {self.refine!r}')
        if self.block_spread not in BLOCK_SPREADS:
            raise ConfigError(f'block_spread must be one of {BLOCK_SPREADS}, got '
                              f'{self.block_spread!r}')
        if self.task in deg.TASKS and self.degradation not in ('fixed', 'family'):
            deg.grid_degradation(self.task, self.degradation)   # raises on a bad name
        if self.copies < 1 or (self.copies > 1 and self.degradation != 'family'):
            raise ConfigError(f"copies must be >= 1, and 1 unless degradation is 'family'; "
                              f'got {self.copies}')
        if self.fill not in FILL_MODES:
            raise ConfigError(f'fill must be one of {FILL_MODES}, got {self.fill!r}')
        if not 0.0 <= self.fill_confidence <= 1.0:
            raise ConfigError(f'fill_confidence must be in [0, 1], got {self.fill_confidence}')
        if self.task not in deg.TASKS:
            raise ConfigError(f'task must be one of {deg.TASKS}, got {self.task!r}')
        if self.blur not in BLUR_PROTOCOLS:
            raise ConfigError(f'blur must be one of {BLUR_PROTOCOLS}, got {self.blur!r}')
        if self.flow not in FLOW_SOURCES:
            raise ConfigError(f'flow must be one of {FLOW_SOURCES}, got {self.flow!r}')
        if self.mode not in MODES:
            raise ConfigError(f'mode must be one of {MODES}, got {self.mode!r}')
        if self.block_size < 1 or self.block_size % 2 != 1:
            raise ConfigError(f'block_size must be odd and positive, got {self.block_size}')
        if self.num_sweeps < 1:
            raise ConfigError(f'num_sweeps must be >= 1, got {self.num_sweeps}')

    @property
    def offsets(self) -> tuple[int, ...]:
        """Frame offsets of the temporal frames, in slot order (config.MODE_OFFSETS)."""
        return MODE_OFFSETS[self.mode]

    def key(self, drive_dir: Path) -> str:
        """Return a short stable hash of this spec and a drive folder (the cache folder name)."""
        fields = dataclasses.asdict(self)
        if self.task != 'deblur' or self.degradation != 'fixed':
            del fields['blur']     # it changes nothing there
        if self.degradation == 'fixed':
            # Fixed-protocol samples keep the keys they had before the family existed.
            del fields['degradation'], fields['copies']
        else:
            fields['family_version'] = FAMILY_VERSION[self.task]
            del fields['evaluation']
        if self.fill == 'none':
            # Samples without a fill keep the keys they had before the fill existed.
            del fields['fill'], fields['fill_confidence']
        else:
            fields['fill_version'] = FILL_VERSION
        if not (self.fill_search and self.fill != 'none'):
            del fields['fill_search']    # samples before the search keep their keys
        else:
            fields['search_version'] = SEARCH_VERSION
        if self.refine == 'none':
            del fields['refine']     # likewise before the refinement existed
        else:
            fields['refine_version'] = REFINE_VERSION
        if self.block_spread == 'flow' or self.flow != 'depth':
            del fields['block_spread']     # the samples made before the depth spread existed
        if self.task in PRIOR_TASKS:
            fields['prior_version'] = PRIOR_VERSION
        text = json.dumps({'v': SAMPLE_VERSION, 'drive': str(Path(drive_dir).resolve()),
                           **fields}, sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


def fill_settings(config: dict) -> dict:
    """Return the :class:`SampleSpec` fill arguments of a training config.

    Only the depth-flow variants (``ours_s``, ``ours_m``) fill; other variants, and configs
    written before the fill existed, give ``fill='none'``.

    Args:
        config: A training config as a dict (``tools.train.TrainConfig`` fields; also the
            ``config`` entry of a weights file's metadata).

    Returns:
        ``{'fill': ..., 'fill_confidence': ..., 'fill_search': ...}`` (the search only with a
        fill; configs written before it existed: off).
    """
    fill = config.get('fill') or 'none'
    confidence = config.get('fill_confidence')
    if config.get('variant') not in DEPTH_FLOW_VARIANTS:
        fill = 'none'
    if fill == 'none' or confidence is None:
        confidence = SampleSpec.fill_confidence
    return {'fill': fill, 'fill_confidence': float(confidence),
            'fill_search': fill != 'none' and bool(config.get('fill_search', False))}


def refine_setting(config: dict) -> str:
    """Return the :class:`SampleSpec` refinement of a training config.

    Only the depth-flow variants refine; other variants, and configs written before the
    refinement existed, give ``'none'``.

    Args:
        config: A training config as a dict (as for :func:`fill_settings`).

    Returns:
        One of ``core.refine.REFINE_MODES``.
    """
    if config.get('variant') not in DEPTH_FLOW_VARIANTS:
        return 'none'
    return config.get('refine') or 'none'


def make_front_end(drive: KittiDrive, spec: SampleSpec, K: np.ndarray,
                   size: tuple[int, int]) -> 'object':
    """Build the depth front-end of a drive and feed it every IMU / velocity / pose record.

    The drive's densest OXTS stream (100 Hz on synthetic drives) feeds it as the bag's Imu and
    velocity topics would (:func:`sparse_enhance.data.kitti.feed_oxts`), with the drive's
    velocity model (nonholonomic on real KITTI); sweeps are fed later, frame by frame, as at
    inference.

    Args:
        drive: The drive.
        spec: The sample spec (num_sweeps, block_size, egomotion, mode).
        K: 3x3 intrinsics of the degraded images.
        size: (width, height) of the degraded images.

    Returns:
        The core.frontend.FlowFrontEnd.
    """
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    config = FrontEndConfig(num_sweeps=spec.num_sweeps, block_size=spec.block_size,
                            mode=spec.mode, egomotion=spec.egomotion,
                            velocity_model=drive.velocity_model,
                            refine=spec.refine if spec.flow == 'depth' else 'none',
                            block_spread=spec.block_spread)
    front = FlowFrontEnd(config, K, size, drive.calib.T_cam2_velo, drive.calib.T_cam2_imu)
    stamps, records = drive.imu_stream()
    feed_oxts(front, stamps, records)
    if spec.egomotion == 'pose':
        for stamp, pose in zip(drive.oxts_stamps_ns, drive.oxts_poses()):
            front.add_pose(int(stamp), pose)
    return front


def dis_flow(image_t: np.ndarray, image_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compute the OpenCV DIS optical flow of frame t towards frame k (the DIS-flow baseline).

    Args:
        image_t: (H, W, 3) uint8 frame t.
        image_k: (H, W, 3) uint8 temporal frame k.

    Returns:
        ``(flow, valid)``: (H, W, 2) float32 on frame t's grid (pixel p of t is seen at
        p + flow in k) and (H, W) bool, true where p + flow lies inside frame k.
    """
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    gray_t = cv2.cvtColor(image_t, cv2.COLOR_RGB2GRAY)
    gray_k = cv2.cvtColor(image_k, cv2.COLOR_RGB2GRAY)
    flow = dis.calc(gray_t, gray_k, None).astype(np.float32)
    height, width = gray_t.shape
    x = np.arange(width, dtype=np.float32)[None, :] + flow[..., 0]
    y = np.arange(height, dtype=np.float32)[:, None] + flow[..., 1]
    valid = (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)
    return flow, valid


def dis_warp(image_t: np.ndarray, image_k: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the DIS-flow variant's inputs of one temporal frame: its flow, warp and mask.

    What the variant's samples, ``eval``'s DIS-flow row and the Enhancer's DIS front-end all
    feed the network (its confidence is the mask).

    Args:
        image_t: (H, W, 3) uint8 frame t.
        image_k: (H, W, 3) uint8 temporal frame k.

    Returns:
        ``(flow, warped, mask)``: :func:`dis_flow`'s flow, frame k backward-warped onto frame t
        (``core.warp.backward_warp``: 0 where the flow leaves frame k) and its (H, W) bool mask.
    """
    from sparse_enhance.core.warp import backward_warp
    flow, valid = dis_flow(image_t, image_k)
    warped, mask = backward_warp(image_k, flow, valid)
    return flow, warped, mask


def _degrade_family(images: Sequence[np.ndarray], task: str, rng: np.random.Generator,
                    degradation: str) -> tuple[list[np.ndarray], 'deg.Degradation']:
    """Degrade the frames of one sample by the family or one grid entry (data/degrade.py).

    Returns:
        The degraded frames (frame t first) and frame t's :class:`Degradation`.
    """
    if degradation == 'family':
        chosen = deg.sample_degradations(task, rng, len(images))
    else:
        chosen = [deg.grid_degradation(task, degradation)] * len(images)
    return [deg.apply_degradation(im, d, rng=rng) for im, d in zip(images, chosen)], chosen[0]


def _degrade_triple(images: Sequence[np.ndarray], task: str, rng: np.random.Generator,
                    evaluation: bool = False, blur: str = 'per-frame') -> list[np.ndarray]:
    """Degrade the frames of one sample (see data/degrade.py).

    Noise: one drawn strength for the sample, the noise itself per frame. Blur: each frame its
    own sigma (``blur='per-frame'``), or one for the sample (``'fixed'``).
    """
    config = deg.DegradeConfig(blur_per_frame=blur == 'per-frame')
    if evaluation:
        return [deg.degrade(im, task, rng=rng, train=False, config=config) for im in images]
    if task == 'deblur' and blur == 'fixed':
        sigma = float(rng.uniform(*config.blur_sigma_train))
        config = dataclasses.replace(config, blur_sigma_train=(sigma, sigma))
    elif task == 'denoise':
        sigma = float(rng.uniform(*config.noise_sigma_train))
        config = dataclasses.replace(config, noise_sigma_train=(sigma, sigma))
    return [deg.degrade(im, task, rng=rng, train=True, config=config) for im in images]


def build_samples(drive: KittiDrive, spec: SampleSpec,
                  frames: Optional[Sequence[int]] = None,
                  timings: Optional[list[float]] = None) -> Iterator[dict[str, np.ndarray]]:
    """Build the samples of a drive, in increasing frame order.

    Args:
        drive: The drive (its images are the clean targets).
        spec: How to make them.
        frames: Indices of the frames t to use (default: every frame whose temporal frames
            exist). Frames without ego-motion are skipped with a warning.
        timings: If given, the seconds of the depth front-end's ``process`` call (flows,
            warps, sparse depth) and of the fill of each yielded sample are appended to it
            (for ``eval``).

    Yields:
        One dict of arrays per sample (see the module docstring).
    """
    from sparse_enhance.core.epipolar import search_fill
    from sparse_enhance.core.fill import densify, FillInput
    from sparse_enhance.nets.inputs import frame_prior, quantize_inputs
    offsets = spec.offsets
    lo, hi = -min(offsets), drive.num_frames - max(max(offsets), 0)
    wanted = sorted(set(range(lo, hi) if frames is None else
                        (f for f in frames if lo <= f < hi)))
    if not wanted:
        return
    probe = deg.degrade(drive.image(wanted[0]), spec.task)
    height, width = probe.shape[:2]
    K = deg.degraded_intrinsics(drive.calib.K, spec.task)
    front = make_front_end(drive, spec, K, (width, height))
    fed = -1
    jobs = [(t, c) for t in wanted for c in range(spec.copies)]
    for t, copy in jobs:
        last = t + max(max(offsets), 0)
        for i in range(fed + 1, last + 1):
            front.add_sweep(int(drive.velodyne_stamps_ns[i]), drive.scan(i)[:, :3])
        fed = max(fed, last)
        rng = np.random.default_rng([spec.seed, t] + ([copy] if copy else []))
        indices = [t] + [t + o for o in offsets]
        clean = [drive.image(i) for i in indices]
        name = 'fixed'
        if spec.degradation == 'fixed':
            degraded = _degrade_triple(clean, spec.task, rng, spec.evaluation, spec.blur)
        else:
            degraded, chosen = _degrade_family(clean, spec.task, rng, spec.degradation)
            name = chosen.name
            K = deg.degradation_intrinsics(drive.calib.K, chosen)
            _set_intrinsics(front, K)
        current, temporal = degraded[0], degraded[1:]
        stamps = [int(drive.camera_stamps_ns[i]) for i in indices]
        try:
            start = time.perf_counter()
            flows = front.process(stamps[0], current, list(zip(stamps[1:], temporal)))
            elapsed = time.perf_counter() - start
        except EgoMotionError as exc:
            _LOG.warning('%s frame %d skipped: %s', drive.drive_dir, t, exc)
            continue
        if timings is not None:
            timings.append(elapsed)
        num = len(offsets)
        searched = None
        if spec.flow == 'depth' and spec.fill != 'none' and spec.fill_search:
            start = time.perf_counter()
            searched = search_fill(flows.results[0].depth, current,
                                   [(image_k, r.T_camk_camt)
                                    for image_k, r in zip(temporal, flows.results)],
                                   K, spec.fill, offsets=list(offsets))
            if timings is not None:
                timings[-1] += time.perf_counter() - start
        warped = np.zeros((num, height, width, 3), np.uint8)
        mask = np.zeros((num, height, width), bool)
        confidence = np.zeros((num, height, width), np.float32)
        for k, (image_k, result) in enumerate(zip(temporal, flows.results)):
            if spec.flow == 'depth':
                valid = result.valid if searched is None else searched.lidar_mask(result.valid)
                warped[k], mask[k] = result.warped, valid
                confidence[k] = np.where(valid, result.confidence, 0.0)
                if spec.fill != 'none':
                    start = time.perf_counter()
                    depth = result.depth if searched is None else searched.depth
                    T = result.T_camk_camt if searched is None else searched.transforms[k]
                    done = densify(FillInput(current, image_k, warped[k], mask[k], confidence[k],
                                             depth, T, K),
                                   mode=spec.fill, fill_confidence=spec.fill_confidence,
                                   dense=None if searched is None else searched.dense)
                    warped[k], mask[k], confidence[k] = done.warped, done.mask, done.confidence
                    if timings is not None:
                        timings[-1] += time.perf_counter() - start
            elif spec.flow == 'dis':
                _, warped[k], mask[k] = dis_warp(current, image_k)
                confidence[k] = mask[k]
        inputs = quantize_inputs(current, warped, np.stack(temporal), mask, confidence,
                                 flows.sparse_depth, prior=frame_prior(spec.task, current))
        sample = {**inputs.arrays(), 'target': deg.target_for(clean[0], spec.task),
                  'frame': np.array(t)}
        if spec.degradation != 'fixed':
            sample.update(copy=np.array(copy), degradation=np.array(name))
        yield sample


def _set_intrinsics(front: 'object', K: np.ndarray) -> None:
    """Point the front-end's projection (and its sweep culling) at a sample's own K.

    The sweeps already buffered were culled with the previous K; the cull's margin
    (``frustum_margin`` of the image width) dwarfs a sub-pixel change of the principal point.
    """
    front.K = np.asarray(K, np.float64)
    front.sweeps.K = front.K


def sample_name(frame: int, copy: int = 0) -> str:
    """Return the cache file name of a sample: ``frame_%06d.npz`` (copy 0) or ``_c%d``."""
    return f'frame_{frame:06d}.npz' if copy == 0 else f'frame_{frame:06d}_c{copy}.npz'


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cache_samples(drive_dir: 'Path | str', spec: SampleSpec, cache_dir: 'Path | str', *,
                  frames: Optional[Sequence[int]] = None, progress: bool = False) -> list[Path]:
    """Build (or reuse) the cached samples of one drive.

    Samples live in ``cache_dir / <spec.key(drive)> / frame_%06d.npz``; existing files are
    reused, so an interrupted run resumes and later epochs cost no front-end work.

    Args:
        drive_dir: A KITTI-layout drive folder.
        spec: How to make the samples.
        cache_dir: The cache root.
        frames: Frames t to use (default: all usable).
        progress: Show a tqdm bar (stderr).

    Returns:
        The sample files, in frame order.

    Raises:
        DataError: The drive cannot be read.
    """
    drive = KittiDrive(Path(drive_dir))
    folder = Path(cache_dir) / spec.key(drive.drive_dir)
    folder.mkdir(parents=True, exist_ok=True)
    offsets = spec.offsets
    lo, hi = -min(offsets), drive.num_frames - max(max(offsets), 0)
    wanted = sorted(set(range(lo, hi) if frames is None else
                        (f for f in frames if lo <= f < hi)))
    (folder / 'spec.json').write_text(json.dumps(
        {'drive': str(drive.drive_dir), **dataclasses.asdict(spec)}, indent=1))
    names = [sample_name(t, c) for t in wanted for c in range(spec.copies)]
    missing = sorted({t for t in wanted for c in range(spec.copies)
                      if not (folder / sample_name(t, c)).is_file()})
    if missing:
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(missing) * spec.copies, desc=f'samples {drive.drive_dir.name}',
                       unit='sample')
        for sample in build_samples(drive, spec, missing):
            name = sample_name(int(sample['frame']), int(sample.get('copy', 0)))
            _save_npz(folder / name, sample)
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
    return [p for p in (folder / n for n in names) if p.is_file()]


def load_sample(path: 'Path | str') -> dict[str, np.ndarray]:
    """Read one cached sample.

    Args:
        path: The .npz file.

    Returns:
        Its arrays (see the module docstring).

    Raises:
        DataError: Missing, unreadable or incomplete file.
    """
    path = Path(path)
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(path, f'cannot read sample ({exc})') from exc
    missing = [k for k in _KEYS if k not in arrays]
    if missing:
        raise DataError(path, f'sample lacks {missing}')
    return arrays


def missing_slots(offsets: Sequence[int], rng: np.random.Generator) -> list[int]:
    """Draw which temporal slots a stream lacks: those of one side, from a random depth on.

    The start of a stream lacks the past (t-1 and t-2, or t-2 alone), its end or a frame
    that did not come the future (t+1 and t+2, or t+2 alone).

    Args:
        offsets: Frame offsets of the slots (config.MODE_OFFSETS of the mode).
        rng: Randomness (the side, then the depth: two draws).

    Returns:
        Slot indices (empty when the drawn side has no slot, e.g. the future of causal).
    """
    side = 1 if rng.random() < 0.5 else -1
    depths = sorted({abs(o) for o in offsets if o * side > 0})
    depth = depths[int(rng.integers(0, len(depths)))] if depths else 0
    return [k for k, o in enumerate(offsets) if o * side > 0 and abs(o) >= depth > 0]


def empty_slots(sample: dict[str, np.ndarray], slots: Sequence[int]) -> dict[str, np.ndarray]:
    """Return a sample whose temporal ``slots`` hold what the node feeds for a missing frame.

    Frame t in the warped and unwarped slot, mask and confidence 0, as the Enhancer's slots of
    a frame it lacks (pipeline/enhancer.py); the other arrays are shared, not copied.
    """
    if not slots:
        return sample
    out = dict(sample)
    for key in ('warped', 'unwarped', 'mask', 'confidence'):
        out[key] = np.array(sample[key])
        for k in slots:
            out[key][k] = sample['current'] if key in ('warped', 'unwarped') else 0
    return out


def random_crop(sample: dict[str, np.ndarray], crop_hw: tuple[int, int], upscale: int,
                rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Crop a sample at a random position (input coordinates; the target follows x upscale).

    Args:
        sample: Arrays of one sample.
        crop_hw: (height, width) of the crop in input pixels (clipped to the input size).
        upscale: Target / input size ratio (4 for SR, else 1).
        rng: Randomness of the position.

    Returns:
        The cropped arrays (views).
    """
    height, width = sample['current'].shape[:2]
    ch, cw = min(crop_hw[0], height), min(crop_hw[1], width)
    y = int(rng.integers(0, height - ch + 1))
    x = int(rng.integers(0, width - cw + 1))
    out = {'current': sample['current'][y:y + ch, x:x + cw],
           'depth': sample['depth'][y:y + ch, x:x + cw]}
    if 'prior' in sample:
        out['prior'] = sample['prior'][y:y + ch, x:x + cw]
    for key in ('unwarped', 'warped', 'mask', 'confidence'):
        out[key] = sample[key][:, y:y + ch, x:x + cw]
    s = upscale
    out['target'] = sample['target'][y * s:(y + ch) * s, x * s:(x + cw) * s]
    return out
