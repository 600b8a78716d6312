"""``sparse-enhance process BAG OUT_BAG --task T``: the node's enhancement offline, bag to bag.

Reads every message in record order, feeds the same
:class:`~sparse_enhance.pipeline.enhancer.Enhancer` the node uses (no DDS, as fast as the
CPU/GPU allows), and writes a new bag holding all input messages
plus ``<ns>/image_<task>_enhanced`` (``<input>_enhanced`` for an input topic of another
name) and its ``/camera_info``. BAG is a rosbag2 folder or a bare ``.mcap`` file (as
kitti2mcap writes). The calibration comes from ``--calibration`` or, by default, from the bag
itself (``/tf_static`` and the input's ``camera_info``). ``--degrade TASK`` takes a clean
camera (the bag's ``image_raw``), degrades each frame on the fly as ``convert --degrade`` does
(frame i: ``np.random.default_rng(seed + i)``), writes that stream as ``image_<task>_input``
and scores the output against the clean frames. The bag is written into a hidden sibling and
renamed at the end (atomic); a run that enhances no frame fails and writes nothing.
"""

import argparse
import json

from sparse_enhance.config import MODES, REFINE_MODES, RUNTIMES, TASKS

HELP = 'Enhance a bag offline with the node logic (no DDS): bag in, bag out.'

IMAGE = 'sensor_msgs/msg/Image'
# kind -> (message type, option that names the topic)
_KINDS = {'input': (IMAGE, '--input-topic'),
          'points': ('sensor_msgs/msg/PointCloud2', '--points-topic'),
          'imu': ('sensor_msgs/msg/Imu', '--imu-topic'),
          'velocity': ('geometry_msgs/msg/TwistStamped', '--velocity-topic')}
