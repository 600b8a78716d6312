"""Tests of ``bench nets`` (sparse_enhance/tools/bench_nets.py); no timing assertions."""

import json

from sparse_enhance.tools import bench_nets


def test_bench_nets_reports_each_runtime(tmp_path, capsys):
    out = tmp_path / 'nets.json'
    rc = bench_nets.main(['--tasks', 'sr', '--variants', 'single', 'ours_m', '--runs', '2',
                          '--warmup', '0', '--runtimes', 'eager', 'jit', '--json', str(out)])
    assert rc == 0
    rows = json.loads(out.read_text())
    assert [(r['variant'], r['runtime']) for r in rows] == [
        ('single', 'eager'), ('single', 'jit'), ('ours_m', 'eager'), ('ours_m', 'jit')]
    for row in rows:
        assert row['min_ms'] <= row['median_ms'] <= row['p90_ms'] and row['cpu_ms'] > 0
        assert row['params'] > 10_000 and row['size_mb'] < 5
    text = capsys.readouterr().out
    assert 'sr       ours_m' in text and 'jit' in text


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
