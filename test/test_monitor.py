"""Tests of sparse_enhance/pipeline/monitor.py: stamp-gap counter, running medians, throttle."""

import numpy as np
import pytest

from sparse_enhance.pipeline.monitor import GapCounter, RunningMedians, StreamGaps, Throttle

MS = 1_000_000


def _feed(counter, stamps_ms):
    return [counter.add(int(s * MS)) for s in stamps_ms]


def test_a_regular_stream_has_nothing_missing():
    counter = GapCounter()
    assert sum(_feed(counter, np.arange(0, 3000, 100))) == 0
    assert counter.missing == 0 and counter.gaps == 0


@pytest.mark.parametrize('skipped, expected', [(1, 1), (2, 2), (5, 5)])
def test_a_gap_counts_the_messages_left_out(skipped, expected):
    stamps = list(range(0, 1000, 100)) + [900 + 100 * (skipped + 1) + 100 * i for i in range(5)]
    counter = GapCounter()
    out = _feed(counter, stamps)
    assert out[10] == expected and sum(out) == expected
    assert counter.missing == expected and counter.gaps == 1
    assert counter.last_gap_ns == 100 * (skipped + 1) * MS and counter.last_nominal_ns == 100 * MS


def test_every_loss_is_counted_when_half_the_frames_are_lost():
    # With every other frame lost the median interval is 200 ms: the median rule would see
    # almost nothing (bench node, Fast DDS defaults on the publisher's side).
    rng = np.random.default_rng(0)
    kept = rng.random(300) >= 0.5
    kept[:6] = kept[-1] = True   # the first 5 intervals are learnt, the last message arrives
    counter = GapCounter()
    _feed(counter, 100 * np.flatnonzero(kept))
    assert counter.missing == int((~kept).sum()) > 100


def test_jitter_below_one_and_a_half_intervals_is_not_a_loss():
    rng = np.random.default_rng(0)
    stamps = np.cumsum(rng.uniform(88, 132, 500))  # +-20 % jitter around 110 ms, no loss
    counter = GapCounter()
    assert sum(_feed(counter, stamps)) == 0


def test_a_gap_just_over_the_factor_counts_one():
    # median 100 ms: 151 ms is over 1.5 x (one message missing, rounded up to at least 1)
    counter = GapCounter()
    assert _feed(counter, [0, 100, 200, 300, 400, 500, 651]) == [0] * 6 + [1]
    counter = GapCounter()
    assert _feed(counter, [0, 100, 200, 300, 400, 500, 649]) == [0] * 7


def test_nothing_is_judged_before_min_intervals():
    counter = GapCounter(min_intervals=5)
    assert _feed(counter, [0, 100, 200, 300, 700]) == [0] * 5  # 3 intervals known at 700
    assert counter.missing == 0


def test_a_backward_jump_or_a_new_epoch_starts_over_without_counting():
    counter = GapCounter(max_gap_ns=2000 * MS)
    stamps = [0, 100, 200, 300, 400, 500, 0, 100, 200, 300, 400, 500, 600, 10_000, 10_100]
    assert sum(_feed(counter, stamps)) == 0
    # After the restart the median is learnt again before gaps are judged.
    assert _feed(counter, [10_200, 10_300, 10_400, 10_500, 10_700]) == [0, 0, 0, 0, 1]


def test_the_nominal_interval_follows_a_rate_change():
    counter = GapCounter(window=10)
    fast = list(range(0, 1000, 100))
    slow = [900 + 200 * (i + 1) for i in range(30)]  # the stream halves its rate for good
    out = _feed(counter, fast + slow)
    # Slow intervals look like losses until they are three quarters of the window, then not.
    assert out[10:18] == [1] * 8 and sum(out) == 8


def test_stream_gaps_keeps_one_counter_per_stream():
    gaps = StreamGaps(min_intervals=3)
    for s in [0, 100, 200, 300, 500]:
        gaps.add('image', s * MS)
    for s in [0, 10, 20, 30, 40]:
        gaps.add('imu', s * MS)
    assert gaps.missing('image') == 1 and gaps.missing('imu') == 0
    assert gaps.missing('points') == 0


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match='factor'):
        GapCounter(factor=1.0)
    with pytest.raises(ValueError, match='window'):
        GapCounter(window=0)
    with pytest.raises(ValueError, match='quantile'):
        GapCounter(quantile=0.7)


def test_running_medians_keep_the_last_window():
    medians = RunningMedians(window=3)
    for v in [100.0, 1.0, 2.0, 3.0]:
        medians.add('net', v)
    medians.add_all({'fill': 5.0, 'net': 10.0})
    assert medians.medians() == {'net': 3.0, 'fill': 5.0}
    assert RunningMedians().medians() == {}


def test_release_free_memory_gives_freed_heap_back():
    import sys
    from sparse_enhance.pipeline.monitor import release_free_memory
    trimmed = release_free_memory()
    assert trimmed is (sys.platform.startswith('linux'))
    assert release_free_memory() is trimmed      # the library lookup is cached


def test_throttle_per_key_and_suppressed_count():
    logged, now = [], [0.0]
    throttle = Throttle(5.0, log=logged.append, clock=lambda: now[0])
    assert throttle('imu', 'no imu')
    assert not throttle('imu', 'no imu')
    assert throttle('lidar', 'no lidar')
    now[0] = 4.9
    assert not throttle('imu', 'no imu')
    now[0] = 5.0
    assert throttle('imu', 'no imu')
    assert logged == ['no imu', 'no lidar', 'no imu (2 similar suppressed)']
