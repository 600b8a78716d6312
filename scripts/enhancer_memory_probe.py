"""Memory probe: the ROS-free Enhancer fed a converted drive, looped, and its RSS per pass.

Usage (docs/results.md, the soak section)::

    sparse-enhance convert DRIVE BAG --degrade sr
    .venv/bin/python scripts/enhancer_memory_probe.py sr BAG 200

The Enhancer runs with ``config/<task>.yaml``'s parameters and LiDAR odometry as its velocity
(the bag's velocity topic is not fed); every pass shifts the stamps by the bag's span plus one
frame, as ``bench node`` does, so the Enhancer sees one continuous drive. The freed C heap is
handed back (``malloc_trim``) before each RSS reading, as the node does every 10 s.
"""

import argparse
from dataclasses import fields
from pathlib import Path
import time

from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from sparse_enhance.pipeline.calibration import load_camera_model
from sparse_enhance.pipeline.enhancer import Enhancer
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig
from sparse_enhance.pipeline.monitor import release_free_memory
from sparse_enhance.ros import msgconv
import yaml


def _rss_mib() -> float:
    with open('/proc/self/status') as status:
        for line in status:
            if line.startswith('VmRSS'):
                return int(line.split()[1]) / 1024
    return 0.0


def _messages(bag: Path, task: str) -> list:
    """Return (kind, stamp_ns, data) of the bag's degraded frames, sweeps and IMU samples."""
    out = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic.endswith(f'image_{task}_input'):
                msg = reader.deserialize(raw, conn.msgtype)
                out.append(('frame', msgconv.stamp_to_ns(msg.header.stamp),
                            msgconv.image_to_rgb(msg)))
            elif conn.msgtype == 'sensor_msgs/msg/PointCloud2':
                msg = reader.deserialize(raw, conn.msgtype)
                out.append(('sweep', msgconv.stamp_to_ns(msg.header.stamp),
                            msgconv.pointcloud2_to_numpy(msg)))
            elif conn.msgtype == 'sensor_msgs/msg/Imu':
                s = msgconv.imu_to_sample(reader.deserialize(raw, conn.msgtype))
                out.append(('imu', s.stamp_ns, (s.angular_velocity, s.linear_acceleration)))
    return out


def main() -> None:
    """Run the probe and print frames out and RSS every ``--every`` passes."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('task', choices=('sr', 'deblur', 'denoise'))
    parser.add_argument('bag', type=Path)
    parser.add_argument('passes', type=int)
    parser.add_argument('--every', type=int, default=5)
    args = parser.parse_args()
    root = Path(__file__).resolve().parents[1]
    params = yaml.safe_load((root / 'config' / f'{args.task}.yaml').read_text())
    params = params['enhance_node']['ros__parameters']
    names = {f.name for f in fields(EnhancerConfig)} - {'task', 'velocity_source'}
    config = EnhancerConfig.for_task(args.task, velocity_source='lidar',
                                     **{k: v for k, v in params.items() if k in names})
    enhancer = Enhancer(config, load_camera_model('kitti:2011_09_26'))
    messages = _messages(args.bag, args.task)
    span = messages[-1][1] - messages[0][1] + 100_000_000
    frames_out, start = 0, time.monotonic()
    for n in range(args.passes):
        for kind, stamp, data in messages:
            if kind == 'frame':
                enhancer.add_frame(stamp + n * span, data)
            elif kind == 'sweep':
                enhancer.add_sweep(stamp + n * span, data)
            else:
                enhancer.add_imu(stamp + n * span, *data)
            frames_out += len(enhancer.poll())
        if n % args.every == 0:
            release_free_memory()
            print(f'pass {n}: {frames_out} frames out, RSS {_rss_mib():.1f} MiB, '
                  f'{time.monotonic() - start:.0f} s', flush=True)


if __name__ == '__main__':
    main()
