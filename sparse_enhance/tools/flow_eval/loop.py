"""The evaluation loop: run every row's front-end configuration or image flow and score it."""

from pathlib import Path
import time
from typing import Any, Callable, Sequence

import numpy as np

from sparse_enhance.tools.flow_eval.drive import Drive, feed_egomotion, load_drive, rate_hz
from sparse_enhance.tools.flow_eval.egomotion import egomotion_errors, other_velocity_model
from sparse_enhance.tools.flow_eval.masks import pair_masks
from sparse_enhance.tools.flow_eval.reference import in_bounds
from sparse_enhance.tools.flow_eval.scoring import Scoreboard

REFERENCE = {'num_sweeps': 5, 'block_size': 3}
IMAGE_FLOWS = ('dis_ultrafast', 'dis_fast', 'dis_medium', 'farneback')
CONFIDENCE_CUES = ('sweeps', 'photometric', 'both')


def evaluate(path: Path, *, degrade: str = 'none', egomotion: str = 'velocity',
             frames: 'int | None' = None, quick: bool = False,
             only: 'Sequence[str] | None' = None,
             progress: Callable[[Any], Any] = lambda it: it) -> dict:
    """Run the whole evaluation (see :mod:`sparse_enhance.tools.flow_eval`).

    Args:
        path: The drive folder.
        degrade: One of DEGRADES.
        egomotion: Ego-motion of the reference and sweep/block rows.
        frames: At most this many frames t.
        quick: Fewer rows.
        only: Of the front-end rows, only those whose name holds one of these (the reference
            row ``ours`` and the bounds always; no confidence or image-flow rows).
        progress: Wraps the row iterator (tqdm in the CLI).

    Returns:
        The JSON-ready result dict.

    Raises:
        DataError: On a bad drive. ConfigError: On too few frames.
    """
    drive = load_drive(path, degrade)
    usable = _usable_frames(drive, frames)
    # The reference defines the masks of every row.
    reference = run_front_end(drive, {'egomotion': egomotion, **REFERENCE}, usable, 'none')
    pairs = [(t, t + d) for t in usable for d in (-1, 1) if (t, t + d) in reference[0]]
    board = Scoreboard(drive, pair_masks(drive, reference[0], pairs))
    rows = ours_rows(egomotion, quick, other_velocity_model(drive))
    if only:
        rows = {k: v for k, v in rows.items() if k == 'ours' or any(o in k for o in only)}
    _score_front_end_rows(board, rows, usable, pairs, {'ours': reference}, progress)
    if not only:
        _score_confidence_rows(board, egomotion, usable, pairs)
        _score_image_flows(board, IMAGE_FLOWS[:1] if quick else IMAGE_FLOWS, pairs, progress)
    _score_bounds(board, pairs)
    return {'data': str(path), 'synthetic': drive.synthetic, 'degrade': degrade,
            'egomotion_reference': egomotion, 'velocity_model': drive.velocity_model,
            'size': list(drive.size),
            'frames_t': usable, 'pairs': len(pairs), 'imu_rate_hz': rate_hz(drive.imu_ns),
            'mask_fraction_of_image': board.mask_fractions(pairs), 'rows': board.table(),
            'egomotion_errors': egomotion_errors(drive), 'warnings': drive.warnings}


def _usable_frames(drive: Drive, frames: 'int | None') -> list[int]:
    """Return the evaluated frames t (each with both neighbours); ConfigError if none."""
    from sparse_enhance.errors import ConfigError
    n = len(drive.camera_ns)
    first = 5    # the 7-sweep row has its 7 nearest sweeps from frame 5 on
    usable = list(range(min(first, max(n - 2, 1)), n - 1))
    if frames is not None:
        usable = usable[:frames]
    if not usable:
        raise ConfigError(f'{drive.path}: {n} frames are too few to evaluate')
    return usable


def _score_front_end_rows(board: Scoreboard, rows: dict, usable: list[int],
                          pairs: list[tuple[int, int]], cached: dict,
                          progress: Callable[[Any], Any]) -> None:
    """Score each front-end configuration (``cached``: row -> results already run)."""
    for name, kwargs in progress(list(rows.items())):
        results, times = cached.get(name) or run_front_end(board.drive, kwargs, usable, 'none')
        for t, k in pairs:
            if (t, k) in results:
                result = results[(t, k)][0]
                board.score(name, np.asarray(result.flow), np.asarray(result.valid), t, k)
        board.set_times(name, times)


