"""Play a rosbag2 into the live ROS graph.

Like ``ros2 bag play``: messages keep their recorded timing (scaled by ``rate``), ``/tf_static``
(any topic recorded transient-local) is latched, ``/clock`` is published on request, and
topics can be remapped. Messages travel as the bag's raw CDR bytes (no Python conversion);
a topic whose message type rclpy cannot import (``tf2_msgs`` from the PyPI wheels) is skipped
with one warning. What the player sent (:class:`Played`) is what
:func:`sparse_enhance.ros.replay_report.build_report` pairs the
:class:`sparse_enhance.ros.recorder.Recorder`'s messages with.
"""

from dataclasses import dataclass, field
import logging
from pathlib import Path
import threading
import time
from typing import Any, Callable, Iterable, Sequence

from sparse_enhance.errors import ConfigError
from sparse_enhance.ros.baginfo import (bag_topics, header_stamp_ns, iter_raw, NS_PER_S,
                                        rclpy_message_class)

_LOG = logging.getLogger(__name__)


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
            start_ns = (first[2] if first else 0) + int(self.start_offset * NS_PER_S)
        n = 0
        while (loops is None or n < loops) and not stop.is_set():
            t0_wall = time.perf_counter()
            t0_bag = None
            for topic, _, bag_ns, raw in iter_raw(self.bag, self.publishers, start_ns):
                if stop.is_set():
                    break
                if t0_bag is None:
                    t0_bag = bag_ns
                delay = t0_wall + (bag_ns - t0_bag) / NS_PER_S / self.rate - time.perf_counter()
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
            msg.clock.sec, msg.clock.nanosec = divmod(bag_ns, NS_PER_S)
            self.clock_pub.publish(msg)
        self.publishers[topic].publish(raw)
        self.played.counts[topic] = self.played.counts.get(topic, 0) + 1
        self.played.types[topic] = self.info[topic].msgtype
        if self.info[topic].has_header:
            self.played.sent_ns.setdefault(topic, {}).setdefault(
                header_stamp_ns(raw), []).append(time.time_ns())