_CALIBRATION_HINT = ('pass --calibration (a KITTI calibration folder, a YAML with K, size, '
                     'T_cam_lidar and T_cam_imu, or kitti:2011_09_26)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the process options to a parser."""
    parser.add_argument('bag', help='input rosbag2 folder or bare .mcap file (e.g. from '
                        'sparse-enhance convert --degrade, or kitti2mcap)')
    parser.add_argument('out_bag', help='output rosbag2 folder (must not exist unless --force)')
    parser.add_argument('--task', default=None, choices=TASKS,
                        help='required unless --degrade names it')
    parser.add_argument('--degrade', default=None, metavar='TASK',
                        choices=TASKS,
                        help="degrade the bag's clean image_raw (or --input-topic) for TASK "
                             'on the fly and score the output against the clean frames')
    parser.add_argument('--seed', type=int, default=0,
                        help='--degrade: frame i uses seed + i (as convert --degrade)')
    parser.add_argument('--input-topic', default=None,
                        help="image topic to enhance (default: the bag's image_<task>_input; "
                             'with --degrade its image_raw)')
    parser.add_argument('--points-topic', default=None,
                        help='default: the one PointCloud2 topic')
    parser.add_argument('--imu-topic', default=None, help='default: the one Imu topic')
    parser.add_argument('--velocity-topic', default=None,
                        help='default: the one TwistStamped topic')
    parser.add_argument('--calibration', default=None,
                        help='KITTI calibration folder, YAML or kitti:2011_09_26 (default: '
                             "from the bag's /tf_static and camera_info)")
    parser.add_argument('--weights', default='', help='weights file (default: shipped)')
    parser.add_argument('--fallback-weights', default='', metavar='F',
                        help='single-frame network of the frames without temporal data '
                             '(default: the shipped <task>_single.pt with the shipped weights, '
                             'the --weights network itself with a --weights file)')
    parser.add_argument('--ignore', action='append', default=[],
                        choices=('points', 'imu', 'velocity'),
                        help='leave a sensor stream out (repeatable; e.g. --ignore imu: every '
                             'frame takes the single-frame fallback)')
    parser.add_argument('--runtime', default='eager', choices=RUNTIMES)
    parser.add_argument('--mode', default='centered', choices=MODES,
                        help='temporal frames (default centered; centered5 takes the shipped '
                             '4-frame weights where they exist: denoise)')
    parser.add_argument('--block-size', type=int, default=None, help='default: per task')
    parser.add_argument('--num-sweeps', type=int, default=5)
    parser.add_argument('--feedback', type=float, default=None, metavar='GAIN',
                        help='recursive temporal feedback gain (default: per task, denoise '
                             '0.75; 0: off)')
    parser.add_argument('--feedback-clamp', type=int, default=None, metavar='LEVELS',
                        help='levels the feedback clamp is widened by (default 4)')
    parser.add_argument('--fill-search', default='on', choices=('on', 'off'),
                        help="the fill's epipolar search (default on; core/epipolar.py)")
    parser.add_argument('--refine', default='none', choices=REFINE_MODES,
                        help="photometric refinement of each frame pair's ego-motion (default "
                        'none; core/refine.py)')
    parser.add_argument('--egomotion', default='paper', choices=('paper', 'velocity'))
    parser.add_argument('--velocity-source', default='auto', choices=('auto', 'topic', 'lidar'),
                        help='auto: LiDAR odometry until the bag gives a velocity; lidar: '
                        'ignore the velocity topic (a robot without one)')
    parser.add_argument('--velocity-model', default='measured',
                        choices=('measured', 'nonholonomic'),
                        help='nonholonomic: forward speed only (real KITTI bags)')
    parser.add_argument('--device', default='cpu', choices=('cpu', 'cuda'))
    parser.add_argument('--storage', default='mcap', choices=('mcap', 'sqlite3'))
    parser.add_argument('--force', action='store_true', help='replace an existing OUT_BAG')
    parser.add_argument('--json', default=None, metavar='F', help='also write the report here')


def run(args: argparse.Namespace) -> int:
    """Process the bag and print a report."""
    from sparse_enhance.pipeline.enhancer_config import EnhancerConfig
    from sparse_enhance.errors import ConfigError
    task = args.task or args.degrade
    if task is None:
        raise ConfigError('--task is required (or --degrade TASK for a clean-camera bag)')
    if args.degrade and args.degrade != task:
        raise ConfigError(f'--degrade {args.degrade} and --task {task} differ')
    options = {'mode': args.mode, 'num_sweeps': args.num_sweeps, 'egomotion': args.egomotion,
               'device': args.device, 'weights': args.weights,
               'fallback_weights': args.fallback_weights, 'runtime': args.runtime,
               'velocity_model': args.velocity_model, 'velocity_source': args.velocity_source,
               'fill_search': args.fill_search == 'on', 'refine': args.refine}
    for name in ('block_size', 'feedback', 'feedback_clamp'):
        if getattr(args, name) is not None:
            options[name] = getattr(args, name)
    config = EnhancerConfig.for_task(task, **options)
    topics = {'input': args.input_topic, 'points': args.points_topic, 'imu': args.imu_topic,
              'velocity': args.velocity_topic}
    report = process_bag(args.bag, args.out_bag, config, topics=topics,
                         calibration=args.calibration, storage=args.storage, force=args.force,
                         degrade=bool(args.degrade), seed=args.seed, ignore=args.ignore)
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


def degraded_topic(clean_topic: str, task: str) -> str:
    """Return the topic ``--degrade`` writes ('/ns/image_raw' -> '/ns/image_<task>_input')."""
    return clean_topic.rsplit('/', 1)[0] + f'/image_{task}_input'


def static_transform(edges: 'list[tuple[str, str, object]]', target: str, source: str):
    """Compose ``T_target_source`` (4x4) through a tree of (parent, child, T_parent_child).

    Args:
        edges: Static transforms.
        target: Frame the result maps into.
        source: Frame the result maps from.

    Returns:
        4x4 float64 numpy array.

    Raises:
        ConfigError: When the two frames are not connected (the message lists the tree's
            frames).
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
        raise ConfigError(f'no static transform connects {source} to {target} (the tree has '
                          f'the frames {", ".join(sorted(graph)) or "none"})')
    return seen[source]


def _of_type(info: dict, msgtype: str) -> str:
    return ', '.join(sorted(t for t, i in info.items() if i.msgtype == msgtype)) or 'none'


def _find_input(info: dict, task: str, degrade: bool) -> str:
    from sparse_enhance.errors import ConfigError
    suffix = '/image_raw' if degrade else f'/image_{task}_input'
    candidates = [t for t, i in info.items() if t.endswith(suffix) and i.msgtype == IMAGE]
    if len(candidates) == 1:
        return candidates[0]
    what = 'clean image_raw' if degrade else f'{task} input (image_{task}_input)'
    hint = ''
    clean = [t for t, i in info.items() if t.endswith('/image_raw') and i.msgtype == IMAGE]
    if not degrade and clean:
        hint = (f'; a clean camera ({clean[0]}): --degrade {task} degrades it on the fly and '
                'scores against it, --input-topic enhances it as it is')
    raise ConfigError(f'cannot tell the {what} topic ({len(candidates)} candidates; image '
                      f'topics in the bag: {_of_type(info, IMAGE)}): use --input-topic{hint}')


def _topics(info: dict, task: str, given: dict, degrade: bool = False) -> dict:
    """Resolve and check the topics: input by name, sensors by type (the one of its type)."""
    from sparse_enhance.errors import ConfigError
    out = dict(given)
    if out['input'] is None:
        out['input'] = _find_input(info, task, degrade)
    for kind, (msgtype, _) in _KINDS.items():
        if out[kind] is None:
            found = [t for t, i in info.items() if i.msgtype == msgtype]
            out[kind] = found[0] if len(found) == 1 else None
    for kind, topic in out.items():
        if topic is None:
            continue
        msgtype, option = _KINDS[kind]
        if topic not in info:
            raise ConfigError(f'{topic} ({option}) is not in the bag; its {msgtype} topics: '
                              f'{_of_type(info, msgtype)}')
        if info[topic].msgtype != msgtype:
            raise ConfigError(f'{topic} ({option}) is a {info[topic].msgtype} topic, not '
                              f'{msgtype}; its {msgtype} topics: '
                              f'{_of_type(info, msgtype)}')
    if degrade and degraded_topic(out['input'], task) in info:
        raise ConfigError(f'the bag already holds {degraded_topic(out["input"], task)}: '
                          'process it without --degrade')
    return out


def _camera_from_bag(bag, topics: dict):
    from rosbags.typesys import get_typestore, Stores

    from sparse_enhance.ros import msgconv
    from sparse_enhance.pipeline.calibration import CameraModel
    from sparse_enhance.errors import ConfigError
    from sparse_enhance.ros.baginfo import bag_topics, iter_raw
    store = get_typestore(Stores.ROS2_JAZZY)
    info = bag_topics(bag)
    info_topic = topics['input'] + '/camera_info'
    if info_topic not in info:
        info_topic = topics['input'].rsplit('/', 1)[0] + '/camera_info'
    wanted = [t for t in (info_topic, '/tf_static', topics['input'], topics['points'],
                          topics['imu']) if t and t in info]
    frames: dict[str, str] = {}
    edges, K, size = [], None, None
    sensors = sum(topics[k] is not None for k in ('input', 'points', 'imu'))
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
        if K is not None and edges and len(frames) >= sensors:
            break
    if K is None or not edges:
        raise ConfigError(f'{bag} lacks {info_topic if K is None else "/tf_static"}: '
                          f'{_CALIBRATION_HINT}')
    camera = frames.get('input', 'camera_color_left')

    def transform(kind: str):
        frame = frames.get(kind, camera)
        try:
            return static_transform(edges, camera, frame)
        except ConfigError as exc:
            raise ConfigError(f'{bag}: /tf_static: {exc}; {frame} is the frame_id of '
                              f'{topics[kind]}: {_CALIBRATION_HINT}') from None

    return CameraModel(K=K, size=size, T_cam_lidar=transform('points'),
                       T_cam_imu=transform('imu'))


def process_bag(bag, out_bag, config, *, topics: 'dict | None' = None,
                calibration: 'str | None' = None, storage: str = 'mcap', force: bool = False,
                progress: bool = True, degrade: bool = False, seed: int = 0,
                ignore: 'tuple[str, ...] | list[str]' = ()) -> dict:
    """Enhance a bag's degraded image stream offline and write the result as a new bag.

    Args:
        bag: Input bag folder, or a bare ``.mcap`` file.
        out_bag: Output bag folder (atomic write; its data file is ``<name>.mcap`` / ``.db3``).
        config: EnhancerConfig.
        topics: {'input', 'points', 'imu', 'velocity'} topic names; None entries are found by
            name (image_<task>_input; with ``degrade`` image_raw) or message type.
        calibration: KITTI calibration folder or YAML; None: /tf_static + camera_info.
        storage: 'mcap' or 'sqlite3'.
        force: Replace an existing out_bag.
        progress: Show a tqdm bar.
        degrade: The input is a clean camera: degrade frame i with
            ``degrade.degrade(image, task, rng=np.random.default_rng(seed + i))``, write it as
            ``<ns>/image_<task>_input`` (and its camera_info), enhance it, and score the output
            against the clean frame.
        seed: Base seed of ``degrade``.
        ignore: Sensor streams ('points', 'imu', 'velocity') not fed to the enhancer (they
            are still copied into the output bag).

    Returns:
        Report dict: frames in/out, fallback frames, frames per network that ran
        (``networks``), mean timings, fps, and PSNR/SSIM against the clean frames (the bag's
        image_raw, or the input itself with ``degrade``; also per network:
        ``psnr_by_network``).

    Raises:
        DataError: Unreadable input, existing output without force, write failure, or no
            frame enhanced (then nothing is written).
        ConfigError: Missing or wrong-type topics, or missing calibration.
    """
    from pathlib import Path
    import time

    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    from tqdm import tqdm

    from sparse_enhance.ros import msgconv
    from sparse_enhance.ros.bagio import staged_bag
    from sparse_enhance.data import degrade as degrade_mod
    from sparse_enhance.pipeline.calibration import load_camera_model
    from sparse_enhance.pipeline.enhancer import Enhancer
    from sparse_enhance.errors import DataError
    from sparse_enhance.ros.baginfo import bag_topics

    bag, out_bag = Path(bag), Path(out_bag)
    if (out_bag.exists() or out_bag.is_symlink()) and not force:
        raise DataError(out_bag, 'already exists (use --force to replace it)')
    info = bag_topics(bag)
    task = config.task
    topics = _topics(info, task, topics or dict.fromkeys(_KINDS), degrade)
    camera = (load_camera_model(calibration) if calibration
              else _camera_from_bag(bag, topics))
    fed = dict(topics)
    fed.update(dict.fromkeys(ignore))  # after the camera: it reads their frame_ids
    enhancer = Enhancer(config, camera)
    store = get_typestore(Stores.ROS2_JAZZY)
    factory = msgconv.RosbagsFactory(store)
    low_topic = degraded_topic(topics['input'], task) if degrade else None
    out_topic = enhanced_topic(low_topic or topics['input'], task)
    # Ground truth: the clean frames the input was made from, never the input itself.
    raw_topic = None if degrade else next(
        (t for t in info if t.endswith('/image_raw') and t != topics['input']), None)
    start = time.perf_counter()
    total = sum(i.count for i in info.values())
    with staged_bag(out_bag, force=force) as staging, \
            AnyReader([bag], default_typestore=store) as reader, \
            Writer(staging, version=9, storage_plugin=StoragePlugin[storage.upper()]) as w:
        conns = _copy_connections(reader, w, store, info)
        low = _ImageWriter(w, store, factory, low_topic) if degrade else None
        K_low = degrade_mod.degraded_intrinsics(camera.K, task) if degrade else None
        sink = _Results(task, _ImageWriter(w, store, factory, out_topic))
        feeder = _Feeder(enhancer, topics, fed, raw_topic, sink, seed=seed, low=low,
                         K_low=K_low)
        for conn, t_ns, raw in tqdm(reader.messages(), total=total, desc='process',
                                    unit='msg', disable=not progress):
            sink.clock = max(sink.clock, int(t_ns))
            w.write(conns[conn.topic], int(t_ns), raw)
            if conn.topic in topics.values() or conn.topic == raw_topic:
                if feeder.feed(conn.topic, reader.deserialize(raw, conn.msgtype), int(t_ns)):
                    sink.write(enhancer.poll())
        sink.write(enhancer.flush())
        c = enhancer.counters
        if c['frames_out'] == 0:
            raise DataError(bag, f'no frame enhanced, nothing written: {topics["input"]} '
                            + (f'gave {c["frames_in"]} frames and none came out'
                               if c['frames_in'] else 'holds no message'))
    names = {'input_topic': topics['input'], 'degraded_topic': low_topic,
             'output_topic': out_topic,
             'ground_truth_topic': topics['input'] if degrade else raw_topic, 'topics': topics}
    return _report(bag, out_bag, task, names, enhancer, sink, time.perf_counter() - start)


def _copy_connections(reader, writer, store, info: dict) -> dict:
    """Add every input topic to the output bag with its offered QoS: {topic: connection}."""
    from sparse_enhance.ros.bagio import offered_qos

    conns = {}
    for c in reader.connections:
        if c.topic not in conns:
            qos = list(getattr(c.ext, 'offered_qos_profiles', None) or [])
            if not qos and info[c.topic].latched:
                qos = [offered_qos('transient_local')]  # /tf_static of a QoS-less bag
            conns[c.topic] = writer.add_connection(c.topic, c.msgtype, typestore=store,
                                                   offered_qos_profiles=qos)
    return conns


class _ImageWriter:
    """Writes one image topic and its ``/camera_info`` into an output bag."""

    def __init__(self, writer, store, factory, topic: str) -> None:
        self.writer, self.store, self.factory = writer, store, factory
        self.image_conn = writer.add_connection(topic, IMAGE, typestore=store)
        self.info_conn = writer.add_connection(topic + '/camera_info',
                                               'sensor_msgs/msg/CameraInfo', typestore=store)

    def write(self, image, K, stamp: int, frame_id: str, t_ns: int) -> None:
        """Write an (H, W, 3) uint8 RGB image and its camera_info (3x3 ``K``) at ``t_ns``."""
        from sparse_enhance.ros import msgconv

        img = msgconv.numpy_to_image(image, 'rgb8', stamp_ns=stamp, frame_id=frame_id,
                                     factory=self.factory)
        ci = msgconv.make_camera_info(K, (image.shape[1], image.shape[0]), stamp_ns=stamp,
                                      frame_id=frame_id, factory=self.factory)
        self.writer.write(self.image_conn, t_ns, self.store.serialize_cdr(img, IMAGE))
        self.writer.write(self.info_conn, t_ns,
                          self.store.serialize_cdr(ci, 'sensor_msgs/msg/CameraInfo'))


class _Results:
    """Writes the enhanced frames and scores them against the clean frames they came from.

    Attributes:
        truth: Stamp (ns) -> clean (H, W, 3) uint8 frame, until its result is scored.
        inputs: Stamp (ns) -> the enhancer's input frame, until its result is written.
        frame_ids: Stamp (ns) -> frame_id of the input image.
        clock: Latest bag time (ns) read so far: the results' bag time.
        scores: (PSNR, SSIM) per scored output; ``input_scores`` those of its input.
        timings: Total enhance milliseconds per output.
        fallbacks: Outputs of the single-frame fallback.
        networks: Network name -> PSNR of each of its scored outputs.
    """

    def __init__(self, task: str, out: _ImageWriter) -> None:
        self.task, self.out = task, out
        self.truth: dict = {}
        self.inputs: dict = {}
        self.frame_ids: dict[int, str] = {}
        self.clock = 0
        self.scores: list = []
        self.input_scores: list = []
        self.timings: list[float] = []
        self.fallbacks = 0
        self.networks: dict[str, list[float]] = {}

    def write(self, results) -> None:
        """Write and score the Enhancer's results."""
        from sparse_enhance.data import degrade as degrade_mod
        from sparse_enhance.metrics import psnr_ssim

        for r in results:
            stamp = r.stamp_ns
            self.out.write(r.image, r.K, stamp, self.frame_ids.get(stamp, ''), self.clock)
            self.timings.append(r.timings_ms.get('total', 0.0))
            self.fallbacks += bool(r.fallback)
            self.networks.setdefault(r.network, [])
            base = self.inputs.pop(stamp, None)
            if stamp in self.truth:
                target = degrade_mod.target_for(self.truth.pop(stamp), self.task)
                if target.shape == r.image.shape and base is not None:
                    self.scores.append(psnr_ssim(r.image, target))
                    self.networks[r.network].append(self.scores[-1][0])
                    if base.shape != target.shape:
                        base = degrade_mod.upscale_bicubic(base, 4)
                    self.input_scores.append(psnr_ssim(base, target))


class _Feeder:
    """Feeds a bag's sensor messages to the Enhancer (degrading the camera with ``low``)."""

    def __init__(self, enhancer, topics: dict, fed: dict, raw_topic: 'str | None',
                 results: _Results, *, seed: int, low: '_ImageWriter | None',
                 K_low) -> None:
        self.enhancer, self.topics, self.fed = enhancer, topics, fed
        self.raw_topic, self.results = raw_topic, results
        self.seed, self.low, self.K_low = seed, low, K_low
        self.frame_index = 0

    def feed(self, topic: str, msg, t_ns: int) -> bool:
        """Feed one message; False for a clean frame (ground truth only: nothing to poll)."""
        from sparse_enhance.ros import msgconv

        enhancer, fed = self.enhancer, self.fed
        if topic == self.topics['input']:
            self._add_frame(msg, t_ns)
        elif topic == self.raw_topic:
            self.results.truth[msgconv.stamp_to_ns(msg.header.stamp)] = \
                msgconv.image_to_rgb(msg)
            return False
        elif topic == fed['points']:
            enhancer.add_sweep(msgconv.stamp_to_ns(msg.header.stamp),
                               msgconv.pointcloud2_to_numpy(msg))
        elif topic == fed['imu']:
            s = msgconv.imu_to_sample(msg)
            enhancer.add_imu(s.stamp_ns, s.angular_velocity, s.linear_acceleration,
                             s.orientation_xyzw)
        elif topic == fed['velocity']:
            stamp, linear, _ = msgconv.twist_to_velocity(msg)
            enhancer.add_velocity(stamp, linear)
        return True

    def _add_frame(self, msg, t_ns: int) -> None:
        import numpy as np

        from sparse_enhance.ros import msgconv
        from sparse_enhance.data import degrade as degrade_mod

        stamp = msgconv.stamp_to_ns(msg.header.stamp)
        self.results.frame_ids[stamp] = msg.header.frame_id
        image = msgconv.image_to_rgb(msg)
        if self.low is not None:
            self.results.truth[stamp] = image
            image = degrade_mod.degrade(image, self.results.task,
                                        rng=np.random.default_rng(self.seed + self.frame_index))
            self.low.write(image, self.K_low, stamp, msg.header.frame_id, t_ns)
        self.frame_index += 1
        self.results.inputs[stamp] = image
        self.enhancer.add_frame(stamp, image)


def _report(bag, out_bag, task: str, names: dict, enhancer, results: _Results,
            wall: float) -> dict:
    """Build the report of :func:`process_bag` (``names``: its topic entries)."""
    import numpy as np

    c = enhancer.counters
    report = {'bag': str(bag), 'out_bag': str(out_bag), 'task': task, **names,
              'frames_in': c['frames_in'], 'frames_out': c['frames_out'],
              'dropped': c['dropped'], 'fallback_frames': results.fallbacks,
              'resets': c['resets'],
              'networks': {name: len(p) for name, p in results.networks.items()},
              'wall_s': wall, 'fps': c['frames_out'] / wall if wall > 0 else 0.0,
              'enhance_ms_mean': float(np.mean(results.timings)) if results.timings else 0.0,
              'device': enhancer.device,
              'untrained': bool(enhancer.weights_metadata.get('untrained'))}
    scores, input_scores = results.scores, results.input_scores
    if scores:
        report['psnr'] = float(np.mean([s[0] for s in scores]))
        report['ssim'] = float(np.mean([s[1] for s in scores]))
        report['input_psnr'] = float(np.mean([s[0] for s in input_scores]))
        report['input_ssim'] = float(np.mean([s[1] for s in input_scores]))
        report['psnr_by_network'] = {name: float(np.mean(p))
                                     for name, p in results.networks.items() if p}
    return report


def report_lines(report: dict) -> list[str]:
    """Format a process report as text lines."""
    source = (f"{report['input_topic']} degraded into {report['degraded_topic']}"
              if report.get('degraded_topic') else report['input_topic'])
    lines = [f"{report['bag']} -> {report['out_bag']} ({report['task']}, {report['device']}"
             f"{', untrained net' if report['untrained'] else ''})",
             f"  {source} -> {report['output_topic']}: "
             f"{report['frames_out']}/{report['frames_in']} frames, "
             f"{report['fallback_frames']} single-frame, {report['fps']:.2f} fps, "
             f"{report['enhance_ms_mean']:.1f} ms per frame"]
    by_network = report.get('psnr_by_network', {})
    for name, count in report.get('networks', {}).items():
        psnr = f', PSNR {by_network[name]:.2f} dB' if name in by_network else ''
        lines.append(f'  {name}: {count} frames{psnr}')
    if 'psnr' in report:
        lines.append(f"  vs {report['ground_truth_topic']}: PSNR {report['psnr']:.2f} dB, "
                     f"SSIM {report['ssim']:.4f} (input {report['input_psnr']:.2f} dB / "
                     f"{report['input_ssim']:.4f})")
    elif not report.get('ground_truth_topic'):
        lines.append('  no PSNR: the bag has no clean frames beside the input (a clean '
                     'camera: --degrade TASK degrades it and scores against it)')
    return lines