def _score_confidence_rows(board: Scoreboard, egomotion: str, usable: list[int],
                           pairs: list[tuple[int, int]]) -> None:
    """Score the reference configuration blended by each confidence cue."""
    for cue in CONFIDENCE_CUES:
        name = f'ours +conf={cue}'
        results, times = run_front_end(board.drive, {'egomotion': egomotion, **REFERENCE},
                                       usable, cue)
        for t, k in pairs:
            result = results[(t, k)][0]
            board.score(name, np.asarray(result.flow), np.asarray(result.valid), t, k,
                        np.asarray(result.confidence))
        board.set_times(name, times)


def _score_image_flows(board: Scoreboard, methods: tuple[str, ...],
                       pairs: list[tuple[int, int]], progress: Callable[[Any], Any]) -> None:
    """Score the image flows of the degraded frames, timed with their warp as a user runs it."""
    import cv2
    from sparse_enhance.core.warp import backward_warp
    drive = board.drive
    gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in drive.inputs]
    for method in progress(list(methods)):
        flow_fn = image_flow(method)
        per_frame: dict[int, float] = {}
        for t, k in pairs:
            start = time.perf_counter()
            flow = flow_fn(gray[t], gray[k]).astype(np.float32)
            valid = in_bounds(flow)
            backward_warp(drive.inputs[k], flow, valid)
            per_frame[t] = per_frame.get(t, 0.0) + (time.perf_counter() - start) * 1e3
            board.score(method, flow, valid, t, k)
        board.set_times(method, list(per_frame.values()))


def _score_bounds(board: Scoreboard, pairs: list[tuple[int, int]]) -> None:
    """Score no warp and, on a synthetic drive, the ground-truth flow."""
    for t, k in pairs:
        zero = np.zeros(board.drive.clean[t].shape[:2] + (2,), np.float32)
        board.score('no warp', zero, np.ones(zero.shape[:2], bool), t, k)
    if board.drive.gt is not None:
        # The ceiling of this protocol: even the true flow leaves occlusions, disocclusions
        # and bilinear resampling in the warp error.
        for t, k in pairs:
            masks = board.masks[(t, k)]
            board.score('ground-truth flow', masks['gt_flow'], masks['gt_valid'], t, k)


