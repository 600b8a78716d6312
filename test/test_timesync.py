"""Tests of the stamp-keyed buffers and the resetting TimeSync."""

import pytest

from sparse_enhance.pipeline.timesync import ADDED, HELD, RESET, STALE, StampBuffer, TimeSync


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_capacity_drops_oldest():
    buf = StampBuffer(3)
    for s in (10, 20, 30, 40):
        assert buf.push(s, s * 2)
    assert [s for s, _ in buf] == [20, 30, 40]
    assert buf.latest_stamp == 40


@pytest.mark.parametrize('stamp', [40, 35])
def test_push_rejects_duplicate_and_older(stamp):
    buf = StampBuffer(5)
    buf.push(30, 'a')
    buf.push(40, 'b')
    assert not buf.push(stamp, 'c')
    assert [i for _, i in buf] == ['a', 'b']


@pytest.mark.parametrize('query, tol, expected', [
    (21, 5, (20, 'b')), (26, 5, (30, 'c')), (25, 5, (20, 'b')), (5, 4, None), (5, 5, (10, 'a')),
    (100, 69, None), (100, 70, (30, 'c'))])
def test_nearest_within_tolerance(query, tol, expected):
    buf = StampBuffer(5)
    for s, i in ((10, 'a'), (20, 'b'), (30, 'c')):
        buf.push(s, i)
    assert buf.nearest(query, tol) == expected


def test_nearest_empty_and_get_between_drop():
    buf = StampBuffer(5)
    assert buf.nearest(0, 10**9) is None
    for s in (10, 20, 30, 40):
        buf.push(s, str(s))
    assert buf.get(20) == '20' and buf.get(25) is None
    assert buf.between(15, 30) == [(20, '20'), (30, '30')]
    assert buf.drop_older(30) == 2
    assert [s for s, _ in buf] == [30, 40]
    buf.clear()
    assert len(buf) == 0 and buf.latest_stamp is None


def test_capacity_must_be_positive():
    with pytest.raises(ValueError, match='capacity'):
        StampBuffer(0)


def test_backward_jump_resets_all_streams_with_one_warning():
    warnings, resets, before = [], [], []
    clock = FakeClock()
    sync = TimeSync({'image': 4, 'points': 4}, warn=warnings.append, clock=clock,
                    on_reset=lambda: resets.append(1),
                    before_reset=lambda: before.append(len(sync['image'])))
    for s in (100, 200, 300):
        assert sync.push('image', s, s) == ADDED
        assert sync.push('points', s + 1, s) == ADDED
    # A looping bag: every stream jumps back on its own, a moment apart; three messages of
    # the new epoch confirm the jump and start it.
    assert sync.push('image', 100, 'loop') == HELD
    assert sync.push('points', 101, 'loop') == HELD
    assert [s for s, _ in sync['image']] == [100, 200, 300] and not resets
    assert sync.push('image', 200, 'loop2') == RESET
    assert before == [3]  # called before the buffers were cleared
    assert [i for _, i in sync['image']] == ['loop', 'loop2']
    assert [i for _, i in sync['points']] == ['loop']
    assert sync.replayed == [('image', 100), ('points', 101), ('image', 200)]
    assert len(warnings) == 1 and 'backward jump' in warnings[0]
    assert sync.resets == 1 and len(resets) == 1 and sync.strays == 0
    clock.t = 10.0
    for s in (50, 51, 52):
        sync.push('image', s, 'x')
    assert len(warnings) == 2 and sync.resets == 2


@pytest.mark.parametrize('stray', [0, 200, 250, 299])
def test_one_stray_stamp_costs_that_message_only(stray):
    """A sample stamped 0, a duplicate or one stamped back while the streams go on."""
    warnings, discarded = [], []
    sync = TimeSync({'image': 8, 'imu': 8}, warn=warnings.append,
                    on_discard=lambda n, s: discarded.append((n, s)))
    for s in (100, 200, 300):
        sync.push('image', s, s)
        sync.push('imu', s, s)
    assert sync.push('imu', stray, 'stray') == HELD
    assert sync.push('image', 400, 400) == ADDED  # another stream: the stray still waits
    assert sync.push('imu', 400, 400) == ADDED    # its own stream goes on: it was a stray
    assert discarded == [('imu', stray)] and sync.resets == 0 and sync.strays == 1
    assert [s for s, _ in sync['imu']] == [100, 200, 300, 400]
    assert len(warnings) == 1 and 'stray' in warnings[0] and f'{stray} ns' in warnings[0]


