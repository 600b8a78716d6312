"""Tests of ``sparse-enhance process``: calibration from the bag, bag in / bag out."""

import numpy as np
import pytest
from sparse_enhance.data.kitti import load_calibration
from sparse_enhance.errors import ConfigError, DataError
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig
from sparse_enhance.ros import msgconv
from sparse_enhance.ros.bagio import convert_drive, iter_bag_messages
from sparse_enhance.tools import cli
from sparse_enhance.tools.process import (_camera_from_bag, _topics, degraded_topic,
                                          enhanced_topic, process_bag, static_transform)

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
    with pytest.raises(ConfigError, match='no static transform connects nowhere to a '
                       r'\(the tree has the frames a, b, c, x\)'):
        static_transform(edges, 'a', 'nowhere')


@pytest.mark.parametrize('topic, task, expected', [
    (f'{CAM}/image_sr_input', 'sr', f'{CAM}/image_sr_enhanced'),
    ('/cam/image', 'deblur', '/cam/image_enhanced'),
    (f'{CAM}/image_raw', 'sr', f'{CAM}/image_raw_enhanced')])
def test_enhanced_topic(topic, task, expected):
    assert enhanced_topic(topic, task) == expected


def test_degraded_topic_is_the_converted_input_name():
    assert degraded_topic(f'{CAM}/image_raw', 'denoise') == f'{CAM}/image_denoise_input'
    assert enhanced_topic(degraded_topic(f'{CAM}/image_raw', 'sr'), 'sr') == \
        f'{CAM}/image_sr_enhanced'


def test_camera_from_bag_equals_the_kitti_calibration(bag4, kitti_drive_dir):
    from sparse_enhance.ros.baginfo import bag_topics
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
    from sparse_enhance.ros.baginfo import bag_topics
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
    assert report['ground_truth_topic'] == f'{CAM}/image_raw'
    assert not any(p.name.startswith('.') for p in tmp_path.iterdir())
    assert sorted(p.name for p in out.iterdir()) == ['metadata.yaml', 'out.mcap']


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


def test_degrade_refuses_a_bag_that_has_the_degraded_stream(bag4, tmp_path):
    with pytest.raises(ConfigError, match='already holds .*image_sr_input.*without --degrade'):
        process_bag(bag4, tmp_path / 'o', EnhancerConfig.for_task('sr'), degrade=True,
                    progress=False)
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- kitti2mcap bags

K2M_IMAGE = '/kitti/camera_color_left/image_raw'
K2M_INFO = '/kitti/camera_color_left/camera_info'
KITTI_CAL = 'kitti:2011_09_26'


def _process(bag, out, *args):
    return cli.main(['process', str(bag), str(out), *args])


def _bag_files(out):
    import yaml
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return sorted(p.name for p in out.iterdir()), meta['relative_file_paths']


def test_process_enhances_an_image_raw_input_topic(kitti2mcap_bag, tmp_path, capsys):
    # The input is the bag's image_raw: it was taken for ground truth and never fed (0/0).
    out = tmp_path / 'out'
    rc = _process(kitti2mcap_bag, out, '--task', 'deblur', '--input-topic', K2M_IMAGE,
                  '--calibration', KITTI_CAL, '--json', str(tmp_path / 'r.json'))
    assert rc == 0
    import json
    report = json.loads((tmp_path / 'r.json').read_text())
    assert report['frames_in'] == report['frames_out'] == 4 and 'psnr' not in report
    # No velocity topic: LiDAR odometry gives the velocity, so the temporal path runs once
    # a velocity is there (frame 0 has no t-1, frame 1 no velocity before its t-1).
    assert report['fallback_frames'] <= 2
    assert report['output_topic'] == f'{K2M_IMAGE}_enhanced'
    assert report['topics'] == {'input': K2M_IMAGE, 'points': '/kitti/velodyne_points',
                                'imu': '/kitti/imu', 'velocity': None}
    printed = capsys.readouterr().out
    assert '4/4 frames' in printed and '--degrade TASK' in printed
    counts = {}
    for topic, _, _, msg in iter_bag_messages(out):
        counts[topic] = counts.get(topic, 0) + 1
        if topic == f'{K2M_IMAGE}_enhanced':
            assert (msg.width, msg.height) == (1242, 375)
            assert msg.header.frame_id == 'camera_color_left'
    assert counts[f'{K2M_IMAGE}_enhanced'] == counts[f'{K2M_IMAGE}_enhanced/camera_info'] == 4
    assert counts[K2M_IMAGE] == 4 and counts['/tf_static'] == 4
    # The data file is named after the bag, as convert names it (not .out.partial.mcap).
    assert _bag_files(out) == (['metadata.yaml', 'out.mcap'], ['out.mcap'])
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out', 'r.json']
    from sparse_enhance.ros.baginfo import bag_topics
    assert bag_topics(out)['/tf_static'].latched  # written with the latched QoS it lacked


def test_process_that_enhances_nothing_fails_and_writes_nothing(
        synthetic_drive4, kitti2mcap_writer, tmp_path, capsys):
    bag = kitti2mcap_writer(synthetic_drive4, tmp_path / 'empty.mcap', empty=(K2M_IMAGE,))
    rc = _process(bag, tmp_path / 'out', '--task', 'deblur', '--input-topic', K2M_IMAGE,
                  '--calibration', KITTI_CAL)
    assert rc == 1
    err = capsys.readouterr().err
    assert f'no frame enhanced, nothing written: {K2M_IMAGE} holds no message' in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['empty.mcap']


