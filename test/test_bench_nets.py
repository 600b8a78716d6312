"""Tests of ``bench nets`` (sparse_enhance/tools/bench_nets.py); no timing assertions."""

import json

from sparse_enhance.tools import bench_nets


def test_bench_nets_reports_each_runtime(tmp_path, capsys):
    out = tmp_path / 'nets.json'
    rc = bench_nets.main(['--tasks', 'sr', '--variants', 'single', 'ours_m', '--runs', '2',
                          '--warmup', '0', '--runtimes', 'eager', 'jit', 'openvino',
                          '--json', str(out)])
    assert rc == 0
    rows = json.loads(out.read_text())
    assert [(r['variant'], r['runtime']) for r in rows] == [
        (variant, runtime) for variant in ('single', 'ours_m')
        for runtime in ('eager', 'jit', 'openvino')]
    for row in rows:
        assert row['min_ms'] <= row['median_ms'] <= row['p90_ms'] and row['cpu_ms'] > 0
        assert row['params'] > 10_000 and row['size_mb'] < 5
        assert row['reference'] == 'jit' and row['setup_s'] >= 0
        jit = next(r for r in rows if r['variant'] == row['variant'] and r['runtime'] == 'jit')
        assert row['cpu_ratio'] == row['cpu_ms'] / jit['cpu_ms']
        assert row['wall_ratio'] == row['median_ms'] / jit['median_ms']
    text = capsys.readouterr().out
    assert 'sr       ours_m' in text and 'openvino' in text and 'xjit wall' in text


def test_runtimes_take_turns():
    order = []
    times = bench_nets.time_runtimes({'a': lambda: order.append('a'),
                                      'b': lambda: order.append('b')}, count=2, warmup=1)
    assert order == ['a', 'b'] * 3
    assert [len(times[k]['wall']) for k in 'ab'] == [2, 2]


def test_runs_sleep_the_gap_between_them(monkeypatch):
    import time
    slept = []
    monkeypatch.setattr(time, 'sleep', slept.append)
    bench_nets.time_runtimes({'a': lambda: None, 'b': lambda: None}, count=2, warmup=1,
                             gap_s=0.05)
    assert slept == [0.05] * 6      # after every run, warm-up ones included


def test_background_load_runs_a_child_while_in_the_context():
    with bench_nets.background_load(0.0) as none:
        assert none is None
    with bench_nets.background_load(0.3) as proc:
        assert proc.is_alive()
    assert not proc.is_alive()
    import pytest
    with pytest.raises(ValueError, match='load must be in'):
        with bench_nets.background_load(1.5):
            pass


def test_bench_nets_records_the_gap_and_the_load(tmp_path, capsys):
    out = tmp_path / 'nets.json'
    assert bench_nets.main(['--tasks', 'sr', '--variants', 'single', '--runs', '1',
                            '--warmup', '0', '--runtimes', 'eager', '--gap-ms', '5',
                            '--load', '0.2', '--json', str(out)]) == 0
    row = json.loads(out.read_text())[0]
    assert row['gap_ms'] == 5.0 and row['load'] == 0.2
    assert '5 ms between calls; one core 20 % busy' in capsys.readouterr().out


def test_bench_nets_times_the_architecture_of_the_weights(tmp_path):
    from sparse_enhance.nets import build_net, count_parameters, save_weights
    net = build_net('sr', 'single', features=8, num_blocks=2)
    save_weights(tmp_path / 'sr_single.pt', net, task='sr', variant='single', block_size=3,
                 num_sweeps=0, training_data=[], val_psnr=None)
    out = tmp_path / 'nets.json'
    assert bench_nets.main(['--tasks', 'sr', '--variants', 'single', 'ours_m', '--runs', '1',
                            '--warmup', '0', '--runtimes', 'eager', '--weights-dir',
                            str(tmp_path), '--json', str(out)]) == 0
    rows = json.loads(out.read_text())
    assert rows[0]['params'] == count_parameters(net)
    # No weights file for ours_m there: the default architecture.
    assert rows[1]['params'] == count_parameters(build_net('sr', 'ours_m'))
