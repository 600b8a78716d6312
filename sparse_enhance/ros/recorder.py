"""Record topics of the live ROS graph as raw messages with their receive time."""

from pathlib import Path
import threading
import time
from typing import Any, Callable, Collection

from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.ros.baginfo import header_stamp_ns, NS_PER_S, rclpy_message_class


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
            if time.time_ns() - max(last, start) > idle_s * NS_PER_S:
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
