"""live-eval: its own reader, degradations and scores with known answers; one live run."""

import json
import math
import os

import cv2
import numpy as np
import pytest
from sparse_enhance.tools import live_eval as le


def test_noise_is_seeded_per_frame_and_has_sigma_25():
    image = np.full((200, 200, 3), 128, np.uint8)
    first, clean = le.degrade_frame('denoise', image, index=7, seed=3)
    again, _ = le.degrade_frame('denoise', image, index=7, seed=3)
    other, _ = le.degrade_frame('denoise', image, index=8, seed=3)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    assert clean is image
    residual = first.astype(np.float64) - 128
    assert residual.std() == pytest.approx(25.0, rel=0.02)
    assert abs(residual.mean()) < 0.3
    # PSNR of unclipped Gaussian noise of sigma 25 (plus rounding): 20 log10(255 / 25).
    assert le.psnr(first, image) == pytest.approx(20 * math.log10(255 / 25), abs=0.1)


def test_blur_is_a_sigma_2_gaussian_with_a_13_tap_kernel():
    assert le.blur_kernel_size(2.0) == 13 and le.blur_kernel_size(0.5) == 5
    image = np.zeros((41, 41, 3), np.uint8)
    image[20, 20] = 255
    out = le.blur(image, 2.0).astype(np.float64)[..., 0]
    taps = cv2.getGaussianKernel(13, 2.0)[:, 0]
    np.testing.assert_allclose(out[14:27, 14:27], np.rint(255 * np.outer(taps, taps)), atol=1)
    assert np.all(out[:14] == 0) and np.all(out[27:] == 0)
    # Second moment of the spread (float, no rounding): sigma^2 = 4 px^2 per axis, less the
    # tails the 13-tap kernel cuts.
    impulse = np.zeros((41, 41))
    impulse[20, 20] = 1.0
    spread = le.blur(impulse, 2.0).sum(axis=1)
    ys = np.arange(41) - 20
    assert (spread * ys ** 2).sum() / spread.sum() == pytest.approx(4.0, rel=0.03)


@pytest.mark.parametrize('kernel', le.KERNELS['sr'])
def test_sr_crops_top_left_and_downscales_4x(kernel):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    lr, clean = le.degrade_frame('sr', image, index=0, kernel=kernel)
    assert clean.shape == (372, 1240, 3) and lr.shape == (93, 310, 3)
    np.testing.assert_array_equal(clean, image[:372, :1240])
    flat = np.full((8, 8, 3), 77, np.uint8)
    np.testing.assert_array_equal(le.downscale(flat, kernel), np.full((2, 2, 3), 77))
    assert le.input_reference('sr', lr).shape == clean.shape


def test_the_blur_kernels_outside_training_known_answers():
    # The disk: symmetric, sum 1, flat inside radius - 0.5, nothing beyond radius + 0.5.
    disk = le.disk_kernel(3.0)
    assert disk.shape == (7, 7) and disk.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(disk, disk.T)
    np.testing.assert_allclose(disk, disk[::-1, ::-1])
    assert disk[3, 3] == disk[3, 1] and disk[0, 0] == 0.0 and disk[0, 3] > 0
    # The motion blur: sum 1, point-symmetric, its taps along the 22-degree line through the
    # centre (the second moments' principal axis), 11 px long.
    motion = le.motion_kernel(11, 22.0)
    assert motion.shape == (11, 11) and motion.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(motion, motion[::-1, ::-1], atol=1e-6)
    y, x = np.mgrid[:11, :11] - 5.0
    y = -y     # image rows grow downwards; the angle is counted upwards
    cxx, cyy, cxy = ((motion * x * x).sum(), (motion * y * y).sum(), (motion * x * y).sum())
    assert math.degrees(0.5 * math.atan2(2 * cxy, cxx - cyy)) == pytest.approx(22.0, abs=2.0)
    # What the frames get: a constant image stays, an impulse spreads into the kernel.
    flat = np.full((20, 20, 3), 90, np.uint8)
    for kernel in ('disk', 'motion'):
        out, clean = le.degrade_frame('deblur', flat, index=0, kernel=kernel)
        np.testing.assert_array_equal(out, flat)
        assert clean is flat
    impulse = np.zeros((31, 31), np.float32)
    impulse[15, 15] = 1.0
    np.testing.assert_allclose(le.filter_blur(impulse, motion)[10:21, 10:21], motion[::-1, ::-1],
                               atol=1e-7)


