"""``sparse-enhance bench TARGET``: timing benchmarks, one target per part of the pipeline.

``TARGETS`` maps a target name to ``(module, add_arguments function, run function)``; a run
function takes the parsed arguments and returns an exit code. Heavy imports stay inside them.
"""

import argparse
import importlib
import json
import os
from pathlib import Path
import time
from typing import Any

import numpy as np

HELP = 'Time a part of the pipeline (median and p90 per frame): bench TARGET.'

# Target -> (module, add_arguments function name, run function name).
TARGETS = {
    'flow': ('sparse_enhance.tools.bench', 'add_flow_arguments', 'run_flow_bench'),
    'nets': ('sparse_enhance.tools.bench_nets', 'add_nets_arguments', 'run_nets_bench'),
    'transport': ('sparse_enhance.tools.bench_transport', 'add_arguments', 'run'),
    'node': ('sparse_enhance.tools.bench_node', 'add_arguments', 'run'),
}

_SAMPLE = Path('data') / 'kitti_raw_sample' / '2011_09_26' / '2011_09_26_drive_0052_sync'


ODOMETRY = 'lidar odometry (a sweep)'
"""bench flow's row: core.odometry registering one full sweep (no velocity topic)."""
ODOMETRY_FRUSTUM = 'lidar odometry (frustum flags)'
"""... flagging moving points only where the sweep buffer keeps any, as the front-end does."""
NODE_FRONTEND = 'frontend as in the node'
"""bench flow's row: the front-end as the Enhancer runs it for Ours-M (both cues, the warps
only: no sparse depth image, no dense flow)."""
FILL = 'fill (denoise)'
"""... core.fill.densify of both temporal frames on that row's outputs (denoise Ours-M)."""
SEARCHED = 'fill + epipolar search'
"""... the fill with its epipolar search (core/epipolar.py), as the node runs denoise."""
FULL = 'full (node + fill)'
"""... the node's front-end and the searched fill, frame by frame: issue 11's full front-end
against DIS ultrafast."""
PRIOR = 'deblur prior (deconvolution)'
"""... the deblur networks' frame prior (core/deconvolve.py) of a sigma-2 blurred frame t."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one sub-parser per target."""
    targets = parser.add_subparsers(dest='target', metavar='TARGET', required=True)
    for name, (module_name, add_name, run_name) in TARGETS.items():
        module = importlib.import_module(module_name)
        sub = targets.add_parser(name, help=f'benchmark {name}')
        getattr(module, add_name)(sub)
        sub.set_defaults(_bench=(module_name, run_name))


def run(args: argparse.Namespace) -> int:
    """Run the chosen target."""
    module_name, run_name = args._bench
    return int(getattr(importlib.import_module(module_name), run_name)(args) or 0)


def default_drive() -> Path:
    """Return the real KITTI sample drive in ../shared (or $SPARSE_ENHANCE_SHARED)."""
    shared = os.environ.get('SPARSE_ENHANCE_SHARED')
    root = Path(shared) if shared else Path(__file__).resolve().parents[3] / 'shared'
    return root / _SAMPLE


