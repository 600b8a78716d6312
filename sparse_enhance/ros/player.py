"""Play a rosbag2 into the live ROS graph, record topics while playing, and report.

Like ``ros2 bag play``: messages keep their recorded timing (scaled by ``rate``), ``/tf_static``
(any topic recorded transient-local) is latched, ``/clock`` is published on request, and
topics can be remapped. Messages travel as the bag's raw CDR bytes (no Python conversion);
a topic whose message type rclpy cannot import (``tf2_msgs`` from the PyPI wheels) is skipped
with one warning. The :class:`Recorder` stores raw messages with their receive time; the
report pairs each recorded frame with the played frame of the same header stamp (latency,
output/input ratio) and, when the bag holds ``image_raw`` ground truth, scores recorded images
against it (PSNR, SSIM).
"""

from dataclasses import dataclass, field
import importlib
import logging
from pathlib import Path
import struct
import threading
import time
from typing import Any, Callable, Collection, Iterable, Sequence

import numpy as np

from sparse_enhance.config import TASKS
from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.metrics import psnr_ssim
from sparse_enhance.ros import msgconv

_LOG = logging.getLogger(__name__)
_NS = 1_000_000_000
LATCHED_TOPICS = ('/tf_static',)  # played latched even where the bag stores no QoS


def rclpy_message_class(msgtype: str) -> 'type | None':
    """Return the rclpy class of 'pkg/msg/Name', or None when it cannot be imported."""
    try:
        pkg, _, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError, ValueError):
        return None


def header_stamp_ns(raw: bytes) -> int:
    """Read the header stamp of a CDR-serialised message whose first field is a std_msgs/Header.

    Args:
        raw: The serialised message, with its 4-byte CDR encapsulation header.

    Returns:
        The stamp in int nanoseconds.

    Raises:
        DataError: If the buffer is too short or not CDR.
    """
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        raise DataError('<message>', 'not a CDR-serialised message with a header')
    sec, nanosec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
    return sec * _NS + nanosec


def restamp(raw: bytes, stamp_ns: int) -> bytes:
    """Return a copy of a CDR-serialised message with another header stamp.

    Args:
        raw: The serialised message (first field a std_msgs/Header), with its 4-byte CDR
            encapsulation header.
        stamp_ns: The new stamp, int nanoseconds (>= 0).

    Returns:
        The message bytes with the stamp replaced; every other byte unchanged.

    Raises:
        DataError: If the buffer is too short or not CDR.
    """
    header_stamp_ns(raw)
    out = bytearray(raw)
    struct.pack_into('<iI' if raw[1] == 1 else '>iI', out, 4, *divmod(int(stamp_ns), _NS))
    return bytes(out)


def parse_remaps(remaps: Sequence[str]) -> dict[str, str]:
    """Parse 'A:=B' topic remappings.

    Args:
        remaps: Strings 'FROM:=TO'.

    Returns:
        FROM -> TO.

    Raises:
        ConfigError: For a string without ':='.
    """
    out = {}
    for item in remaps:
        src, sep, dst = item.partition(':=')
        if not sep or not src or not dst:
            raise ConfigError(f'remap {item!r} is not FROM:=TO')
        out[src] = dst
    return out


@dataclass
class BagTopicInfo:
    """A topic of a bag: name, type, count, durability, whether messages start with a Header."""

    name: str
    msgtype: str
    count: int
    latched: bool
    has_header: bool