def image_flow(method: str) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Return the OpenCV flow ``(gray_t, gray_k) -> (H, W, 2) t -> k`` of an IMAGE_FLOWS name."""
    import cv2
    if method.startswith('dis_'):
        preset = {'dis_ultrafast': cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
                  'dis_fast': cv2.DISOPTICAL_FLOW_PRESET_FAST,
                  'dis_medium': cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[method]
        dis = cv2.DISOpticalFlow_create(preset)
        return lambda gray_t, gray_k: dis.calc(gray_t, gray_k, None)
    return lambda gray_t, gray_k: cv2.calcOpticalFlowFarneback(
        gray_t, gray_k, None, 0.5, 3, 15, 3, 5, 1.2, 0)


def ours_rows(ego: str, quick: bool, other_model: str = 'measured') -> dict:
    """Row name -> FrontEndConfig keyword arguments (confidence rows are separate)."""
    rows = {'ours': {'egomotion': ego, **REFERENCE}}
    if quick:
        return rows
    for n in (1, 3, 7):
        rows[f'ours S{n}'] = {'egomotion': ego, 'num_sweeps': n, 'block_size': 3}
    for b in (1, 5, 7):
        rows[f'ours b{b}'] = {'egomotion': ego, 'num_sweeps': 5, 'block_size': b}
    # The paper's blocked warping: each block copies its point's flow, not its depth.
    rows['ours spread=flow'] = {'egomotion': ego, 'block_spread': 'flow', **REFERENCE}
    rows['ours b7 spread=flow'] = {'egomotion': ego, 'num_sweeps': 5, 'block_size': 7,
                                   'block_spread': 'flow'}
    for mode in ('paper', 'velocity', 'pose'):
        if mode != ego:
            rows[f'ours ego={mode}'] = {'egomotion': mode, **REFERENCE}
    rows['ours ego=paper v0=0'] = {'egomotion': 'paper', 'initial_velocity': 'zero',
                                   **REFERENCE}
    rows['ours ego=paper v0=first'] = {'egomotion': 'paper', 'initial_velocity': 'measured',
                                       **REFERENCE}
    # The other velocity model than the drive's (see KittiDrive.velocity_model).
    rows[f'ours v {other_model}'] = {'egomotion': ego, 'velocity_model': other_model,
                                     **REFERENCE}
    # Without a velocity topic: the velocity from LiDAR odometry (core/odometry.py).
    for mode in ('velocity', 'paper'):
        rows[f'ours ego={mode} v=lidar'] = {'egomotion': mode, 'velocity_source': 'lidar',
                                            **REFERENCE}
    # ... as the node has it (odometry_process: frame t takes the registrations up to t),
    # and registering every 2nd sweep only.
    rows['ours ego=paper v=lidar proc'] = {'egomotion': 'paper', 'velocity_source': 'lidar',
                                           'odometry_process': True, **REFERENCE}
    rows['ours ego=paper v=lidar proc carry'] = {
        'egomotion': 'paper', 'velocity_source': 'lidar', 'odometry_process': True,
        'velocity_carry': True, **REFERENCE}
    rows['ours ego=paper v=lidar proc s2'] = {
        'egomotion': 'paper', 'velocity_source': 'lidar', 'odometry_process': True,
        'odometry_stride': 2, **REFERENCE}
    # The rotation from the registered LiDAR attitudes instead of the gyro.
    rows['ours rot=lidar'] = {'egomotion': ego, 'rotation_source': 'lidar', **REFERENCE}
    for mode in ('velocity', 'paper'):
        rows[f'ours ego={mode} v=lidar rot=lidar'] = {
            'egomotion': mode, 'velocity_source': 'lidar', 'rotation_source': 'lidar',
            **REFERENCE}
    # ... carrying the newest sweeps' velocities to their stamps with the accelerometer.
    for mode in ('velocity', 'paper'):
        rows[f'ours ego={mode} v=lidar carry'] = {
            'egomotion': mode, 'velocity_source': 'lidar', 'velocity_carry': True,
            **REFERENCE}
    # The photometric refinement of each pair's ego-motion (core/refine.py), on the
    # reference and on the shipped configs' ego-motion.
    for refine, name in (('rotation', 'refine'), ('rotation_scale', 'refine+scale')):
        rows[f'ours {name}'] = {'egomotion': ego, 'refine': refine, **REFERENCE}
        rows[f'ours ego=paper v=lidar proc carry {name}'] = {
            **rows['ours ego=paper v=lidar proc carry'], 'refine': refine}
    return rows


def run_front_end(drive: Drive, kwargs: dict, frames: list[int], confidence: str
                  ) -> tuple[dict, list]:
    """Run one front-end configuration; return {(t, k): FlowResult} and per-frame times."""
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    from sparse_enhance.errors import EgoMotionError
    config = FrontEndConfig(confidence=confidence,
                            **{'velocity_model': drive.velocity_model, **kwargs})
    fe = FlowFrontEnd(config, drive.K, drive.size, drive.T_cam_velo, drive.T_cam_imu)
    feed_egomotion(fe, drive)
    results, times, fed = {}, [], 0
    for t in frames:
        while fed <= t + 1:
            fe.add_sweep(int(drive.velo_ns[fed]), drive.scans[fed])
            fe.wait_for_odometry()   # sweeps 100 ms apart: none is dropped as stale
            fed += 1
        neighbours = [(int(drive.camera_ns[t + d]), drive.inputs[t + d]) for d in (-1, 1)]
        start = time.perf_counter()
        try:
            out = fe.process(int(drive.camera_ns[t]), drive.inputs[t], neighbours)
        except EgoMotionError:
            continue
        times.append((time.perf_counter() - start) * 1e3)
        for d, result in zip((-1, 1), out.results):
            results[(t, t + d)] = (result, out.sparse_depth)
    fe.close()
    return results, times
