"""Stamp-keyed buffers that pair camera frames with sweeps and IMU samples by header stamp.

No ROS imports: the node, the offline ``process`` tool and the tests share these classes.
A stream's stamps must strictly increase. A message whose stamp is not newer than its stream's
latest is held back: when further messages confirm the jump (a looping bag or a restarted driver,
where every stream starts over at about the same stamp) every stream is reset at once with a
single warning, so stale data of the previous epoch can never be paired with new data, and the
held messages start the new epoch. When the stream goes on forward instead, the held message
was a stray stamp (a duplicate, a sample stamped 0, one message stamped back): it alone is
dropped, with a throttled warning. Streams given a reorder window (IMU samples) take a message
up to that much older than their latest in stamp order instead. Right after a reset, messages
of the old epoch that were still in flight on other topics (they arrive with stamps far ahead
of the new epoch) are dropped as stragglers instead of starting another reset.
"""

import bisect
import collections
import logging
import statistics
import time
from typing import Callable, Generic, Iterator, TypeVar

from sparse_enhance.pipeline.monitor import Throttle

T = TypeVar('T')

_LOG = logging.getLogger(__name__)

ADDED = 'added'
RESET = 'reset'
STALE = 'stale'
HELD = 'held'


class StampBuffer(Generic[T]):
    """A bounded, stamp-sorted buffer of items.

    Args:
        capacity: Most items kept; pushing beyond it drops the oldest (>= 1).

    Raises:
        ValueError: If capacity < 1.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f'capacity must be >= 1, got {capacity}')
        self.capacity = capacity
        self._stamps: list[int] = []
        self._items: list[T] = []

    def __len__(self) -> int:
        return len(self._stamps)

    def __iter__(self) -> Iterator[tuple[int, T]]:
        return iter(list(zip(self._stamps, self._items)))

    @property
    def latest_stamp(self) -> 'int | None':
        """Newest stamp in nanoseconds, or None when empty."""
        return self._stamps[-1] if self._stamps else None

    def push(self, stamp_ns: int, item: T) -> bool:
        """Append an item whose stamp is newer than every stamp held.

        Args:
            stamp_ns: Header stamp of the item in nanoseconds.
            item: The payload.

        Returns:
            True when appended; False (nothing changed) when stamp_ns is not strictly newer than
            the latest stamp, i.e. a duplicate, out-of-order or backward-jumping stamp.
        """
        stamp_ns = int(stamp_ns)
        if self._stamps and stamp_ns <= self._stamps[-1]:
            return False
        self._stamps.append(stamp_ns)
        self._items.append(item)
        if len(self._stamps) > self.capacity:
            del self._stamps[0]
            del self._items[0]
        return True

    def insert(self, stamp_ns: int, item: T) -> bool:
        """Insert an item at its place in stamp order (a message that arrived out of order).

        Args:
            stamp_ns: Header stamp of the item in nanoseconds.
            item: The payload.

        Returns:
            True when inserted; False (nothing changed) for a stamp already held or one older
            than every stamp held while the buffer is full.
        """
        stamp_ns = int(stamp_ns)
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            return False
        if i == 0 and len(self._stamps) >= self.capacity:
            return False
        self._stamps.insert(i, stamp_ns)
        self._items.insert(i, item)
        if len(self._stamps) > self.capacity:
            del self._stamps[0]
            del self._items[0]
        return True

    def nearest(self, stamp_ns: int, tolerance_ns: int) -> 'tuple[int, T] | None':
        """Return the item whose stamp is nearest to stamp_ns, within tolerance.

        Args:
            stamp_ns: Query stamp in nanoseconds.
            tolerance_ns: Largest accepted |stamp - stamp_ns| in nanoseconds (ties go to the
                older item).

        Returns:
            (stamp_ns, item) of the nearest item, or None if none lies within tolerance.
        """
        if not self._stamps:
            return None
        i = bisect.bisect_left(self._stamps, stamp_ns)
        candidates = [j for j in (i - 1, i) if 0 <= j < len(self._stamps)]
        best = min(candidates, key=lambda j: (abs(self._stamps[j] - stamp_ns), self._stamps[j]))
        if abs(self._stamps[best] - stamp_ns) > tolerance_ns:
            return None
        return self._stamps[best], self._items[best]

    def get(self, stamp_ns: int) -> 'T | None':
        """Return the item with exactly this stamp, or None."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            return self._items[i]
        return None

    def between(self, start_ns: int, end_ns: int) -> list[tuple[int, T]]:
        """Return the (stamp_ns, item) pairs with start_ns <= stamp <= end_ns, oldest first."""
        lo = bisect.bisect_left(self._stamps, start_ns)
        hi = bisect.bisect_right(self._stamps, end_ns)
        return list(zip(self._stamps[lo:hi], self._items[lo:hi]))

    def drop_older(self, stamp_ns: int) -> int:
        """Drop items stamped before stamp_ns; return how many were dropped."""
        n = bisect.bisect_left(self._stamps, stamp_ns)
        del self._stamps[:n]
        del self._items[:n]
        return n

    def clear(self) -> None:
        """Drop every item."""
        self._stamps.clear()
        self._items.clear()