def test_poisson_noise_grows_with_the_signal():
    rng = np.random.default_rng(0)
    dark = le.add_poisson_noise(np.full((300, 300, 3), 20, np.uint8), rng).astype(np.float64)
    bright = le.add_poisson_noise(np.full((300, 300, 3), 200, np.uint8),
                                  rng).astype(np.float64)
    # Variance x / photons + read^2: 20 / 0.3 + 25 = 91.7, 200 / 0.3 + 25 = 691.7.
    assert dark.var() == pytest.approx(20 / 0.3 + 25, rel=0.05)
    assert bright.var() == pytest.approx(200 / 0.3 + 25, rel=0.05)
    assert dark.mean() == pytest.approx(20, abs=0.3)
    assert bright.mean() == pytest.approx(200, abs=0.3)
    first, _ = le.degrade_frame('denoise', np.full((50, 50, 3), 128, np.uint8), index=3,
                                kernel='poisson')
    again, _ = le.degrade_frame('denoise', np.full((50, 50, 3), 128, np.uint8), index=3,
                                kernel='poisson')
    np.testing.assert_array_equal(first, again)
    assert 'Poisson' in le.degradation_name('denoise', 'poisson', 0)
    assert 'Gaussian noise sigma 25' in le.degradation_name('denoise', None, 0)


def test_a_kernel_of_another_task_is_refused(tmp_path):
    from sparse_enhance.errors import ConfigError
    with pytest.raises(ConfigError, match='--kernel for deblur'):
        le.live_eval(tmp_path, 'deblur', kernel='area')


def test_area_downscale_is_the_block_mean():
    block = np.arange(16, dtype=np.uint8).reshape(4, 4)
    image = np.repeat(np.tile(block, (2, 2))[..., None], 3, axis=2)
    np.testing.assert_array_equal(le.downscale(image, 'area'), np.full((2, 2, 3), 8))


def test_scale_intrinsics_keeps_pixel_centres():
    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]])
    K4 = le.scale_intrinsics(K, 4)
    assert K4[0, 0] == pytest.approx(721.5 / 4) and K4[1, 1] == pytest.approx(721.5 / 4)
    # The centre of HR pixel (4u + 1.5) is LR pixel u.
    assert K4[0, 2] == pytest.approx((609.6 + 0.5) / 4 - 0.5)
    assert K4[1, 2] == pytest.approx((172.9 + 0.5) / 4 - 0.5) and K4[2, 2] == 1


def test_unsharp_mask_known_answers():
    flat = np.full((20, 20, 3), 100, np.uint8)
    np.testing.assert_array_equal(le.unsharp_mask(flat, 1.5, 2.0), flat)
    step = np.zeros((20, 20, 3), np.uint8)
    step[:, 10:] = 200
    out = le.unsharp_mask(step, 1.0, 2.0).astype(int)
    # Overshoot on both sides of the edge, flat far away.
    assert out[5, 9, 0] == 0 and out[5, 10, 0] > 200 and out[5, 0, 0] == 0
    assert out[5, 19, 0] == 200


