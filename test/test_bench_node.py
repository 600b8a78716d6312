"""Tests of ``bench node`` (sparse_enhance/tools/bench_node.py).

Its statistics with known answers, and one short run of the real node on a tiny synthetic
drive (no timing assertions).
"""

import json
import os

import numpy as np
import pytest

from sparse_enhance.tools import bench_node


def test_percentiles_known_answers():
    stats = bench_node.percentiles(list(range(101)))   # 0..100
    assert (stats['p50'], stats['p90'], stats['p99'], stats['max']) == (50, 90, 99, 100)
    assert stats['mean'] == 50
    assert bench_node.percentiles([]) == {}


def test_latency_growth_of_a_flat_and_a_growing_run():
    t = np.arange(0, 60, 0.1)
    flat = bench_node.latency_growth(t, np.full_like(t, 80.0))
    assert flat['slope_ms_per_min'] == pytest.approx(0.0, abs=1e-9)
    assert flat['first_third_p50_ms'] == flat['last_third_p50_ms'] == 80.0 and flat['flat']
    # 1 ms more every second: +60 ms/min; thirds 20 s apart in the middle: +40 ms.
    growing = bench_node.latency_growth(t, 100.0 + t)
    assert growing['slope_ms_per_min'] == pytest.approx(60.0)
    assert growing['last_third_p50_ms'] - growing['first_third_p50_ms'] == pytest.approx(40.0)
    assert not growing['flat']
    # Within max(10 ms, 10 %) is flat: +9 ms on 50 ms, and +19 ms on 200 ms.
    assert bench_node.latency_growth([0, 1, 2, 3, 4, 5], [50, 50, 55, 55, 59, 59])['flat']
    assert bench_node.latency_growth([0, 1, 2], [200, 210, 219])['flat']
    assert not bench_node.latency_growth([0, 1, 2], [200, 210, 221])['flat']
    assert bench_node.latency_growth([0, 1], [1, 2]) == {}


def test_rss_growth_after_warm_up():
    mib = 2 ** 20
    t = [0, 1, 2, 3, 4, 5]
    rss = [100 * mib, 400 * mib, 400 * mib, 404 * mib, 418 * mib, 410 * mib]
    g = bench_node.rss_growth(t, rss, warmup_s=2.0)   # the start-up climb is left out
    assert g['warmup_rss_mib'] == 400 and g['max_rss_mib'] == 418
    assert g['growth'] == pytest.approx(0.045)
    assert g['trend'] == pytest.approx(410 / 400 - 1) and g['ok']    # one sample a tenth here
    assert g['slope_mib_per_min'] == pytest.approx(60 * 4.4)  # 22 / 5 MiB a second
    # A leak: 1 % a sample, forever.
    leak = [400 * mib * 1.01 ** i for i in range(40)]
    assert not bench_node.rss_growth(list(range(40)), leak, warmup_s=0.0)['ok']
    # A high-water mark after warm-up, then flat, with a sawtooth trim: not a leak.
    saw = [400 * mib] * 5 + [440 * mib, 400 * mib] * 15 + [405 * mib] * 5
    h = bench_node.rss_growth(list(range(40)), saw, warmup_s=0.0)
    assert h['ok'] and h['growth'] == pytest.approx(0.10)
    assert bench_node.rss_growth(t, rss, warmup_s=10.0) == {}
    assert bench_node.warmup_seconds(60) == 6.0 and bench_node.warmup_seconds(600) == 60.0
    assert bench_node.warmup_seconds(5) == 2.0


def test_pair_latencies_by_stamp():
    sent = {10: 1_000_000, 20: 2_000_000, 30: 3_000_000}
    received = [(10, 5_000_000), (99, 6_000_000), (10, 7_000_000), (30, 9_000_000)]
    assert bench_node.pair_latencies(sent, received) == [(5_000_000, 4.0), (9_000_000, 6.0)]


def test_seam_losses_tell_the_loop_from_the_steady_state():
    sent = list(range(100, 130))            # three passes of 10 frames
    lost = {100, 101, 105, 110, 119, 121, 125}
    # 100, 101: the first pass's start is no seam; 110 and 119 / 121 are around the seams
    # of passes 2 and 3; 105, 125 lie mid-pass.
    counts = bench_node.seam_losses(sent, set(sent) - lost, 10)
    assert counts == {'near_seams': 3, 'elsewhere': 4}
    assert bench_node.seam_losses(sent, set(sent), 10) == {'near_seams': 0, 'elsewhere': 0}


def test_read_proc_of_this_process():
    cpu_s, rss, peak = bench_node.read_proc(os.getpid())
    assert cpu_s > 0 and 0 < rss <= peak


def test_process_tree_and_machine_cpu_of_this_machine():
    import subprocess
    import sys
    child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'])
    try:
        assert child.pid in bench_node.process_tree(os.getpid())
        own, tree = bench_node.read_proc(os.getpid()), bench_node.read_tree(os.getpid())
        assert tree[0] >= own[0] and tree[1] > own[1]   # the child's RSS is in the sum
    finally:
        child.kill()
        child.wait()
    busy0, steal0, total0 = bench_node.read_machine_cpu()
    sum(range(200_000))
    busy1, steal1, total1 = bench_node.read_machine_cpu()
    assert 0 <= busy0 <= busy1 and 0 <= steal0 <= steal1 and busy1 + steal1 <= total1
    assert total1 > total0 or busy1 == busy0


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_bench_node_runs_the_real_node_and_reports(tiny_drive, tmp_path, capsys, monkeypatch):
    from sparse_enhance.tools import cli
    monkeypatch.setenv('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    out = tmp_path / 'node.json'
    rc = cli.main(['bench', 'node', '--task', 'sr', '--seconds', '3', '--rate', '5',
                   '--data', str(tiny_drive), '--json', str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    (r,) = json.loads(out.read_text())
    assert r['task'] == 'sr' and r['mode'] == 'centered' and r['drive_frames'] == 6
    assert r['frames_in'] >= 6 and 0 < r['frames_out'] <= r['frames_in']
    assert r['frames_not_returned'] == r['frames_in'] - r['frames_out']
    lat = r['latency_ms']
    assert 0 < lat['p50'] <= lat['p90'] <= lat['p99'] <= lat['max']
    assert r['node_cpu_per_wall'] > 0 and r['node_peak_rss_mib'] > 50
    # The node's diagnostics reached the bench: its counts and every stage of the full path.
    assert {f'missing_{s}' for s in ('image', 'points', 'imu', 'velocity')} <= set(r['node'])
    assert r['node']['resets'] == 0   # the looped drive's stamps run on (no backward jump)
    for stage in ('deserialize', 'sync', 'egomotion', 'sweeps', 'projection_flow', 'remap',
                  'confidence', 'net', 'serialize', 'publish'):
        assert r['stages_ms'][stage] >= 0, stage
    assert 'lost in transit (stamp gaps): image' in printed and 'network' in printed