class TimeSync:
    """Named stamp buffers reset together when the streams' stamps start over.

    Args:
        capacities: Stream name -> capacity of its StampBuffer.
        warn: Called with one message per reset; several resets within coalesce_s seconds of
            the first give one warning. Dropped stray stamps are warned about at most once
            per coalesce_s per stream. Defaults to this module's logger.
        coalesce_s: Wall-clock window in seconds in which further resets are not re-warned.
        clock: Monotonic clock in seconds (injectable for tests).
        on_reset: Called (without arguments) after every reset, e.g. to rebuild dependent state.
        straggler_s: Wall-clock seconds after a reset during which stragglers are dropped.
        max_jump_ns: A message more than this ahead of the newest stamp since the reset is a
            straggler of the old epoch (default 0.25 s: two 10 Hz frame periods and a half).
        before_reset: Called (without arguments) right before the buffers are cleared, e.g. to
            finish work that still needs the old epoch's data.
        on_discard: Called with (stream, stamp_ns) for each held message dropped as a stray.
        confirm: Messages stamped back, consistent with each other, that make a reset (>= 2):
            the first one and confirm - 1 more.
        confirm_window_ns: Largest stamp distance from the first held message of a message
            that confirms it (default 1 s: every stream of a looping bag starts over within
            one frame period).
        reorder_ns: Stream name -> how much older than the stream's latest stamp a message may
            be and still be inserted in stamp order (e.g. IMU samples a few ms out of order).
    """

    def __init__(self, capacities: dict[str, int], *,
                 warn: 'Callable[[str], None] | None' = None, coalesce_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic,
                 on_reset: 'Callable[[], None] | None' = None, straggler_s: float = 1.0,
                 max_jump_ns: int = 250_000_000,
                 before_reset: 'Callable[[], None] | None' = None,
                 on_discard: 'Callable[[str, int], None] | None' = None, confirm: int = 3,
                 confirm_window_ns: int = 1_000_000_000,
                 reorder_ns: 'dict[str, int] | None' = None) -> None:
        if confirm < 2:
            raise ValueError(f'confirm must be >= 2, got {confirm}')
        self.buffers = {name: StampBuffer(cap) for name, cap in capacities.items()}
        self._warn = warn if warn is not None else _LOG.warning
        self._coalesce_s = coalesce_s
        self._clock = clock
        self._on_reset = on_reset
        self._before_reset = before_reset
        self._on_discard = on_discard
        self._stray_throttle = Throttle(coalesce_s, log=self._warn, clock=clock)
        self._last_warn: 'float | None' = None
        self._straggler_s = straggler_s
        self._max_jump_ns = int(max_jump_ns)
        self._confirm = int(confirm)
        self._confirm_window_ns = int(confirm_window_ns)
        self._reorder_ns = {k: int(v) for k, v in (reorder_ns or {}).items()}
        self._reset_wall: 'float | None' = None
        self._epoch_max: 'int | None' = None
        self._held: list[tuple[str, int, object, 'int | None']] = []
        #: (stream, stamp_ns) of the held messages that the last reset put into the buffers,
        #: oldest first (the message that confirmed the reset last).
        self.replayed: list[tuple[str, int]] = []
        self.resets = 0
        self.stragglers = 0
        self.strays = 0
        self.reordered = 0

    def __getitem__(self, name: str) -> StampBuffer:
        return self.buffers[name]

    def push(self, name: str, stamp_ns: int, item: object) -> str:
        """Add an item to one stream; a stamp that went back is held until confirmed.

        Args:
            name: Stream name (one of the capacities' keys).
            stamp_ns: Header stamp in nanoseconds.
            item: The payload.

        Returns:
            ADDED (appended, or inserted within the stream's reorder window); HELD if the
            stamp is not newer than the stream's latest and the item waits for confirmation
            (a stray: dropped later); RESET if it confirmed a jump back, so every buffer was
            reset and refilled with the held items and this one (see ``replayed``); STALE if
            the item was dropped as a straggler of the epoch before the last reset.

        Raises:
            KeyError: For an unknown stream name.
        """
        buf = self.buffers[name]
        stamp_ns = int(stamp_ns)
        if self._reset_wall is not None:
            if self._clock() - self._reset_wall > self._straggler_s:
                self._reset_wall = None
            elif stamp_ns > self._epoch_max + self._max_jump_ns:
                self.stragglers += 1
                return STALE
        if buf.push(stamp_ns, item):
            self._epoch_max = stamp_ns if self._epoch_max is None else max(self._epoch_max,
                                                                           stamp_ns)
            if any(held_name == name for held_name, _, _, _ in self._held):
                self._discard_held()  # the stream goes on: what it held back was a stray
            return ADDED
        last = buf.latest_stamp
        if last - stamp_ns <= self._reorder_ns.get(name, -1) and buf.insert(stamp_ns, item):
            self.reordered += 1
            return ADDED
        if not self._confirms(name, stamp_ns):
            self._discard_held()
        self._held.append((name, stamp_ns, item, last))
        if len(self._held) < self._confirm:
            return HELD
        held, self._held = self._held, []
        first_name, first_stamp, _, first_last = held[0]
        kind = 'duplicate' if first_last == first_stamp else 'backward jump'
        self.reset(f'{first_name} stamp {first_stamp} ns is not newer than {first_last} ns '
                   f'({kind}), and {len(held) - 1} more message(s) followed it')
        for held_name, held_stamp, held_item, _ in held:
            self.buffers[held_name].push(held_stamp, held_item)
        self.replayed = [(n, s) for n, s, _, _ in held]
        self._epoch_max = max(s for _, s in self.replayed)
        self._reset_wall = self._clock()
        return RESET

    def _confirms(self, name: str, stamp_ns: int) -> bool:
        """Whether a message stamped back belongs to the same new epoch as the held ones."""
        if not self._held:
            return True
        if abs(stamp_ns - self._held[0][1]) > self._confirm_window_ns:
            return False
        same = [s for n, s, _, _ in self._held if n == name]
        return not same or stamp_ns > same[-1]

    def _discard_held(self) -> None:
        for name, stamp, _, last in self._held:
            self.strays += 1
            if self._on_discard is not None:
                self._on_discard(name, stamp)
            self._stray_throttle(f'stray:{name}', (
                f'{name} message stamped {stamp} ns is not newer than {last} ns while the '
                'stream goes on: dropped as a stray stamp'))
        self._held.clear()

    def reset(self, reason: str) -> None:
        """Clear every stream and warn once (per coalescing window) with the reason."""
        if self._before_reset is not None:
            self._before_reset()
        for buf in self.buffers.values():
            buf.clear()
        self.resets += 1
        now = self._clock()
        if self._last_warn is None or now - self._last_warn > self._coalesce_s:
            self._last_warn = now
            self._warn(f'time sync reset: {reason}; buffers cleared')
        if self._on_reset is not None:
            self._on_reset()


