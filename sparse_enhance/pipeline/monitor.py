"""Run-time monitors of the node: messages missing in transit, running medians of stage times.

No ROS imports. :class:`GapCounter` reads one stream's header stamps in arrival order and
counts the messages that never arrived: a gap between consecutive stamps larger than
``factor`` (1.5) times the stream's nominal interval holds ``round(gap / nominal) - 1``
missing messages (at least 1). The nominal interval is the lower quartile of the recent
intervals, not their median: when every other frame is lost (measured with ``bench node`` and
Fast DDS defaults on the publisher's side) the median interval is two periods and the median
rule counts almost nothing, while the lower quartile stays at one period until three quarters
of the intervals are gaps. :class:`StreamGaps` keeps one counter per stream.
:class:`RunningMedians` keeps the last ``window`` values of named timings (milliseconds) and
gives their medians. :class:`Throttle` lets a warning of each kind through at most once per
period and counts the ones it holds back.
"""

import collections
import logging
import statistics
import threading
import time
from typing import Callable, Mapping

_LOG = logging.getLogger(__name__)


class GapCounter:
    """Count the messages missing from one stream from the gaps in its header stamps.

    The nominal interval is the ``quantile`` (lower quartile) of the last ``window``
    intervals (gaps included, so a stream whose rate really changes is followed). Until
    ``min_intervals`` intervals are known nothing is judged. A stamp that does not increase
    (a looping bag, a restarted driver) or jumps ahead by more than ``max_gap_ns`` (a new
    recording) starts over without counting.

    Args:
        factor: A gap larger than factor x the nominal interval holds missing messages (> 1).
        window: Intervals the nominal interval is taken from (>= 1).
        quantile: Which quantile of them is the nominal interval (0 < quantile <= 0.5).
        min_intervals: Intervals needed before gaps are judged (>= 1).
        max_gap_ns: Larger forward jumps are a new epoch, not losses (int ns).

    Raises:
        ValueError: On a factor <= 1, a window / min_intervals < 1 or a quantile outside
            (0, 0.5].
    """

    def __init__(self, *, factor: float = 1.5, window: int = 50, quantile: float = 0.25,
                 min_intervals: int = 5, max_gap_ns: int = 5_000_000_000) -> None:
        if not factor > 1.0:
            raise ValueError(f'factor must be > 1, got {factor}')
        if not 0.0 < quantile <= 0.5:
            raise ValueError(f'quantile must be in (0, 0.5], got {quantile}')
        if window < 1 or min_intervals < 1:
            raise ValueError(f'window and min_intervals must be >= 1, got {window}, '
                             f'{min_intervals}')
        self.factor = float(factor)
        self.quantile = float(quantile)
        self.min_intervals = int(min_intervals)
        self.max_gap_ns = int(max_gap_ns)
        self._intervals: collections.deque = collections.deque(maxlen=int(window))
        self._last: 'int | None' = None
        self.missing = 0
        self.gaps = 0
        self.last_gap_ns = 0
        self.last_nominal_ns = 0

    def add(self, stamp_ns: int) -> int:
        """Take the next stamp of the stream (arrival order).

        Args:
            stamp_ns: Header stamp, int ns.

        Returns:
            How many messages are missing just before this one (0 when none).
        """
        stamp_ns = int(stamp_ns)
        last, self._last = self._last, stamp_ns
        if last is None:
            return 0
        gap = stamp_ns - last
        if gap <= 0 or gap > self.max_gap_ns:
            self._intervals.clear()
            return 0
        missing = 0
        if len(self._intervals) >= self.min_intervals:
            ordered = sorted(self._intervals)
            nominal = ordered[int((len(ordered) - 1) * self.quantile)]
            if gap > self.factor * nominal:
                missing = max(1, round(gap / nominal) - 1)
                self.missing += missing
                self.gaps += 1
                self.last_gap_ns, self.last_nominal_ns = gap, int(nominal)
        self._intervals.append(gap)
        return missing


class StreamGaps:
    """One :class:`GapCounter` per named stream (created on first use).

    Args:
        **options: Passed to every GapCounter.
    """

    def __init__(self, **options: float) -> None:
        self._options = options
        self.counters: dict[str, GapCounter] = {}

    def add(self, stream: str, stamp_ns: int) -> int:
        """Take the next stamp of a stream; return the messages missing just before it."""
        counter = self.counters.get(stream)
        if counter is None:
            counter = self.counters[stream] = GapCounter(**self._options)
        return counter.add(stamp_ns)

    def missing(self, stream: str) -> int:
        """Messages of a stream counted missing so far (0 for a stream never seen)."""
        counter = self.counters.get(stream)
        return counter.missing if counter is not None else 0


class RunningMedians:
    """The last ``window`` values of named timings and their medians (thread-safe).

    Args:
        window: Values kept per name (>= 1).
    """

    def __init__(self, window: int = 200) -> None:
        self._window = int(window)
        self._values: dict[str, collections.deque] = {}
        self._lock = threading.Lock()

    def add(self, name: str, value: float) -> None:
        """Record one value (e.g. milliseconds) of a name."""
        with self._lock:
            values = self._values.get(name)
            if values is None:
                values = self._values[name] = collections.deque(maxlen=self._window)
            values.append(float(value))

    def add_all(self, values: Mapping[str, float]) -> None:
        """Record one value of each name in a mapping."""
        for name, value in values.items():
            self.add(name, value)

    def medians(self) -> dict[str, float]:
        """Return name -> median of its kept values (names in first-recorded order)."""
        with self._lock:
            kept = {name: list(values) for name, values in self._values.items()}
        return {name: statistics.median(values) for name, values in kept.items() if values}


def release_free_memory() -> bool:
    """Hand the C heap's free pages back to the OS (glibc ``malloc_trim``); False elsewhere.

    The node's inbox briefly holds many sweeps when the worker falls behind; glibc keeps the
    freed heap, so RSS would keep that high-water mark and read like a leak.

    Returns:
        Whether memory was trimmed (glibc), False where there is no malloc_trim.
    """
    import ctypes
    import ctypes.util
    global _LIBC
    if _LIBC is None:
        name = ctypes.util.find_library('c')
        try:
            _LIBC = ctypes.CDLL(name) if name else False
        except OSError:
            _LIBC = False
    trim = getattr(_LIBC, 'malloc_trim', None) if _LIBC else None
    return bool(trim is not None and trim(0) is not None)


_LIBC = None


class Throttle:
    """Let a message through at most once per period per key (throttled warnings).

    Args:
        period_s: Shortest interval in seconds between two messages of one key.
        log: Called with each message that passes. Defaults to this module's logger.warning.
        clock: Monotonic clock in seconds (injectable for tests).
    """

    def __init__(self, period_s: float, *, log: 'Callable[[str], None] | None' = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self._log = log if log is not None else _LOG.warning
        self._clock = clock
        self._last: dict[str, float] = {}
        self.suppressed: dict[str, int] = {}

    def __call__(self, key: str, message: str) -> bool:
        """Log message unless key was logged less than period_s ago.

        Args:
            key: What the message is about; each key is throttled on its own.
            message: The text; a suppressed count since the last one is appended.

        Returns:
            True if the message was logged.
        """
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self.suppressed[key] = self.suppressed.get(key, 0) + 1
            return False
        skipped = self.suppressed.pop(key, 0)
        self._last[key] = now
        self._log(message + (f' ({skipped} similar suppressed)' if skipped else ''))
        return True