def bag_topics(path: 'Path | str') -> dict[str, BagTopicInfo]:
    """List the topics of a bag.

    A topic is latched when the bag offers it transient-local, or when the bag stores no QoS
    for it and it is one of ``LATCHED_TOPICS``.

    Args:
        path: Bag folder (MCAP or sqlite3) or a bare ``.mcap`` file.

    Returns:
        Topic name -> BagTopicInfo.

    Raises:
        DataError: The bag cannot be read.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        with AnyReader([Path(path)], default_typestore=store) as reader:
            out = {}
            for c in reader.connections:
                qos = getattr(c.ext, 'offered_qos_profiles', []) or []
                # A bag without stored QoS (a bare .mcap of kitti2mcap) still latches
                # /tf_static: tf2 subscribes to it transient-local.
                latched = any('transient_local' in str(getattr(q, 'durability', '')).lower()
                              for q in qos) or (not qos and c.topic in LATCHED_TOPICS)
                fields = reader.typestore.fielddefs.get(c.msgtype, ((), ()))[1]
                has_header = bool(fields) and fields[0][0] == 'header'
                prev = out.get(c.topic)
                count = c.msgcount + (prev.count if prev else 0)
                out[c.topic] = BagTopicInfo(c.topic, c.msgtype, count, latched, has_header)
            return out
    except (AnyReaderError, OSError) as exc:
        raise DataError(path, f'cannot read bag: {exc}') from None


def iter_raw(path: 'Path | str', topics: Iterable[str], start_ns: int = 0) -> Iterable:
    """Yield (topic, msgtype, bag_time_ns, raw CDR bytes) in record order from start_ns on."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import get_typestore, Stores
    wanted = set(topics)
    try:
        with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
            conns = [c for c in r.connections if c.topic in wanted]
            for conn, stamp, raw in r.messages(connections=conns, start=start_ns or None):
                yield conn.topic, conn.msgtype, int(stamp), bytes(raw)
    except (AnyReaderError, OSError) as exc:
        raise DataError(path, f'cannot read bag: {exc}') from None


def _qos(latched: bool, depth: int = 100) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if latched else depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


@dataclass
class Played:
    """What the player sent: per topic the count and header stamp -> wall times (ns) sent."""

    counts: dict[str, int] = field(default_factory=dict)
    sent_ns: dict[str, dict[int, list[int]]] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    loops: int = 0
    wall_s: float = 0.0