class IntervalEstimator:
    """A robust running estimate of a stream's interval: the median of its last intervals.

    The median of the last ``window`` positive differences between successive times is
    unmoved by a few dropped frames or a stall (an outlier interval), and follows a change of
    rate within half a window. A time not after the previous one (a looping bag) is no
    interval; it only becomes the new previous time.

    Args:
        window: Intervals kept (>= 1).
    """

    def __init__(self, window: int = 9) -> None:
        if window < 1:
            raise ValueError(f'window must be >= 1, got {window}')
        self._intervals: collections.deque = collections.deque(maxlen=window)
        self._last: 'float | None' = None

    def add(self, t_s: float) -> None:
        """Add the time of one more item (seconds, any origin)."""
        t_s = float(t_s)
        if self._last is not None and t_s > self._last:
            self._intervals.append(t_s - self._last)
        self._last = t_s

    @property
    def interval_s(self) -> 'float | None':
        """The median interval in seconds, or None before two increasing times."""
        return statistics.median(self._intervals) if self._intervals else None


def lookahead_wait_s(interval_s: 'float | None', floor_s: float, factor: float,
                     cap_s: float) -> float:
    """Return how long a frame waits for its successor: ``max(floor, factor x interval)``.

    Args:
        interval_s: The measured frame interval in seconds; None while it is unknown.
        floor_s: The shortest wait (and the whole wait when ``factor`` is 0).
        factor: Intervals waited (about 2: one interval for the frame to come, one for jitter
            and the compute it queues behind); 0: a fixed wait of ``floor_s``.
        cap_s: The longest wait (taken as ``floor_s`` when smaller); also the wait while the
            interval is unknown (the first frame of a slow camera keeps its successor).

    Returns:
        The wait in seconds.
    """
    if factor <= 0:
        return floor_s
    cap_s = max(cap_s, floor_s)
    if interval_s is None:
        return cap_s
    return min(max(floor_s, factor * interval_s), cap_s)