def test_unsharp_and_nlm_improve_their_degradation():
    rng = np.random.default_rng(0)
    clean = cv2.GaussianBlur(rng.integers(0, 256, (64, 96, 3)).astype(np.uint8), (0, 0), 3)
    clean = np.clip((clean.astype(float) - 128) * 4 + 128, 0, 255).astype(np.uint8)
    blurred = le.blur(clean, 2.0)
    assert le.psnr(le.unsharp_mask(blurred, 1.0, 2.0), clean) > le.psnr(blurred, clean)
    noisy = [le.add_noise(clean, 25.0, np.random.default_rng(i)) for i in range(3)]
    for index in (0, 1, 2):   # the ends take the frame alone
        out = le.nlm_denoise(noisy, index, 10.0)
        assert le.psnr(out, clean) > le.psnr(noisy[index], clean) + 1.0


def test_imu_series_interpolates_linearly_and_rotates_the_velocity():
    stamps = np.array([0, 100_000_000], np.int64)
    oxts = np.zeros((2, 30))
    oxts[:, 17] = [0.0, 1.0]        # wx
    oxts[:, 11] = [2.0, 4.0]        # ax
    oxts[:, 8] = 10.0               # vf
    oxts[:, 4] = np.radians(30.0)   # pitch: nose up
    s = le.imu_series(stamps, oxts, 100.0, 0, 150_000_000)
    np.testing.assert_array_equal(s['stamps_ns'], np.arange(16) * 10_000_000)
    np.testing.assert_allclose(s['gyro'][:11, 0], np.linspace(0, 1, 11), atol=1e-12)
    np.testing.assert_allclose(s['gyro'][11:, 0], 1.0)   # held after the last record
    np.testing.assert_allclose(s['accel'][5, 0], 3.0)
    # Level forward 10 m/s seen from a body pitched up 30 deg (y left: pitch about y).
    c, sn = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(s['velocity'][0], [10 * c, 0, 10 * sn], atol=1e-12)


def test_frame_stamps_are_exact_100_ms_steps():
    oxts = 1_317_000_000_000_000_000 + np.array([0, 100_003_000, 199_998_000, 300_001_000])
    out = le.frame_stamps(oxts)
    np.testing.assert_array_equal(np.diff(out), 100_000_000)
    assert abs(int(out[0]) - int(oxts[0])) < 3_000_000


def test_parse_timestamps():
    text = '2011-09-26 13:02:44.334218817\n2011-09-26 13:02:44.434218817\n\n'
    out = le.parse_timestamps(text)
    assert out.dtype == np.int64 and int(out[1] - out[0]) == 100_000_000
    assert int(out[0]) % 1_000_000_000 == 334_218_817


def test_attribute_diagnostics_takes_the_last_status_before_the_next_output():
    received = [(10, 100), (20, 200), (30, 300)]
    diags = [(90, {'network': 'a'}), (150, {'network': 'b'}), (180, {'network': 'c'}),
             (310, {'network': 'd'})]
    out = le.attribute_diagnostics(received, diags)
    assert out == {10: {'network': 'c'}, 20: {}, 30: {'network': 'd'}}


def test_summarize_means_over_frames_out():
    rows = [{'psnr_out': 30.0, 'psnr_in': 20.0, 'psnr_classical': 25.0, 'latency_ms': 10.0},
            {'psnr_out': None, 'psnr_in': 99.0, 'psnr_classical': 99.0, 'latency_ms': None},
            {'psnr_out': 32.0, 'psnr_in': 24.0, 'psnr_classical': 26.0, 'latency_ms': 30.0}]
    s = le.summarize(rows)
    assert s['frames_out'] == 2 and s['psnr_out'] == 31.0 and s['gain'] == 9.0
    assert s['vs_classical'] == 5.5 and s['latency_p50_ms'] == 20.0
    assert le.summarize(rows[1:2]) == {'frames_out': 0}


def test_node_command_puts_the_overrides_after_the_params_file(tmp_path):
    drive = le.LiveDrive(folder=tmp_path, calib_dir=tmp_path, K=np.eye(3), image_size=(8, 8),
                         image_paths=[], scan_paths=[], oxts=np.zeros((0, 30)),
                         stamps_ns=np.zeros(0, np.int64), synthetic=False)
    cmd = le.node_command('deblur', drive, ['weights:=x.pt'])
    params_file = cmd.index('--params-file')
    assert cmd[params_file + 1].endswith('config/deblur.yaml')
    assert cmd.index('weights:=x.pt') > params_file
    assert 'image:=/live_eval/image_deblur_input' in cmd
    assert 'velocity_model:=measured' not in cmd