def test_two_strays_on_different_streams_do_not_reset():
    sync = TimeSync({'image': 8, 'imu': 8, 'points': 8}, warn=lambda m: None)
    for s in (100, 200, 300):
        for name in sync.buffers:
            sync.push(name, s, s)
    assert sync.push('imu', 0, 'a') == HELD
    assert sync.push('image', 0, 'b') == HELD  # also 0: still one short of a reset
    assert sync.push('imu', 0, 'c') == HELD    # a duplicate of a held stamp confirms nothing
    assert sync.push('imu', 400, 400) == ADDED and sync.push('image', 400, 400) == ADDED
    assert sync.resets == 0 and sync.strays >= 2


def test_reorder_window_inserts_in_stamp_order():
    sync = TimeSync({'imu': 8, 'image': 8}, warn=lambda m: None, reorder_ns={'imu': 25})
    for s in (100, 110, 120):
        sync.push('imu', s, s)
    assert sync.push('imu', 105, 'late') == ADDED
    assert sync.push('imu', 110, 'dup') == HELD      # a duplicate is not reordered
    assert sync.push('imu', 90, 'too late') == HELD  # 30 behind: outside the window
    assert sync.push('image', 100, 'x') == ADDED
    assert sync.push('image', 95, 'y') == HELD       # no window on this stream
    assert [s for s, _ in sync['imu']] == [100, 105, 110, 120]
    assert sync.reordered == 1 and sync.resets == 0


def test_insert_keeps_capacity_and_refuses_duplicates():
    buf = StampBuffer(3)
    for s in (10, 20, 30):
        buf.push(s, s)
    assert not buf.insert(20, 'dup') and not buf.insert(5, 'older than a full buffer')
    assert buf.insert(25, 25)
    assert [s for s, _ in buf] == [20, 25, 30]


def test_duplicate_is_named():
    warnings = []
    sync = TimeSync({'imu': 4}, warn=warnings.append)
    sync.push('imu', 7, 'a')
    assert sync.push('imu', 7, 'b') == HELD
    assert sync.push('imu', 8, 'c') == ADDED
    assert 'not newer than 7 ns' in warnings[0] and 'stray' in warnings[0]
    assert [i for _, i in sync['imu']] == ['a', 'c']


def test_stragglers_of_the_old_epoch_are_dropped_after_a_reset():
    ms = 1_000_000
    clock = FakeClock()
    warnings = []
    sync = TimeSync({'image': 8, 'imu': 8}, warn=warnings.append, clock=clock)
    for i in range(6):
        sync.push('image', 1000 * ms + i * 100 * ms, i)
        sync.push('imu', 1000 * ms + i * 100 * ms, i)
    sync.push('image', 1000 * ms + 6 * 100 * ms, 6)
    assert sync.push('image', 1000 * ms, 'loop') == HELD
    assert sync.push('imu', 1000 * ms, 'new') == HELD
    assert sync.push('imu', 1050 * ms, 'new') == RESET
    # The IMU sample of frame 6 was still in flight: far ahead of the new epoch.
    assert sync.push('imu', 1600 * ms, 'late') == STALE
    assert sync.push('imu', 1100 * ms, 'new') == ADDED
    assert sync.push('image', 1100 * ms, 'new') == ADDED
    assert sync.stragglers == 1 and sync.resets == 1 and len(warnings) == 1
    # After the straggler window, a forward jump is a gap in the data, not a straggler.
    clock.t = 5.0
    assert sync.push('imu', 9000 * ms, 'gap') == ADDED


def test_interval_estimator_is_the_median_and_ignores_a_stall_and_a_jump_back():
    from sparse_enhance.pipeline.timesync import IntervalEstimator
    est = IntervalEstimator(window=5)
    assert est.interval_s is None
    est.add(10.0)
    assert est.interval_s is None
    for t in (10.6, 11.2, 11.8, 14.8, 15.4):  # one 3 s stall among 0.6 s intervals
        est.add(t)
    assert est.interval_s == pytest.approx(0.6)
    est.add(1.0)   # a looping bag: no interval, the new previous time
    est.add(1.6)
    assert est.interval_s == pytest.approx(0.6)
    with pytest.raises(ValueError):
        IntervalEstimator(window=0)


@pytest.mark.parametrize('interval, factor, expected', [
    (0.1, 2.0, 0.5),     # 10 Hz: the floor
    (0.6, 2.0, 1.2),     # a 1.7 Hz camera: two intervals
    (4.0, 2.0, 5.0),     # the cap
    (None, 2.0, 5.0),    # unknown interval: the cap
    (0.6, 0.0, 0.5),     # factor 0: the fixed floor
])
def test_lookahead_wait_follows_the_interval_between_floor_and_cap(interval, factor, expected):
    from sparse_enhance.pipeline.timesync import lookahead_wait_s
    assert lookahead_wait_s(interval, 0.5, factor, 5.0) == pytest.approx(expected)
    assert lookahead_wait_s(interval, 0.5, factor, 0.1) == pytest.approx(0.5)  # cap < floor