class Player:
    """Publish a bag's messages on a node with their recorded timing.

    Args:
        node: The rclpy node to publish from (spun elsewhere or not at all: publishing needs
            no executor).
        bag: Bag folder.
        topics: Topics to play (default all).
        remap: Bag topic -> published topic.
        rate: Playback speed factor (> 0).
        start_offset: Seconds of the bag to skip at the start.
        clock: Also publish /clock (rosgraph_msgs/Clock) with the bag time.
        warn: Where the one warning per skipped topic goes (default this module's logger).

    Raises:
        ConfigError: On a bad rate, offset or an unknown topic.
        DataError: The bag cannot be read.
    """

    def __init__(self, node: Any, bag: 'Path | str', *, topics: 'Sequence[str] | None' = None,
                 remap: 'dict[str, str] | None' = None, rate: float = 1.0,
                 start_offset: float = 0.0, clock: bool = False,
                 warn: 'Callable[[str], None] | None' = None) -> None:
        if not rate > 0:
            raise ConfigError(f'rate must be > 0, got {rate}')
        if start_offset < 0:
            raise ConfigError(f'start offset must be >= 0, got {start_offset}')
        self.node = node
        self.bag = Path(bag)
        self.info = bag_topics(self.bag)
        unknown = set(topics or ()) - set(self.info)
        if unknown:
            raise ConfigError(f'topic(s) not in {self.bag}: {", ".join(sorted(unknown))}')
        self.remap = dict(remap or {})
        self.rate = rate
        self.start_offset = start_offset
        warn = warn or _LOG.warning
        self.played = Played()
        self.publishers: dict[str, Any] = {}
        for name in (topics or sorted(self.info)):
            t = self.info[name]
            cls = rclpy_message_class(t.msgtype)
            if cls is None:
                reason = f'message type {t.msgtype} cannot be imported in rclpy'
                self.played.skipped[name] = reason
                warn(f'skipping {name}: {reason}')
                continue
            self.publishers[name] = node.create_publisher(cls, self.remap.get(name, name),
                                                          _qos(t.latched))
        self.clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock
            self.clock_pub = node.create_publisher(Clock, '/clock', 10)
            self._clock_msg = Clock

    def wait_for_subscribers(self, topics: Iterable[str], timeout_s: float, *,
                             settle_s: float = 0.5) -> int:
        """Wait until the given topics' subscribers are discovered.

        Returns once every topic has a subscriber, or once at least one has and the set of
        matched topics has not grown for settle_s (topics nobody listens to, such as
        image_raw, do not hold playback up), or at the timeout.

        Args:
            topics: Bag topics.
            timeout_s: Longest wait in seconds.
            settle_s: Quiet period after the last newly matched topic.

        Returns:
            How many of the topics have a subscriber.
        """
        pubs = [self.publishers[t] for t in topics if t in self.publishers]
        end = time.monotonic() + timeout_s
        matched, changed = 0, time.monotonic()
        while time.monotonic() < end:
            now_matched = sum(p.get_subscription_count() > 0 for p in pubs)
            if now_matched != matched:
                matched, changed = now_matched, time.monotonic()
            if matched == len(pubs) or (matched and time.monotonic() - changed > settle_s):
                break
            time.sleep(0.02)
        return matched

    def play(self, *, loops: 'int | None' = 1, stop: 'threading.Event | None' = None,
             progress: bool = False) -> Played:
        """Publish the bag (loops times; None = until stop is set).

        Args:
            loops: Number of passes over the bag; None loops until ``stop``.
            stop: Set it to end playback early.
            progress: Show a tqdm bar on stderr.

        Returns:
            What was played (cumulative over calls).
        """
        from tqdm import tqdm
        stop = stop or threading.Event()
        total = sum(self.info[t].count for t in self.publishers)
        start_wall = time.perf_counter()
        bar = tqdm(total=None if loops is None else total * loops, desc='replay', unit='msg',
                   disable=not progress)
        start_ns = 0
        if self.start_offset > 0:
            first = next(iter(iter_raw(self.bag, self.publishers)), None)
            start_ns = (first[2] if first else 0) + int(self.start_offset * _NS)
        n = 0
        while (loops is None or n < loops) and not stop.is_set():
            t0_wall = time.perf_counter()
            t0_bag = None
            for topic, _, bag_ns, raw in iter_raw(self.bag, self.publishers, start_ns):
                if stop.is_set():
                    break
                if t0_bag is None:
                    t0_bag = bag_ns
                delay = t0_wall + (bag_ns - t0_bag) / _NS / self.rate - time.perf_counter()
                if delay > 0 and stop.wait(delay):
                    break
                self._publish(topic, bag_ns, raw)
                bar.update(1)
            n += 1
            self.played.loops += 1
        bar.close()
        self.played.wall_s += time.perf_counter() - start_wall
        return self.played

    def _publish(self, topic: str, bag_ns: int, raw: bytes) -> None:
        if self.clock_pub is not None:
            msg = self._clock_msg()
            msg.clock.sec, msg.clock.nanosec = divmod(bag_ns, _NS)
            self.clock_pub.publish(msg)
        self.publishers[topic].publish(raw)
        self.played.counts[topic] = self.played.counts.get(topic, 0) + 1
        self.played.types[topic] = self.info[topic].msgtype
        if self.info[topic].has_header:
            self.played.sent_ns.setdefault(topic, {}).setdefault(
                header_stamp_ns(raw), []).append(time.time_ns())


