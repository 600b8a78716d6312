"""``sparse-enhance process BAG OUT_BAG --task T``: the node's enhancement offline, bag to bag.

Reads every message in record order, feeds the same :class:`~sparse_enhance.enhancer.Enhancer`
the node uses (no DDS, as fast as the CPU/GPU allows), and writes a new bag holding all input
messages plus ``<ns>/image_<task>_enhanced`` and its ``/camera_info``. The calibration comes
from ``--calibration`` or, by default, from the bag itself (``/tf_static`` and the input's
``camera_info``). The bag is written into a hidden sibling and renamed at the end (atomic).
"""

import argparse
import json

HELP = 'Enhance a bag offline with the node logic (no DDS): bag in, bag out.'

_SENSOR_TYPES = {'sensor_msgs/msg/PointCloud2': 'points', 'sensor_msgs/msg/Imu': 'imu',
                 'geometry_msgs/msg/TwistStamped': 'velocity'}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the process options to a parser."""
    parser.add_argument('bag', help='input rosbag2 (e.g. from sparse-enhance convert --degrade)')
    parser.add_argument('out_bag', help='output rosbag2 folder (must not exist unless --force)')
    parser.add_argument('--task', required=True, choices=('sr', 'deblur', 'denoise'))
    parser.add_argument('--input-topic', default=None,
                        help="degraded image topic (default: the bag's image_<task>_input)")
    parser.add_argument('--points-topic', default=None, help='default: the PointCloud2 topic')
    parser.add_argument('--imu-topic', default=None, help='default: the Imu topic')
    parser.add_argument('--velocity-topic', default=None, help='default: the TwistStamped topic')
    parser.add_argument('--calibration', default=None,
                        help='KITTI calibration folder or YAML (default: from the bag)')
    parser.add_argument('--weights', default='', help='weights file (default: shipped)')
    parser.add_argument('--fallback-weights', default='', metavar='F',
                        help='single-frame network of the frames without temporal data '
                             '(default: the shipped <task>_single.pt with the shipped weights, '
                             'the --weights network itself with a --weights file)')
    parser.add_argument('--ignore', action='append', default=[],
                        choices=('points', 'imu', 'velocity'),
                        help='leave a sensor stream out (repeatable; e.g. --ignore imu: every '
                             'frame takes the single-frame fallback)')
    parser.add_argument('--runtime', default='eager', choices=('eager', 'jit'))
    parser.add_argument('--mode', default='centered', choices=('centered', 'causal'))
    parser.add_argument('--block-size', type=int, default=None, help='default: per task')
    parser.add_argument('--num-sweeps', type=int, default=5)
    parser.add_argument('--egomotion', default='paper', choices=('paper', 'velocity'))
    parser.add_argument('--velocity-model', default='measured',
                        choices=('measured', 'nonholonomic'),
                        help='nonholonomic: forward speed only (real KITTI bags)')
    parser.add_argument('--device', default='cpu', choices=('cpu', 'cuda'))
    parser.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'))
    parser.add_argument('--force', action='store_true', help='replace an existing OUT_BAG')
    parser.add_argument('--json', default=None, metavar='F', help='also write the report here')


def run(args: argparse.Namespace) -> int:
    """Process the bag and print a report."""
    from sparse_enhance.enhancer import EnhancerConfig
    options = {'mode': args.mode, 'num_sweeps': args.num_sweeps, 'egomotion': args.egomotion,
               'device': args.device, 'weights': args.weights,
               'fallback_weights': args.fallback_weights, 'runtime': args.runtime,
               'velocity_model': args.velocity_model}
    if args.block_size is not None:
        options['block_size'] = args.block_size
    config = EnhancerConfig.for_task(args.task, **options)
    topics = {'input': args.input_topic, 'points': args.points_topic, 'imu': args.imu_topic,
              'velocity': args.velocity_topic}
    report = process_bag(args.bag, args.out_bag, config, topics=topics,
                         calibration=args.calibration, storage=args.storage, force=args.force,
                         ignore=args.ignore)
    for line in report_lines(report):
        print(line)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(report, f, indent=2)
    return 0


def enhanced_topic(input_topic: str, task: str) -> str:
    """Return the output topic of an input ('.../image_sr_input' -> '.../image_sr_enhanced')."""
    suffix = f'image_{task}_input'
    if input_topic.endswith(suffix):
        return input_topic[:-len(suffix)] + f'image_{task}_enhanced'
    return input_topic + '_enhanced'


def static_transform(edges: 'list[tuple[str, str, object]]', target: str, source: str):
    """Compose ``T_target_source`` (4x4) through a tree of (parent, child, T_parent_child).

    Args:
        edges: Static transforms.
        target: Frame the result maps into.
        source: Frame the result maps from.

    Returns:
        4x4 float64 numpy array.

    Raises:
        ConfigError: When the two frames are not connected.
    """
    import numpy as np

    from sparse_enhance.errors import ConfigError
    graph: dict[str, list[tuple[str, object]]] = {}
    for parent, child, T in edges:
        graph.setdefault(parent, []).append((child, T))               # T_parent_child
        graph.setdefault(child, []).append((parent, np.linalg.inv(T)))  # T_child_parent
    # Breadth-first from the target: T_target_node accumulates along the path.
    seen = {target: np.eye(4)}
    queue = [target]
    while queue:
        frame = queue.pop(0)
        for nxt, T in graph.get(frame, []):
            if nxt not in seen:
                seen[nxt] = seen[frame] @ T
                queue.append(nxt)
    if source not in seen:
        raise ConfigError(f'no static transform connects {source} to {target}')
    return seen[source]


def _topics(info: dict, task: str, given: dict) -> dict:
    from sparse_enhance.errors import ConfigError
    out = dict(given)
    if out['input'] is None:
        candidates = [t for t in info if t.endswith(f'/image_{task}_input')]
        if len(candidates) != 1:
            raise ConfigError(f'cannot tell the {task} input topic ({len(candidates)} '
                              f'image_{task}_input topics): use --input-topic')
        out['input'] = candidates[0]
    for msgtype, kind in _SENSOR_TYPES.items():
        if out[kind] is None:
            found = [t for t, i in info.items() if i.msgtype == msgtype]
            out[kind] = found[0] if len(found) == 1 else None
    for kind, topic in out.items():
        if topic is not None and topic not in info:
            raise ConfigError(f'{topic} ({kind}) is not in the bag')
    return out


def _camera_from_bag(bag, topics: dict):
    from rosbags.typesys import get_typestore, Stores

    from sparse_enhance import msgconv
    from sparse_enhance.enhancer import CameraModel
    from sparse_enhance.errors import ConfigError
    from sparse_enhance.player import bag_topics, iter_raw
    store = get_typestore(Stores.ROS2_JAZZY)
    info = bag_topics(bag)
    info_topic = topics['input'] + '/camera_info'
    if info_topic not in info:
        info_topic = topics['input'].rsplit('/', 1)[0] + '/camera_info'
    wanted = [t for t in (info_topic, '/tf_static', topics['input'], topics['points'],
                          topics['imu']) if t and t in info]
    frames: dict[str, str] = {}
    edges, K, size = [], None, None
    for topic, msgtype, _, raw in iter_raw(bag, wanted):
        if topic == '/tf_static':
            for tf in store.deserialize_cdr(raw, msgtype).transforms:
                edges.append((tf.header.frame_id, tf.child_frame_id,
                              msgconv.transform_to_matrix(tf)))
        elif topic == info_topic and K is None:
            K, size = msgconv.camera_info_to_K(store.deserialize_cdr(raw, msgtype))
        else:
            kind = next((k for k, t in topics.items() if t == topic), None)
            if kind is not None and kind not in frames:
                frames[kind] = store.deserialize_cdr(raw, msgtype).header.frame_id
        if K is not None and edges and len(frames) >= 3:
            break
    if K is None or not edges:
        raise ConfigError(f'{bag} lacks {info_topic if K is None else "/tf_static"}: '
                          'pass --calibration')
    camera = frames.get('input', 'camera_color_left')
    return CameraModel(K=K, size=size,
                       T_cam_lidar=static_transform(edges, camera, frames['points']),
                       T_cam_imu=static_transform(edges, camera, frames.get('imu', camera)))


def process_bag(bag, out_bag, config, *, topics: 'dict | None' = None,
                calibration: 'str | None' = None, storage: str = 'mcap', force: bool = False,
                progress: bool = True, ignore: 'tuple[str, ...] | list[str]' = ()) -> dict:
    """Enhance a bag's degraded image stream offline and write the result as a new bag.

    Args:
        bag: Input bag folder.
        out_bag: Output bag folder (atomic write).
        config: EnhancerConfig.
        topics: {'input', 'points', 'imu', 'velocity'} topic names; None entries are found by
            name (image_<task>_input) or message type.
        calibration: KITTI calibration folder or YAML; None: /tf_static + camera_info.
        storage: 'mcap' or 'sqlite3'.
        force: Replace an existing out_bag.
        progress: Show a tqdm bar.
        ignore: Sensor streams ('points', 'imu', 'velocity') not fed to the enhancer (they
            are still copied into the output bag).

    Returns:
        Report dict: frames in/out, fallback frames, frames per network that ran
        (``networks``), mean timings, fps, and PSNR/SSIM against image_raw when the bag has
        it (also per network: ``psnr_by_network``).

    Raises:
        DataError: Unreadable input, existing output without force, write failure.
        ConfigError: Missing topics or calibration.
    """
    from pathlib import Path
    import shutil
    import time

    import numpy as np
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    from tqdm import tqdm

    from sparse_enhance import msgconv
    from sparse_enhance.data import degrade
    from sparse_enhance.enhancer import Enhancer, load_camera_model
    from sparse_enhance.errors import DataError
    from sparse_enhance.player import bag_topics, score_image

    bag, out_bag = Path(bag), Path(out_bag)
    if out_bag.exists() and not force:
        raise DataError(out_bag, 'already exists (use --force to replace it)')
    info = bag_topics(bag)
    topics = _topics(info, config.task, topics or dict.fromkeys(
        ('input', 'points', 'imu', 'velocity')))
    camera = (load_camera_model(calibration) if calibration
              else _camera_from_bag(bag, topics))
    topics.update(dict.fromkeys(ignore))  # after the camera: it reads their frame_ids
    enhancer = Enhancer(config, camera)
    store = get_typestore(Stores.ROS2_JAZZY)
    factory = msgconv.RosbagsFactory(store)
    out_topic = enhanced_topic(topics['input'], config.task)
    raw_topic = next((t for t in info if t.endswith('/image_raw')), None)
    truth: dict[int, np.ndarray] = {}
    inputs: dict[int, np.ndarray] = {}
    scores, input_scores, timings, fallbacks = [], [], [], 0
    networks: dict[str, list[float]] = {}
    staging = out_bag.with_name(f'.{out_bag.name}.partial')
    shutil.rmtree(staging, ignore_errors=True)
    start = time.perf_counter()
    total = sum(i.count for i in info.values())
    try:
        with AnyReader([bag], default_typestore=store) as reader, \
                Writer(staging, version=9, storage_plugin=StoragePlugin[storage.upper()]) as w:
            conns = {}
            for c in reader.connections:
                if c.topic not in conns:
                    qos = getattr(c.ext, 'offered_qos_profiles', None) or []
                    conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=store,
                                                      offered_qos_profiles=list(qos))
            out_img = w.add_connection(out_topic, 'sensor_msgs/msg/Image', typestore=store)
            out_info = w.add_connection(out_topic + '/camera_info',
                                        'sensor_msgs/msg/CameraInfo', typestore=store)
            frame_ids: dict[int, str] = {}
            clock = [0]

            def write_results(results) -> None:
                nonlocal fallbacks
                for r in results:
                    stamp = r.stamp_ns
                    img = msgconv.numpy_to_image(r.image, 'rgb8', stamp_ns=stamp,
                                                 frame_id=frame_ids.get(stamp, ''),
                                                 factory=factory)
                    ci = msgconv.make_camera_info(
                        r.K, (r.image.shape[1], r.image.shape[0]), stamp_ns=stamp,
                        frame_id=frame_ids.get(stamp, ''), factory=factory)
                    w.write(out_img, clock[0], store.serialize_cdr(img, 'sensor_msgs/msg/Image'))
                    w.write(out_info, clock[0],
                            store.serialize_cdr(ci, 'sensor_msgs/msg/CameraInfo'))
                    timings.append(r.timings_ms.get('total', 0.0))
                    fallbacks += bool(r.fallback)
                    networks.setdefault(r.network, [])
                    if stamp in truth:
                        target = degrade.target_for(truth.pop(stamp), config.task)
                        if target.shape == r.image.shape:
                            scores.append(score_image(r.image, target))
                            networks[r.network].append(scores[-1][0])
                            base = inputs.pop(stamp)
                            if base.shape != target.shape:
                                base = degrade.upscale_bicubic(base, 4)
                            input_scores.append(score_image(base, target))

            for conn, t_ns, raw in tqdm(reader.messages(), total=total, desc='process',
                                        unit='msg', disable=not progress):
                clock[0] = max(clock[0], int(t_ns))
                w.write(conns[conn.topic], int(t_ns), raw)
                topic = conn.topic
                if topic not in topics.values() and topic != raw_topic:
                    continue
                msg = reader.deserialize(raw, conn.msgtype)
                if topic == raw_topic:
                    truth[msgconv.stamp_to_ns(msg.header.stamp)] = msgconv.image_to_rgb(msg)
                    continue
                if topic == topics['input']:
                    stamp = msgconv.stamp_to_ns(msg.header.stamp)
                    frame_ids[stamp] = msg.header.frame_id
                    image = msgconv.image_to_rgb(msg)
                    inputs[stamp] = image
                    enhancer.add_frame(stamp, image)
                elif topic == topics['points']:
                    enhancer.add_sweep(msgconv.stamp_to_ns(msg.header.stamp),
                                       msgconv.pointcloud2_to_numpy(msg))
                elif topic == topics['imu']:
                    s = msgconv.imu_to_sample(msg)
                    enhancer.add_imu(s.stamp_ns, s.angular_velocity, s.linear_acceleration,
                                     s.orientation_xyzw)
                elif topic == topics['velocity']:
                    stamp, linear, _ = msgconv.twist_to_velocity(msg)
                    enhancer.add_velocity(stamp, linear)
                write_results(enhancer.poll())
            write_results(enhancer.flush())
        out_bag.parent.mkdir(parents=True, exist_ok=True)
        if out_bag.exists():
            shutil.rmtree(out_bag)
        staging.rename(out_bag)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    wall = time.perf_counter() - start
    c = enhancer.counters
    report = {'bag': str(bag), 'out_bag': str(out_bag), 'task': config.task,
              'input_topic': topics['input'], 'output_topic': out_topic,
              'frames_in': c['frames_in'], 'frames_out': c['frames_out'],
              'dropped': c['dropped'], 'fallback_frames': fallbacks, 'resets': c['resets'],
              'networks': {name: len(p) for name, p in networks.items()},
              'wall_s': wall, 'fps': c['frames_out'] / wall if wall > 0 else 0.0,
              'enhance_ms_mean': float(np.mean(timings)) if timings else 0.0,
              'device': enhancer.device,
              'untrained': bool(enhancer.weights_metadata.get('untrained'))}
    if scores:
        report['psnr'] = float(np.mean([s[0] for s in scores]))
        report['ssim'] = float(np.mean([s[1] for s in scores]))
        report['input_psnr'] = float(np.mean([s[0] for s in input_scores]))
        report['input_ssim'] = float(np.mean([s[1] for s in input_scores]))
        report['psnr_by_network'] = {name: float(np.mean(p)) for name, p in networks.items()
                                     if p}
    return report


def report_lines(report: dict) -> list[str]:
    """Format a process report as text lines."""
    lines = [f"{report['bag']} -> {report['out_bag']} ({report['task']}, {report['device']}"
             f"{', untrained net' if report['untrained'] else ''})",
             f"  {report['input_topic']} -> {report['output_topic']}: "
             f"{report['frames_out']}/{report['frames_in']} frames, "
             f"{report['fallback_frames']} single-frame, {report['fps']:.2f} fps, "
             f"{report['enhance_ms_mean']:.1f} ms per frame"]
    by_network = report.get('psnr_by_network', {})
    for name, count in report.get('networks', {}).items():
        psnr = f', PSNR {by_network[name]:.2f} dB' if name in by_network else ''
        lines.append(f'  {name}: {count} frames{psnr}')
    if 'psnr' in report:
        lines.append(f"  vs image_raw: PSNR {report['psnr']:.2f} dB, SSIM {report['ssim']:.4f} "
                     f"(input {report['input_psnr']:.2f} dB / {report['input_ssim']:.4f})")
    return lines
