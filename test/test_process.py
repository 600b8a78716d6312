"""Tests of ``sparse-enhance process``: calibration from the bag, bag in / bag out."""

import numpy as np
import pytest
from sparse_enhance import msgconv
from sparse_enhance.bag import convert_drive, iter_bag_messages
from sparse_enhance.data.kitti import load_calibration
from sparse_enhance.enhancer import EnhancerConfig
from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.tools import cli
from sparse_enhance.tools.process import (_camera_from_bag, _topics, enhanced_topic,
                                          process_bag, static_transform)

pytestmark = pytest.mark.timeout(300)

CAM = '/kitti/camera_color_left'


@pytest.fixture(scope='module')
def bag4(kitti_drive_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp('process') / 'bag4'
    convert_drive(kitti_drive_dir, out, degrade=['sr'], frames=4, progress=False)
    return out


def _rot_z(deg, t):
    a = np.deg2rad(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = t
    return T


def test_static_transform_composes_and_inverts():
    T_a_b, T_b_c = _rot_z(30, [1, 0, 0]), _rot_z(-10, [0, 2, 0])
    edges = [('a', 'b', T_a_b), ('b', 'c', T_b_c), ('a', 'x', np.eye(4))]
    np.testing.assert_allclose(static_transform(edges, 'a', 'c'), T_a_b @ T_b_c, atol=1e-12)
    np.testing.assert_allclose(static_transform(edges, 'c', 'a'),
                               np.linalg.inv(T_a_b @ T_b_c), atol=1e-12)
    np.testing.assert_allclose(static_transform(edges, 'c', 'c'), np.eye(4))
    with pytest.raises(ConfigError, match='no static transform'):
        static_transform(edges, 'a', 'nowhere')


@pytest.mark.parametrize('topic, task, expected', [
    (f'{CAM}/image_sr_input', 'sr', f'{CAM}/image_sr_enhanced'),
    ('/cam/image', 'deblur', '/cam/image_enhanced')])
def test_enhanced_topic(topic, task, expected):
    assert enhanced_topic(topic, task) == expected


def test_camera_from_bag_equals_the_kitti_calibration(bag4, kitti_drive_dir):
    from sparse_enhance.player import bag_topics
    topics = _topics(bag_topics(bag4), 'sr', dict.fromkeys(('input', 'points', 'imu',
                                                            'velocity')))
    assert topics == {'input': f'{CAM}/image_sr_input', 'points': '/kitti/velo/pointcloud',
                      'imu': '/kitti/oxts/imu', 'velocity': '/kitti/oxts/gps/vel'}
    camera = _camera_from_bag(bag4, topics)
    cal = load_calibration(kitti_drive_dir.parent)
    assert camera.size == (310, 93)
    np.testing.assert_allclose(camera.T_cam_lidar, cal.T_cam2_velo, atol=1e-9)
    np.testing.assert_allclose(camera.T_cam_imu, cal.T_cam2_imu, atol=1e-9)
    np.testing.assert_allclose(camera.K[0, 0], cal.K[0, 0] / 4, rtol=1e-12)


def test_missing_input_topic_is_named(bag4):
    from sparse_enhance.player import bag_topics
    with pytest.raises(ConfigError, match='image_denoise_input'):
        _topics(bag_topics(bag4), 'denoise', dict.fromkeys(('input', 'points', 'imu',
                                                            'velocity')))


def test_process_writes_every_frame_and_keeps_the_input(bag4, tmp_path):
    out = tmp_path / 'out'
    report = process_bag(bag4, out, EnhancerConfig.for_task('sr'), progress=False)
    assert report['frames_in'] == report['frames_out'] == 4 and report['dropped'] == 0
    assert report['fallback_frames'] <= 1  # frame 0 of a centered stream may have no t-1 data
    inputs, outputs, infos, raw_count = {}, {}, {}, 0
    for topic, _, _, msg in iter_bag_messages(out):
        stamp = msgconv.stamp_to_ns(msg.header.stamp) if hasattr(msg, 'header') else None
        if topic == f'{CAM}/image_sr_input':
            inputs[stamp] = msg
        elif topic == f'{CAM}/image_sr_enhanced':
            outputs[stamp] = msgconv.image_to_rgb(msg)
            assert msg.header.frame_id == 'camera_color_left'
        elif topic == f'{CAM}/image_sr_enhanced/camera_info':
            infos[stamp] = msgconv.camera_info_to_K(msg)
        elif topic == f'{CAM}/image_raw':
            raw_count += 1
    assert sorted(outputs) == sorted(inputs) == sorted(infos) and raw_count == 4
    assert {im.shape for im in outputs.values()} == {(372, 1240, 3)}
    K, size = next(iter(infos.values()))
    assert size == (1240, 372)
    assert 'psnr' in report and np.isfinite(report['psnr'])
    assert not any(p.name.startswith('.') for p in tmp_path.iterdir())


def test_existing_output_needs_force(bag4, tmp_path):
    (tmp_path / 'out').mkdir()
    with pytest.raises(DataError, match='already exists'):
        process_bag(bag4, tmp_path / 'out', EnhancerConfig.for_task('sr'), progress=False)


def test_cli_process_prints_a_report(bag4, tmp_path, capsys):
    import json
    rc = cli.main(['process', str(bag4), str(tmp_path / 'o'), '--task', 'sr', '--mode',
                   'causal', '--json', str(tmp_path / 'r.json')])
    assert rc == 0
    assert '4/4 frames' in capsys.readouterr().out
    assert json.loads((tmp_path / 'r.json').read_text())['frames_out'] == 4


def test_ignored_imu_sends_every_frame_through_the_single_frame_network(bag4, tmp_path):
    from sparse_enhance.nets.weights import weights_path
    report = process_bag(bag4, tmp_path / 'a', EnhancerConfig.for_task('sr'), progress=False,
                         ignore=['imu'])
    assert report['fallback_frames'] == 4 and report['networks'] == {'sr_single.pt': 4}
    assert set(report['psnr_by_network']) == {'sr_single.pt'}
    # The rule before the single-frame fallback network: Ours-M with frame t in every slot.
    config = EnhancerConfig.for_task('sr', fallback_weights=str(weights_path('sr', 'ours_m')))
    before = process_bag(bag4, tmp_path / 'b', config, progress=False, ignore=['imu'])
    assert before['networks'] == {'sr_ours_m.pt': 4}
    assert before['psnr'] != report['psnr']