class Recorder:
    """Subscribe to topics (raw) and keep every message with its receive time.

    Args:
        node: The rclpy node to subscribe on (it must be spun by an executor).
        topics: Topic -> message type ('pkg/msg/Name').
        reliable: Subscribe reliable (else best effort); always volatile.

    Raises:
        ConfigError: A type that cannot be imported in rclpy.
    """

    def __init__(self, node: Any, topics: dict[str, str], *, reliable: bool = True) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=(ReliabilityPolicy.RELIABLE if reliable
                                      else ReliabilityPolicy.BEST_EFFORT),
                         durability=DurabilityPolicy.VOLATILE)
        from rosbags.typesys import get_typestore, Stores
        store = get_typestore(Stores.ROS2_JAZZY)
        self.types = dict(topics)
        self._has_header = {t: bool(store.fielddefs.get(m, ((), ()))[1])
                            and store.fielddefs[m][1][0][0] == 'header'
                            for t, m in topics.items()}
        self.messages: dict[str, list[tuple[int, int, bytes]]] = {t: [] for t in topics}
        self._lock = threading.Condition()
        self._stopped = False
        for topic, msgtype in topics.items():
            cls = rclpy_message_class(msgtype)
            if cls is None:
                raise ConfigError(f'cannot record {topic}: {msgtype} is not importable in rclpy')
            node.create_subscription(cls, topic, self._callback(topic), qos, raw=True)

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        def on_message(raw: bytes) -> None:
            now = time.time_ns()
            stamp = -1  # no header: kept and counted, never paired
            if self._has_header[topic]:
                try:
                    stamp = header_stamp_ns(raw)
                except DataError:
                    pass
            with self._lock:
                if self._stopped:
                    return
                self.messages[topic].append((stamp, now, bytes(raw)))
                self._lock.notify_all()
        return on_message

    def stop(self) -> None:
        """Keep no further message, so that a report and a written bag hold the same ones."""
        with self._lock:
            self._stopped = True

    def count(self, topic: str) -> int:
        """Messages received on a topic so far."""
        with self._lock:
            return len(self.messages[topic])

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until predicate() (checked on every message) holds or the timeout passes."""
        end = time.monotonic() + timeout_s
        with self._lock:
            while not predicate():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(timeout=min(left, 0.1))
        return True

    def wait_idle(self, idle_s: float, timeout_s: float, *,
                  stamps: 'Collection[int] | None' = None) -> bool:
        """Wait until no message arrived for idle_s seconds since now or the last message.

        Args:
            idle_s: Quiet period in seconds that ends the wait.
            timeout_s: Longest wait in seconds.
            stamps: Only messages with one of these header stamps count (e.g. the stamps a
                player sent: outputs of the bag's frames), so that a periodic topic such as
                /diagnostics, stamped with the time it is sent, does not hold the wait up to
                the timeout. None: every message counts.

        Returns:
            True once the quiet period was seen, False at the timeout.
        """
        start = time.time_ns()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                last = max((m[i][1] for m in self.messages.values()
                            if (i := self._last_counted(m, stamps)) is not None), default=0)
            if time.time_ns() - max(last, start) > idle_s * _NS:
                return True
            time.sleep(min(0.05, idle_s))
        return False

    @staticmethod
    def _last_counted(msgs: list, stamps: 'Collection[int] | None') -> 'int | None':
        for i in range(len(msgs) - 1, -1, -1):
            if stamps is None or msgs[i][0] in stamps:
                return i
        return None

    def write_bag(self, out: 'Path | str', *, storage: str = 'mcap') -> Path:
        """Write the recorded messages into a new bag (atomically: bag.staged_bag).

        Args:
            out: Bag folder to create (must not exist).
            storage: 'mcap' or 'sqlite3'.

        Returns:
            The bag path.

        Raises:
            DataError: The bag exists or cannot be written.
        """
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import get_typestore, Stores

        from sparse_enhance.ros.bagio import staged_bag
        out = Path(out)
        if out.exists():
            raise DataError(out, 'already exists')
        store = get_typestore(Stores.ROS2_JAZZY)
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        try:
            with staged_bag(out) as staging, \
                    Writer(staging, version=9, storage_plugin=plugin) as writer:
                rows = []
                for topic, msgs in self.messages.items():
                    conn = writer.add_connection(topic, self.types[topic], typestore=store)
                    rows += [(recv, conn, raw) for _, recv, raw in msgs]
                for recv, conn, raw in sorted(rows, key=lambda r: r[0]):
                    writer.write(conn, recv, raw)
        except Exception as exc:  # noqa: B902 - any failure must leave no partial bag
            raise DataError(out, f'cannot write bag: {exc}') from exc
        return out


def _stats_ms(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {}
    a = np.asarray(values, np.float64)
    return {'mean': float(a.mean()), 'p50': float(np.percentile(a, 50)),
            'p90': float(np.percentile(a, 90)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max())}


def _task_of(topic: str) -> 'str | None':
    for task in TASKS:
        if f'image_{task}_input' in topic:
            return task
    return None


def build_report(bag: 'Path | str', played: Played, recorder: 'Recorder | None', *,
                 rate: float, quality: bool = True) -> dict[str, Any]:
    """Pair recorded frames with played ones by stamp and score them.

    For every recorded topic: the played topic sharing the most header stamps is its input;
    the report gives the output/input ratio, per-frame latency (receive time minus the send
    time of the input of the same stamp), output rate, and when the bag has an ``image_raw``
    topic and the recorded messages are images, PSNR / SSIM against
    ``degrade.target_for(image_raw, task)`` with the input's own score beside it (SR input:
    bicubic 4x upscale).

    Args:
        bag: The played bag (read again for ground truth).
        played: What the player sent.
        recorder: What was recorded (None: played counts only).
        rate: Playback rate (reported).
        quality: Compute PSNR / SSIM.

    Returns:
        A JSON-serialisable dict.
    """
    report: dict[str, Any] = {'bag': str(bag), 'rate': rate, 'loops': played.loops,
                              'wall_s': round(played.wall_s, 3), 'played': dict(played.counts),
                              'skipped': dict(played.skipped), 'recorded': {}, 'outputs': {}}
    if recorder is None:
        return report
    for topic, msgs in recorder.messages.items():
        report['recorded'][topic] = len(msgs)
        if not msgs:
            continue
        stamps = {s for s, _, _ in msgs}
        # Every camera topic of a converted bag shares the stamps: prefer a degraded input
        # (image_<task>_input) over other topics, and anything over the ground truth.
        out_task = _task_of(topic.replace('_enhanced', '_input'))
        best = max(played.sent_ns, key=lambda t: (
            len(stamps & set(played.sent_ns[t])), played.types.get(t) == recorder.types[topic],
            out_task is not None and _task_of(t) == out_task, '_input' in t,
            not t.endswith('/image_raw')), default=None)
        if best is None or not stamps & set(played.sent_ns[best]):
            continue
        # Pair each output with the latest unpaired send of its stamp before it (a looping
        # bag sends every stamp once per pass).
        sends = {st: sorted(times) for st, times in played.sent_ns[best].items()}
        used: set[tuple[int, int]] = set()
        pairs, firsts = [], {}
        for stamp, recv, raw in sorted(msgs, key=lambda m: m[1]):
            firsts.setdefault(stamp, raw)
            before = [t for t in sends.get(stamp, ()) if t <= recv and (stamp, t) not in used]
            if before:
                used.add((stamp, before[-1]))
                pairs.append((stamp, (recv - before[-1]) / 1e6))
        total_sent = sum(len(t) for t in sends.values())
        recvs = sorted(r for _, r, _ in msgs)
        span = (recvs[-1] - recvs[0]) / _NS if len(recvs) > 1 else 0.0
        entry: dict[str, Any] = {
            'input_topic': best, 'input_frames': played.counts.get(best, 0),
            'output_frames': len(msgs), 'matched': len(pairs),
            'ratio': len(pairs) / max(total_sent, 1),
            'latency_ms': _stats_ms([lat for _, lat in pairs]),
            'fps': (len(recvs) - 1) / span if span > 0 else 0.0,
            'frames': [{'stamp_ns': st, 'latency_ms': round(lat, 3)} for st, lat in pairs]}
        if quality and recorder.types[topic] == 'sensor_msgs/msg/Image':
            _add_quality(entry, bag, best, {st: firsts[st] for st, _ in pairs})
        report['outputs'][topic] = entry
    return report


def _add_quality(entry: dict[str, Any], bag: 'Path | str', input_topic: str,
                 outputs: dict[int, bytes]) -> None:
    from rosbags.typesys import get_typestore, Stores

    from sparse_enhance.data import degrade
    info = bag_topics(bag)
    raw_topics = [t for t in info if t.endswith('/image_raw')]
    if not raw_topics or input_topic in raw_topics:
        return
    store = get_typestore(Stores.ROS2_JAZZY)
    truth: dict[int, np.ndarray] = {}
    inputs: dict[int, np.ndarray] = {}
    for topic, msgtype, _, raw in iter_raw(bag, [raw_topics[0], input_topic]):
        stamp = header_stamp_ns(raw)
        if stamp not in outputs:
            continue
        image = msgconv.image_to_rgb(store.deserialize_cdr(raw, msgtype))
        (truth if topic == raw_topics[0] else inputs)[stamp] = image
    task = _task_of(input_topic)
    scores, input_scores = [], []
    by_stamp: dict[int, list[dict]] = {}
    for f in entry['frames']:
        by_stamp.setdefault(f['stamp_ns'], []).append(f)
    for stamp, raw in outputs.items():
        if stamp not in truth:
            continue
        out = msgconv.image_to_rgb(store.deserialize_cdr(raw, 'sensor_msgs/msg/Image'))
        # Without a task in the input's name: an output narrower than image_raw is an SR crop.
        t = task or ('sr' if out.shape[1] != truth[stamp].shape[1] else 'deblur')
        target = degrade.target_for(truth[stamp], t)
        if out.shape != target.shape:
            continue
        psnr, ssim = psnr_ssim(out, target)
        for frame in by_stamp[stamp]:
            frame.update(psnr=round(psnr, 3), ssim=round(ssim, 4))
        scores.append((psnr, ssim))
        if stamp in inputs:
            baseline = inputs[stamp]
            if baseline.shape != target.shape:
                scale = target.shape[1] // baseline.shape[1]
                baseline = degrade.upscale_bicubic(baseline, scale)
            if baseline.shape == target.shape:
                ip, iss = psnr_ssim(baseline, target)
                for frame in by_stamp[stamp]:
                    frame.update(input_psnr=round(ip, 3), input_ssim=round(iss, 4))
                input_scores.append((ip, iss))
    entry['task'] = task
    entry['ground_truth_topic'] = raw_topics[0]
    if scores:
        entry['psnr'] = float(np.mean([s[0] for s in scores]))
        entry['ssim'] = float(np.mean([s[1] for s in scores]))
    if input_scores:
        entry['input_psnr'] = float(np.mean([s[0] for s in input_scores]))
        entry['input_ssim'] = float(np.mean([s[1] for s in input_scores]))


def report_lines(report: dict[str, Any]) -> list[str]:
    """Format a report as text lines."""
    lines = [f"bag {report['bag']} at rate {report['rate']:g}: {report['loops']} pass(es), "
             f"{report['wall_s']:.2f} s"]
    for topic, n in sorted(report['played'].items()):
        lines.append(f'  played   {n:6d}  {topic}')
    for topic, why in sorted(report['skipped'].items()):
        lines.append(f'  skipped          {topic} ({why})')
    for topic, n in sorted(report['recorded'].items()):
        lines.append(f'  recorded {n:6d}  {topic}')
    for topic, e in report['outputs'].items():
        lat = e['latency_ms']
        lines.append(f"  {topic} <- {e['input_topic']}: {e['matched']}/{e['input_frames']} "
                     f"frames (ratio {e['ratio']:.2f}), {e['fps']:.2f} fps")
        if lat:
            lines.append(f"    latency ms: p50 {lat['p50']:.1f}, p90 {lat['p90']:.1f}, "
                         f"p99 {lat['p99']:.1f}, max {lat['max']:.1f}")
        if 'psnr' in e:
            base = (f" (input {e['input_psnr']:.2f} dB / {e['input_ssim']:.4f})"
                    if 'input_psnr' in e else '')
            lines.append(f"    vs {e['ground_truth_topic']}: PSNR {e['psnr']:.2f} dB, "
                         f"SSIM {e['ssim']:.4f}{base}")
    return lines