def test_cli_registers_live_eval():
    from sparse_enhance.tools import cli
    args = cli.build_parser().parse_args(['live-eval', 'DRIVE', '--task', 'sr', '--compare',
                                          'single', 'velocity', '--params', 'num_sweeps:=3'])
    assert args.compare == ['single', 'velocity'] and args.params == ['num_sweeps:=3']
    assert args.rate == 2.0 and args.velocity == 'off' and args.kernel is None


def test_read_drive_of_a_synthetic_drive(tiny_drive):
    drive = le.read_drive(tiny_drive)
    assert len(drive.image_paths) == 6 and drive.oxts.shape == (6, 30) and drive.synthetic
    assert drive.image_size == (320, 96)
    np.testing.assert_array_equal(np.diff(drive.stamps_ns), 100_000_000)
    frames = le.load_frames(drive, 'sr', 1, 4)
    assert [f.index for f in frames] == [1, 2, 3] and frames[0].degraded.shape == (24, 80, 3)
    assert len(frames[0].scan) % 16 == 0


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_live_eval_runs_the_real_node(tiny_drive, tmp_path, capsys, monkeypatch):
    from sparse_enhance.tools import cli
    monkeypatch.setenv('ROS_DOMAIN_ID', os.environ.get('ROS_DOMAIN_ID',
                                                       str(1 + os.getpid() % 100)))
    out = tmp_path / 'live.json'
    rc = cli.main(['live-eval', str(tiny_drive), '--task', 'denoise', '--frames', '0:4',
                   '--rate', '2', '--velocity', 'on', '--params', 'queue_size:=10',
                   '--json', str(out)])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    r = json.loads(out.read_text())
    (p,) = r['passes']
    s = p['summary']
    # A queue that holds every frame: none is dropped however slow the machine.
    assert s['frames_in'] == 4 and s['frames_out'] == 4, printed
    for key in ('psnr_out', 'psnr_in', 'psnr_classical', 'gain'):
        assert math.isfinite(s[key]), key
    done = [f for f in p['per_frame'] if f['psnr_out'] is not None]
    # The network of a frame comes from the /diagnostics status after its output; on a loaded
    # machine the 0.1 s timer may miss one ('unknown'), never name something else.
    known = [f for f in done if f['network'] != 'unknown']
    assert known and all(f['network'].endswith('.pt') for f in known), p['per_frame']
    assert all(f['velocity_source'] == 'topic' for f in known), p['per_frame']
    assert p['node']['frames_in'] == '4' and p['node']['dropped_frames'] == '0'
    assert 'mean over' in printed


def test_node_params_must_be_ros_overrides():
    from sparse_enhance.errors import ConfigError
    from sparse_enhance.tools.demo import check_node_params
    check_node_params(['refine:=rotation', 'queue_size:=10'])
    with pytest.raises(ConfigError, match='K:=V'):
        check_node_params(['refine:=rotation', 'queue_size=10'])


def test_the_summary_names_the_deblur_networks_frame_prior():
    summary = {'psnr_out': 28.0, 'gain': 4.0, 'vs_classical': 1.0, 'frames_out': 3,
               'frames_in': 3}
    r = {'task': 'deblur', 'drive': 'D', 'frames': [0, 3], 'degradation': 'blur',
         'classical': 'unsharp', 'prior_psnr': 27.5,
         'passes': [{'label': 'ours', 'summary': summary}]}
    lines = le.comparison_lines(r)
    assert any('frame prior alone' in line and '27.50 dB' in line for line in lines)
    r['prior_psnr'] = None
    assert not any('prior' in line for line in le.comparison_lines(r))