def add_flow_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``bench flow``."""
    parser.add_argument('--data', type=Path, default=None,
                        help='KITTI drive (default: the real sample drive in ../shared)')
    parser.add_argument('--repeat', type=int, default=3,
                        help='passes over the drive (default 3)')
    parser.add_argument('--frames', type=int, default=None,
                        help='time at most this many frames t per pass (default all)')
    parser.add_argument('--json', type=Path, help='write the timings to this JSON file')
    parser.add_argument('--profile', action='store_true',
                        help='also profile the front-end (cProfile) and print where its time '
                             'goes, per frame (the profiler slows it down: timings above are '
                             'from the unprofiled calls)')


def _stats(times_ms: list, cpu_ms: 'list | None' = None) -> dict:
    stats = {'median_ms': float(np.median(times_ms)),
             'p90_ms': float(np.percentile(times_ms, 90)), 'frames': len(times_ms)}
    if cpu_ms:
        # CPU time of the process (all its threads): what the work costs, whatever the load.
        stats['cpu_median_ms'] = float(np.median(cpu_ms))
    return stats


def flow_bench(data: Path, repeat: int = 3, frames: 'int | None' = None,
               profile: bool = False) -> dict:
    """Time the whole front-end and OpenCV DIS on the same frames, interleaved.

    Per frame t the front-end registers 5 sweeps, projects them, z-buffers, fills 3 x 3 blocks
    and warps frames t-1 and t+1 (confidence off, no sparse depth: the paper's front-end,
    with blocks that spread their point's depth, SR's default; ``frontend spread=flow`` the
    same with blocks that copy their point's flow, the paper's); a second configuration adds
    both confidence cues and the sparse depth; a third adds the photometric ego-motion
    refinement (core/refine.py); ``frontend as in the node`` is the second with denoise's
    block spread (the copied flow) and without the outputs Ours-M does not read (the sparse
    depth image and the dense flows: the Enhancer's configuration); ``fill (denoise)`` is
    core.fill.densify of both temporal frames on its outputs (what denoise Ours-M adds,
    outside the front-end's own time), ``fill + epipolar search`` the same with the fill's
    search along epipolar lines (core/epipolar.py: the node's default), and ``full (node +
    fill)`` the node's front-end and the searched fill together, frame by frame (denoise's
    whole front-end). DIS computes the two flows (t -> t-1, t -> t+1) from the RGB frames
    (grey conversion included) and warps the same two frames. ``lidar odometry (a sweep)``
    registers each full sweep with core.odometry, flagging moving points over the whole
    sweep; ``lidar odometry (frustum flags)`` flags them only in the camera's frustum (the
    rows the sweep buffer keeps), as the front-end and the node do without a velocity topic.
    ``deblur prior (deconvolution)`` is the deblur networks' frame prior (core/deconvolve.py)
    of frame t blurred by a sigma-2 Gaussian (the blur not timed).

    Args:
        data: KITTI drive folder.
        repeat: Passes over the drive.
        frames: Time at most this many frames per pass.
        profile: Also run the front-end once more per frame under cProfile and report the
            functions with the most own time (``profile``: [name, ms per frame]).

    Returns:
        JSON-ready timings.

    Raises:
        DataError: On a bad drive.
    """
    import cv2
    from sparse_enhance.config import DEFAULT_BLOCK_SPREAD
    from sparse_enhance.core.deconvolve import blind_deconvolve
    from sparse_enhance.core.frontend import FlowFrontEnd, FrontEndConfig
    from sparse_enhance.core.warp import backward_warp
    from sparse_enhance.tools.flow_eval.drive import feed_egomotion, load_drive
    drive = load_drive(data, 'none')
    n = len(drive.camera_ns)
    if frames is not None:
        n = min(n, frames + 2)
    configs = {'frontend': FrontEndConfig(egomotion='velocity', confidence='none',
                                          sparse_depth=False),
               'frontend threads=2': FrontEndConfig(egomotion='velocity', confidence='none',
                                                    sparse_depth=False, threads=2),
               'frontend spread=flow': FrontEndConfig(egomotion='velocity', confidence='none',
                                                      sparse_depth=False, block_spread='flow'),
               'frontend+confidence+depth': FrontEndConfig(egomotion='velocity',
                                                           confidence='both'),
               'frontend+confidence+depth+refine': FrontEndConfig(
                   egomotion='velocity', confidence='both', refine='rotation'),
               NODE_FRONTEND: FrontEndConfig(egomotion='velocity', confidence='both',
                                             sparse_depth=False, dense_flow=False,
                                             block_spread=DEFAULT_BLOCK_SPREAD['denoise'])}
    presets = {'dis_medium': cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
               'dis_ultrafast': cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST}
    dis = {name: cv2.DISOpticalFlow_create(p) for name, p in presets.items()}
    times: dict[str, list] = {name: [] for name in list(configs) + [FILL, SEARCHED, FULL]
                              + list(dis) + [ODOMETRY, ODOMETRY_FRUSTUM, PRIOR]}
    cpu: dict[str, list] = {name: [] for name in times}
    points = []
    profiler = None
    if profile:
        import cProfile
        profiler = cProfile.Profile()
        profiled = FlowFrontEnd(configs['frontend'], drive.K, drive.size, drive.T_cam_velo,
                                drive.T_cam_imu)
        feed_egomotion(profiled, drive)
    profiled_frames = 0
    from sparse_enhance.core.geometry import invert_transform
    from sparse_enhance.core.odometry import LidarOdometry
    for _ in range(repeat):
        odometries = {name: LidarOdometry(
            T_lidar_imu=invert_transform(drive.T_cam_velo) @ drive.T_cam_imu)
            for name in (ODOMETRY, ODOMETRY_FRUSTUM)}
        fronts = {}
        for name, config in configs.items():
            fronts[name] = FlowFrontEnd(config, drive.K, drive.size, drive.T_cam_velo,
                                        drive.T_cam_imu)
            feed_egomotion(fronts[name], drive)
        for i in range(n):
            for fe in list(fronts.values()) + ([profiled] if profiler and _ == 0 else []):
                fe.add_sweep(int(drive.velo_ns[i]), drive.scans[i])
            rows = fronts['frontend'].sweeps.source_rows(int(drive.velo_ns[i]))
            for name, odometry in odometries.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                odometry.register(int(drive.velo_ns[i]), drive.scans[i],
                                  moving_rows=rows if name == ODOMETRY_FRUSTUM else None)
                if i > 0:       # the first sweep of a track only seeds the map
                    times[name].append((time.perf_counter() - start) * 1e3)
                    cpu[name].append((time.process_time() - start_cpu) * 1e3)
            t = i - 1
            if t < 1:
                continue
            stamps = [int(drive.camera_ns[j]) for j in (t - 1, t, t + 1)]
            images = [drive.inputs[j] for j in (t - 1, t, t + 1)]
            for name, fe in fronts.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                out = fe.process(stamps[1], images[1], [(stamps[0], images[0]),
                                                        (stamps[2], images[2])])
                times[name].append((time.perf_counter() - start) * 1e3)
                cpu[name].append((time.process_time() - start_cpu) * 1e3)
                if name == NODE_FRONTEND:
                    _time_fill(out, images, drive.K, times[FILL], cpu[FILL])
                    _time_fill(out, images, drive.K, times[SEARCHED], cpu[SEARCHED],
                               search=True)
                    times[FULL].append(times[name][-1] + times[SEARCHED][-1])
                    cpu[FULL].append(cpu[name][-1] + cpu[SEARCHED][-1])
            points.append(out.num_points)
            if profiler is not None and _ == 0:
                profiler.enable()
                profiled.process(stamps[1], images[1], [(stamps[0], images[0]),
                                                        (stamps[2], images[2])])
                profiler.disable()
                profiled_frames += 1
            for name, flow_engine in dis.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                gray = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images]
                for k in (0, 2):
                    flow = flow_engine.calc(gray[1], gray[k], None)
                    backward_warp(images[k], flow, np.ones(flow.shape[:2], bool))
                times[name].append((time.perf_counter() - start) * 1e3)
                cpu[name].append((time.process_time() - start_cpu) * 1e3)
            blurred = cv2.GaussianBlur(images[1], (0, 0), 2.0)
            start, start_cpu = time.perf_counter(), time.process_time()
            blind_deconvolve(blurred)     # = nets.inputs.frame_prior('deblur', blurred)
            times[PRIOR].append((time.perf_counter() - start) * 1e3)
            cpu[PRIOR].append((time.process_time() - start_cpu) * 1e3)
    result: dict[str, Any] = {'data': str(data), 'size': list(drive.size),
                              'points_in_image_median': float(np.median(points)),
                              'cv2_threads': cv2.getNumThreads(), 'cpus': os.cpu_count()}
    for name, values in times.items():
        result[name] = _stats(values, cpu[name])
    if profiler is not None and profiled_frames:
        result['profile'] = _top_functions(profiler, profiled_frames)
    for name in dis:
        result[f'ratio_{name}_over_frontend'] = (result[name]['median_ms']
                                                 / result['frontend']['median_ms'])
        result[f'cpu_ratio_{name}_over_frontend'] = (result[name]['cpu_median_ms']
                                                     / result['frontend']['cpu_median_ms'])
    # Issue 11's target: the whole front-end (node + fill) 3x faster than DIS ultrafast (CPU).
    result['cpu_ratio_dis_ultrafast_over_full'] = (result['dis_ultrafast']['cpu_median_ms']
                                                   / result[FULL]['cpu_median_ms'])
    return result


def _time_fill(out: Any, images: list, K: np.ndarray, times: list, cpu: list, *,
               search: bool = False) -> None:
    """Time core.fill.densify of both temporal frames (what denoise Ours-M adds per frame).

    As the Enhancer runs it: frame t's coarse inverse depth once for both frames (with
    ``search``: core.epipolar.search_fill, and the refilled pixels out of each LiDAR mask),
    each frame densified in place in its own buffers (copied before the clock starts, as the
    Enhancer's temporal slots are).
    """
    from sparse_enhance.core.epipolar import search_fill
    from sparse_enhance.core.fill import dense_inverse_depth, densify, FILL_SCALE, FillInput
    depth = np.ascontiguousarray(out.results[0].depth, np.float32)
    buffers = [(result.warped.copy(), np.array(result.confidence, np.float32))
               for result in out.results]
    temporal = (images[0], images[2])
    start, start_cpu = time.perf_counter(), time.process_time()
    if search:
        frames = [(image_k, r.T_camk_camt) for image_k, r in zip(temporal, out.results)]
        searched = search_fill(depth, images[1], frames, K, 'rotation', offsets=[-1, 1])
        dense, depth = searched.dense, searched.depth
        masks = [searched.lidar_mask(result.valid) for result in out.results]
        transforms = searched.transforms
    else:
        dense = dense_inverse_depth(depth, FILL_SCALE, 'rotation')
        masks = [result.valid for result in out.results]
        transforms = [result.T_camk_camt for result in out.results]
    for (warped, confidence), mask, T, image_k in zip(buffers, masks, transforms, temporal):
        densify(FillInput(images[1], image_k, warped, mask, confidence, depth, T, K),
                dense=dense, in_place=True)
    times.append((time.perf_counter() - start) * 1e3)
    cpu.append((time.process_time() - start_cpu) * 1e3)


def _top_functions(profiler: Any, frames: int, count: int = 12) -> list:
    """Return [[function, own ms per frame], ...] of the ``count`` costliest functions."""
    import pstats
    stats = pstats.Stats(profiler).stats    # {(file, line, name): (cc, nc, tt, ct, callers)}
    rows = sorted(((tt, f'{Path(file).name}:{line}({name})' if line else name)
                   for (file, line, name), (_, _, tt, _, _) in stats.items()), reverse=True)
    return [[name, 1e3 * tt / frames] for tt, name in rows[:count]]


def run_flow_bench(args: argparse.Namespace) -> int:
    """Run ``bench flow`` and print the table."""
    data = args.data if args.data is not None else default_drive()
    result = flow_bench(data, args.repeat, args.frames, profile=args.profile)
    width, height = result['size']
    print(f'{data}: {width}x{height}, {result["points_in_image_median"]:.0f} merged points in '
          f'the image (median), {result["cpus"]} CPUs, cv2 threads {result["cv2_threads"]}')
    for name in ('frontend', 'frontend threads=2', 'frontend spread=flow',
                 'frontend+confidence+depth', 'frontend+confidence+depth+refine',
                 NODE_FRONTEND, FILL, SEARCHED, FULL, ODOMETRY, ODOMETRY_FRUSTUM, PRIOR,
                 'dis_ultrafast', 'dis_medium'):
        r = result[name]
        print(f'  {name:33s} median {r["median_ms"]:8.2f} ms  p90 {r["p90_ms"]:8.2f} ms  '
              f'CPU median {r["cpu_median_ms"]:8.2f} ms  ({r["frames"]} frames)')
    print(f'  DIS medium / front-end: {result["ratio_dis_medium_over_frontend"]:.1f}x, '
          f'DIS ultrafast / front-end: {result["ratio_dis_ultrafast_over_frontend"]:.1f}x '
          f'(CPU time: {result["cpu_ratio_dis_medium_over_frontend"]:.1f}x, '
          f'{result["cpu_ratio_dis_ultrafast_over_frontend"]:.1f}x); DIS ultrafast / full '
          f'(node + fill), CPU time: {result["cpu_ratio_dis_ultrafast_over_full"]:.2f}x')
    if 'profile' in result:
        print("  where the front-end's time goes (cProfile, own time per frame, profiled run):")
        for name, ms in result['profile']:
            print(f'    {ms:7.2f} ms  {name}')
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + '\n')
    return 0