def test_process_without_calibration_names_the_tree_and_suggests_calibration(
        kitti2mcap_bag, tmp_path, capsys):
    rc = _process(kitti2mcap_bag, tmp_path / 'out', '--task', 'deblur', '--input-topic',
                  K2M_IMAGE)
    assert rc == 1
    err = capsys.readouterr().err
    assert 'no static transform connects imu to camera_color_left (the tree has the frames ' \
        'base_link, camera_color_left, velodyne); imu is the frame_id of /kitti/imu: pass ' \
        '--calibration' in err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize('option, topic, expected', [
    ('--input-topic', K2M_INFO, 'sensor_msgs/msg/Image; its sensor_msgs/msg/Image topics: '
     + K2M_IMAGE),
    ('--points-topic', '/kitti/imu', 'sensor_msgs/msg/PointCloud2; its '
     'sensor_msgs/msg/PointCloud2 topics: /kitti/velodyne_points'),
    ('--velocity-topic', '/kitti/imu', 'geometry_msgs/msg/TwistStamped; its '
     'geometry_msgs/msg/TwistStamped topics: none'),
    ('--imu-topic', '/kitti/oxts/imu', 'not in the bag; its sensor_msgs/msg/Imu topics: '
     '/kitti/imu')])
def test_wrong_topics_end_in_one_line(kitti2mcap_bag, tmp_path, capsys, option, topic,
                                      expected):
    args = ['--task', 'deblur', '--calibration', KITTI_CAL, option, topic]
    if option != '--input-topic':
        args += ['--input-topic', K2M_IMAGE]
    assert _process(kitti2mcap_bag, tmp_path / 'out', *args) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and f'{topic} ({option}) ' in err and expected in err


def test_clean_camera_bag_without_an_input_topic_suggests_degrade(kitti2mcap_bag, tmp_path,
                                                                  capsys):
    assert _process(kitti2mcap_bag, tmp_path / 'out', '--task', 'sr') == 1
    err = capsys.readouterr().err
    assert f'image topics in the bag: {K2M_IMAGE}' in err and '--degrade sr' in err
    assert _process(kitti2mcap_bag, tmp_path / 'out') == 1
    assert '--task is required' in capsys.readouterr().err
    assert _process(kitti2mcap_bag, tmp_path / 'out', '--task', 'sr', '--degrade',
                    'denoise') == 1
    assert '--degrade denoise and --task sr differ' in capsys.readouterr().err


def test_degrade_scores_the_output_against_the_clean_frames(kitti2mcap_bag, tmp_path):
    import json

    from sparse_enhance.data import degrade
    from sparse_enhance.data.kitti import kitti_2011_09_26_calibration
    from sparse_enhance.metrics import psnr as score_psnr
    out = tmp_path / 'out'
    rc = _process(kitti2mcap_bag, out, '--degrade', 'sr', '--seed', '7', '--calibration',
                  KITTI_CAL, '--json', str(tmp_path / 'r.json'))
    assert rc == 0
    report = json.loads((tmp_path / 'r.json').read_text())
    low, high = f'{CAM}/image_sr_input', f'{CAM}/image_sr_enhanced'
    assert report['frames_in'] == report['frames_out'] == 4
    assert (report['input_topic'], report['degraded_topic'], report['output_topic'],
            report['ground_truth_topic']) == (K2M_IMAGE, low, high, K2M_IMAGE)
    clean, lows, highs, low_infos = [], {}, {}, {}
    for topic, _, _, msg in iter_bag_messages(out):
        stamp = msgconv.stamp_to_ns(msg.header.stamp) if hasattr(msg, 'header') else None
        if topic == K2M_IMAGE:
            clean.append((stamp, msgconv.image_to_rgb(msg)))
        elif topic == low:
            lows[stamp] = msgconv.image_to_rgb(msg)
        elif topic == f'{low}/camera_info':
            low_infos[stamp] = msgconv.camera_info_to_K(msg)
        elif topic == high:
            highs[stamp] = msgconv.image_to_rgb(msg)
    assert len(clean) == len(lows) == len(low_infos) == len(highs) == 4
    cal = kitti_2011_09_26_calibration()
    psnr, input_psnr = [], []
    for i, (stamp, image) in enumerate(clean):
        # Frame i is degraded as convert --degrade degrades it: rng(seed + i).
        expected = degrade.degrade(image, 'sr', rng=np.random.default_rng(7 + i))
        np.testing.assert_array_equal(lows[stamp], expected)
        K, size = low_infos[stamp]
        assert size == (310, 93)
        np.testing.assert_allclose(K, degrade.degraded_intrinsics(cal.K, 'sr'), atol=1e-9)
        target = degrade.target_for(image, 'sr')
        psnr.append(score_psnr(highs[stamp], target))
        input_psnr.append(score_psnr(degrade.upscale_bicubic(expected, 4), target))
    np.testing.assert_allclose(report['psnr'], np.mean(psnr), rtol=1e-9)
    np.testing.assert_allclose(report['input_psnr'], np.mean(input_psnr), rtol=1e-9)
    assert 15.0 < report['input_psnr'] < 45.0 and np.isfinite(report['ssim'])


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
