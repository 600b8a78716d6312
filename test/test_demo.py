"""README command 1 end to end: synth -> bag -> real enhance_node process -> replay -> report."""

import json

import cv2
import pytest

from sparse_enhance.tools import cli


@pytest.mark.slow
def test_demo_runs_end_to_end_for_one_task(tmp_path, capsys):
    out = tmp_path / 'demo'
    # Rate 0.1 (1 s a frame): this shared CI machine must not turn into a drop test.
    rc = cli.main(['demo', '--task', 'denoise', '--frames', '4', '--moving', '0', '--rate', '0.1',
                   '--out', str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    assert 'sensor_msgs/msg/Image' in printed
    report = json.loads((out / 'denoise_report.json').read_text())
    output = report['outputs']['/kitti/camera_color_left/image_denoise_enhanced']
    # Every one of the 4 input frames came back from the node, matched by stamp.
    assert output['input_frames'] == 4
    assert output['matched'] == 4 and output['ratio'] == 1.0
    preview = cv2.imread(str(out / 'preview.png'))
    assert preview is not None and preview.shape == (750, 1242, 3)
    side = cv2.imread(str(out / 'denoise_side_by_side.png'))
    assert side is not None and side.shape == (3 * 375, 1242, 3)
