"""``sparse-enhance demo``: the whole story, end to end, on a synthetic or a real KITTI drive.

1. Synthesize a drive with ground truth (``synth``), or take a real one (``--kitti DRIVE``).
2. Convert it to a rosbag2 with the degraded input streams (``convert --degrade``) and print
   the bag's summary; write ``preview.png`` (the frame with its LiDAR sweep projected).
3. For each task: start the real ``enhance_node`` as its own process (real DDS), replay the bag
   through it at the recorded rate (``replay --wait-for``), record its output into a bag, print
   the report (input vs enhanced PSNR/SSIM, fps, latency) and write
   ``<task>_side_by_side.png`` (input | enhanced | ground truth).

Everything lands under ``--out`` (default ``out/demo``).
"""

import argparse
from pathlib import Path
from typing import Any, Sequence

from sparse_enhance.config import TASKS

HELP = 'Run the whole pipeline end to end: synth/KITTI drive -> bag -> node -> report + PNGs.'

_NS = '/kitti/camera_color_left'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the demo options to a parser."""
    parser.add_argument('--task', choices=TASKS + ('all',), default='all',
                        help='task to run (default: all three)')
    parser.add_argument('--kitti', default=None, metavar='DRIVE',
                        help='use this real KITTI drive folder instead of a synthetic one')
    parser.add_argument('--frames', type=int, default=12,
                        help='frames to synthesize / convert (default 12)')
    parser.add_argument('--seed', type=int, default=1001,
                        help='synthetic drive seed (default 1001; seeds >= 1000 are held out of '
                             'training)')
    parser.add_argument('--moving', type=int, default=1,
                        help='moving vehicles in the synthetic drive (default 1)')
    parser.add_argument('--rate', type=float, default=1.0, help='replay rate (default 1 = 10 Hz)')
    parser.add_argument('--out', default='out/demo', help='output folder (default out/demo)')
    parser.add_argument('--node-timeout', type=float, default=120.0,
                        help='seconds to wait for the node to come up and drain')


def _tasks(choice: str) -> tuple:
    return TASKS if choice == 'all' else (choice,)


def wait_until(predicate: Any, timeout_s: float, *, node: Any = None) -> bool:
    """Poll ``predicate()`` every 50 ms until it holds or ``timeout_s`` passes.

    Args:
        predicate: Callable returning a bool.
        timeout_s: Longest wait, seconds.
        node: A subprocess.Popen (the node): give up at once when it has exited.

    Returns:
        The predicate's last value.
    """
    import time
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        if node is not None and node.poll() is not None:
            return False
        time.sleep(0.05)
    return bool(predicate())


def check_node_params(params: Sequence[str]) -> None:
    """Raise ConfigError unless every ``--params`` entry is a ROS ``K:=V`` override."""
    from sparse_enhance.errors import ConfigError
    for param in params:
        if ':=' not in param:
            raise ConfigError(f'--params entries are K:=V, got {param!r}')


def stop_node(node: Any, timeout_s: float = 20.0) -> None:
    """Stop an ``enhance_node`` process (a subprocess.Popen): SIGINT, then kill after a wait."""
    import signal
    import subprocess
    node.send_signal(signal.SIGINT)
    try:
        node.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        node.kill()
        node.wait()


def node_command(task: str, python: str, velocity_model: 'str | None' = None) -> list:
    """Return the command line that starts ``enhance_node`` for a task on the converted bag.

    Args:
        task: sr, deblur or denoise.
        python: The Python interpreter to run it with.
        velocity_model: Overrides the params file's (the drive's
            ``KittiDrive.velocity_model``: synthetic velocities are exact).

    Returns:
        argv, with the ``--params-file`` of ``config/<task>.yaml`` and the topic remaps.
    """
    from sparse_enhance.tools.process import enhanced_topic
    params = Path(__file__).resolve().parents[2] / 'config' / f'{task}.yaml'
    args = [python, '-m', 'sparse_enhance.ros.node', '--ros-args']
    if params.is_file():
        args += ['--params-file', str(params)]
    args += ['-p', f'task:={task}']
    if velocity_model is not None:
        args += ['-p', f'velocity_model:={velocity_model}']
    image_in = f'{_NS}/image_{task}_input'
    out = enhanced_topic(image_in, task)
    remaps = {
        'image': image_in,
        'camera_info': f'{image_in}/camera_info',
        'points': '/kitti/velo/pointcloud',
        'imu': '/kitti/oxts/imu',
        'velocity': '/kitti/oxts/gps/vel',
        'image_enhanced': out,
        'camera_info_enhanced': f'{out}/camera_info',
    }
    for name, topic in remaps.items():
        args += ['-r', f'{name}:={topic}']
    return args


def _preview(drive_dir: Path, out_png: Path) -> None:
    """Write the middle frame with its LiDAR sweep projected (colour = depth) beside it."""
    import cv2
    import numpy as np

    from sparse_enhance.core.projection import project_points, transform_rows
    from sparse_enhance.data.kitti import KittiDrive

    drive = KittiDrive(drive_dir)
    index = drive.num_frames // 2
    image = drive.image(index)
    points_cam = transform_rows(drive.calib.T_cam2_velo,
                                np.ascontiguousarray(drive.scan(index)[:, :3].T)).T
    uv, depth, _ = project_points(points_cam, drive.calib.K, drive.calib.image_size)
    overlay = (image * 0.5).astype(np.uint8)
    col = np.clip(np.round(uv[:, 0]).astype(int), 0, image.shape[1] - 1)
    row = np.clip(np.round(uv[:, 1]).astype(int), 0, image.shape[0] - 1)
    order = np.argsort(-depth)
    shade = np.clip(255 * (1 - depth[order] / 60.0), 0, 255).astype(np.uint8)
    colours = cv2.applyColorMap(shade[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]
    overlay[row[order], col[order]] = colours
    _write_png(out_png, np.concatenate([image, overlay], axis=0))


def _write_png(path: Path, rgb) -> None:
    import os

    import cv2

    from sparse_enhance.errors import DataError

    path.parent.mkdir(parents=True, exist_ok=True)
    ok, data = cv2.imencode('.png', rgb[..., ::-1])
    if not ok:
        raise DataError(path, 'PNG encoding failed')
    tmp = path.with_name(f'.{path.name}.tmp')
    tmp.write_bytes(data.tobytes())
    os.replace(tmp, path)


def _side_by_side(bag: Path, recorded: Path, task: str, out_png: Path) -> 'int | None':
    """Write input / enhanced / ground truth for the middle recorded frame; return its stamp."""
    import cv2
    import numpy as np

    from sparse_enhance.ros import msgconv
    from sparse_enhance.ros.bagio import iter_bag_messages
    from sparse_enhance.data import degrade
    from sparse_enhance.tools.process import enhanced_topic

    image_in = f'{_NS}/image_{task}_input'
    out_topic = enhanced_topic(image_in, task)
    enhanced = {msgconv.stamp_to_ns(msg.header.stamp): msg
                for _, _, _, msg in iter_bag_messages(recorded, [out_topic])}
    if not enhanced:
        return None
    stamps = sorted(enhanced)
    stamp = stamps[len(stamps) // 2]
    inputs, raws = {}, {}
    for topic, _, _, msg in iter_bag_messages(bag, [image_in, f'{_NS}/image_raw']):
        if msgconv.stamp_to_ns(msg.header.stamp) == stamp:
            (inputs if topic == image_in else raws)[topic] = msg
    if not inputs or not raws:
        return None
    degraded = msgconv.image_to_rgb(next(iter(inputs.values())))
    truth = degrade.target_for(msgconv.image_to_rgb(next(iter(raws.values()))), task)
    if task == 'sr':
        degraded = degrade.upscale_bicubic(degraded, 4)
    out = msgconv.image_to_rgb(enhanced[stamp])
    h = min(degraded.shape[0], out.shape[0], truth.shape[0])
    w = min(degraded.shape[1], out.shape[1], truth.shape[1])
    panels = []
    for label, image in (('input (degraded)', degraded), ('enhanced', out),
                         ('ground truth', truth)):
        panel = np.array(image[:h, :w], dtype=np.uint8, order='C')
        cv2.putText(panel, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 0), 2,
                    cv2.LINE_AA)
        panels.append(panel)
    _write_png(out_png, np.concatenate(panels, axis=0))
    return stamp


def _run_task(task: str, bag: Path, out_dir: Path, args: argparse.Namespace,
              velocity_model: 'str | None' = None) -> dict:
    """Start the node for one task, replay the bag through it, and collect the report."""
    import json
    import subprocess
    import sys

    from sparse_enhance.errors import SparseEnhanceError
    from sparse_enhance.tools import replay
    from sparse_enhance.tools.process import enhanced_topic
    from sparse_enhance.ros.transport import transport_env

    out_topic = enhanced_topic(f'{_NS}/image_{task}_input', task)
    recorded = out_dir / f'{task}_enhanced'
    report_json = out_dir / f'{task}_report.json'
    log_path = out_dir / f'{task}_node.log'
    for stale in (recorded, report_json):
        if stale.is_dir():
            import shutil
            shutil.rmtree(stale)
        elif stale.exists():
            stale.unlink()
    print(f'\n== {task}: enhance_node + replay (rate {args.rate}) ==', flush=True)
    with open(log_path, 'w') as log:
        node = subprocess.Popen(node_command(task, sys.executable, velocity_model), stdout=log,
                                stderr=subprocess.STDOUT, env=transport_env())
        try:
            replay_args = argparse.Namespace(
                bag=str(bag), rate=args.rate, loop=False, loops=1, start_offset=0.0,
                clock=False, remap=[], topics=_played_topics(task), record=[],
                out=str(recorded), wait_for=out_topic, wait_timeout=args.node_timeout,
                storage='mcap', json=str(report_json), no_quality=False)
            if node.poll() is not None:
                raise SparseEnhanceError(f'enhance_node exited at start; see {log_path}')
            replay.run(replay_args)
        finally:
            stop_node(node)
    report = json.loads(report_json.read_text())
    png = out_dir / f'{task}_side_by_side.png'
    stamp = _side_by_side(bag, recorded, task, png)
    if stamp is not None:
        print(f'side by side (input / enhanced / ground truth), stamp {stamp}: {png}')
    print(f'node log: {log_path}')
    return report


def _played_topics(task: str) -> list:
    image_in = f'{_NS}/image_{task}_input'
    # No /tf_static: the node takes its extrinsics from the calibration parameter (there is
    # no tf2_msgs wheel for rclpy), so playing it would only print a skip warning.
    return [image_in, f'{image_in}/camera_info', f'{_NS}/image_raw', '/kitti/velo/pointcloud',
            '/kitti/oxts/imu', '/kitti/oxts/gps/vel']


def run(args: argparse.Namespace) -> int:
    """Synthesize or take a drive, convert it, run the node on it per task, report."""
    from sparse_enhance.ros.bagio import convert_drive
    from sparse_enhance.errors import ConfigError

    if args.frames < 3:
        raise ConfigError(f'--frames must be >= 3, got {args.frames}')
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = _tasks(args.task)
    if args.kitti:
        drive_dir = Path(args.kitti)
        print(f'== real KITTI drive: {drive_dir} ==', flush=True)
    else:
        from sparse_enhance.data.synthetic import generate_drive
        drive_dir = out_dir / f'synthetic_seed{args.seed}'
        print(f'== synthesizing {args.frames} frames (seed {args.seed}, {args.moving} moving) '
              f'-> {drive_dir} ==', flush=True)
        generate_drive(drive_dir, frames=args.frames, seed=args.seed, moving=args.moving,
                       force=True)
    bag = out_dir / 'drive_bag'
    print(f'== converting -> {bag} (degraded inputs: {", ".join(tasks)}) ==', flush=True)
    summary = convert_drive(drive_dir, bag, degrade=tasks, frames=args.frames, force=True)
    for line in summary.lines():
        print(line)
    _preview(drive_dir, out_dir / 'preview.png')
    print(f'preview (frame | LiDAR projected, colour = depth): {out_dir / "preview.png"}')
    from sparse_enhance.data.kitti import KittiDrive
    velocity_model = KittiDrive(drive_dir).velocity_model
    for task in tasks:
        _run_task(task, bag, out_dir, args, velocity_model)
    return 0
