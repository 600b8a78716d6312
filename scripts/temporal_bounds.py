"""What the temporal frames can add at all: classical multi-frame bounds for deblurring and SR.

Usage::

    python scripts/temporal_bounds.py deblur DRIVE [--frames A:B] [--sigma S]
    python scripts/temporal_bounds.py sr DRIVE [--frames A:B] [--kernel cubic|area] [--net]

``deblur``: each frame t of the range, its two neighbours simulated as frame t itself moved
by a random sub-pixel shift (a Fourier shift: exact for the band-limited image), every one
blurred by the same Gaussian (``--sigma``, one steady blur, as ``live-eval --task deblur``)
and rounded to 8 bits as a camera gives them. Then the Wiener deconvolution with the known
kernel of frame t alone against that of the mean of the three frames aligned *perfectly*
(the inverse shifts), each with the regularisation that scores best on the truth (an
oracle). The difference is what three frames add to a non-blind linear deconvolution with
no alignment error at all: the 8-bit rounding averaged down, nothing else.

``sr``: frames t-1, t, t+1 of the drive, the top-left 1240x372 crop downscaled 4x with
``cv2.resize`` (``--kernel``: cubic, aliased, or area), and iterative back-projection from
bicubic upsampling (10 iterations, step 0.3) on frame t alone against all three frames,
their flows from OpenCV DIS (medium) on the clean HR frames (``oracle``: the motion
exactly as the scene has it, to a good optical flow's precision) and on the bicubic
upsampling of the degraded frames (``degraded``: what a flow from the inputs gives). With
``--net`` the back-projection starts from the shipped single-frame SR network's output
instead (5 iterations), the second flow from the network's outputs of the three frames: what
a classical multi-frame step after the network would add.

Prints mean PSNR (dB, 8-bit, peak 255; SR with an 8 px border crop) over the frames.
Numbers quoted in docs/results.md ("What the temporal frames can add at all").
"""

import argparse
from pathlib import Path
import sys

import cv2
import numpy as np

SR_SCALE = 4
PAD = 32


def psnr(image: np.ndarray, target: np.ndarray) -> float:
    """PSNR (dB, peak 255) of an image rounded and clipped to 8 bits."""
    error = np.clip(np.round(image), 0, 255) - np.asarray(target, np.float64)
    return float(10 * np.log10(255.0 ** 2 / np.mean(error ** 2)))


def fourier_shift(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Return ``image(x - dx, y - dy)`` by a phase ramp (periodic; pad before).

    Exact for odd sizes; for even ones the Nyquist bin's shifted phase is lost to the real
    part (nothing after a blur: a sigma-2 Gaussian leaves 3e-9 of it).
    """
    height, width = image.shape[:2]
    fy = np.fft.fftfreq(height)[:, None]
    fx = np.fft.fftfreq(width)[None, :]
    ramp = np.exp(-2j * np.pi * (fx * dx + fy * dy))
    if image.ndim == 3:
        ramp = ramp[..., None]
    return np.real(np.fft.ifft2(np.fft.fft2(image, axes=(0, 1)) * ramp, axes=(0, 1)))


def gaussian_otf(height: int, width: int, sigma: float) -> np.ndarray:
    """Return the (height, width) transfer function of a Gaussian blur of ``sigma`` px."""
    fy = np.fft.fftfreq(height)[:, None]
    fx = np.fft.fftfreq(width)[None, :]
    return np.exp(-2 * np.pi ** 2 * sigma ** 2 * (fx ** 2 + fy ** 2))


def wiener(observed: np.ndarray, otf: np.ndarray, lam: float) -> np.ndarray:
    """Return the Wiener deconvolution ``H* Y / (|H|^2 + lam)`` of an (H, W, C) image."""
    spectrum = np.fft.fft2(observed, axes=(0, 1)) * (otf / (otf ** 2 + lam))[..., None]
    return np.real(np.fft.ifft2(spectrum, axes=(0, 1)))


def deblur_bound(clean: np.ndarray, sigma: float, rng: np.random.Generator,
                 lams: tuple = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2)) -> dict:
    """Return PSNRs of the input, the 1-frame and the aligned 3-frame Wiener deconvolutions."""
    padded = np.pad(np.asarray(clean, np.float64), ((PAD, PAD), (PAD, PAD), (0, 0)),
                    mode='reflect')
    otf = gaussian_otf(padded.shape[0], padded.shape[1], sigma)
    shifts = [(0.0, 0.0)] + [tuple(rng.uniform(-0.5, 0.5, 2)) for _ in range(2)]
    frames = []
    for dx, dy in shifts:
        blurred = np.real(np.fft.ifft2(np.fft.fft2(fourier_shift(padded, dx, dy), axes=(0, 1))
                                       * otf[..., None], axes=(0, 1)))
        frames.append(np.clip(np.round(blurred), 0, 255))
    aligned = np.mean([fourier_shift(f, -dx, -dy) for f, (dx, dy) in zip(frames, shifts)], 0)
    inner = (slice(PAD, -PAD), slice(PAD, -PAD))
    out = {'input': psnr(frames[0][inner], clean)}
    for name, observed in (('1 frame', frames[0]), ('3 frames aligned', aligned)):
        out[name] = max(psnr(wiener(observed, otf, lam)[inner], clean) for lam in lams)
    return out


def _grid(height: int, width: int) -> np.ndarray:
    return np.dstack(np.meshgrid(np.arange(width, dtype=np.float32),
                                 np.arange(height, dtype=np.float32)))


def _warp(image: np.ndarray, flow: np.ndarray) -> np.ndarray:
    return cv2.remap(image, _grid(*image.shape[:2]) + flow, None, cv2.INTER_CUBIC,
                     borderMode=cv2.BORDER_REFLECT)


def back_projection(lr: list, flows_to_t: list, flows_from_t: list, down, up,
                    iterations: int = 10, step: float = 0.3,
                    start: 'np.ndarray | None' = None) -> np.ndarray:
    """Return frame t's (``lr[0]``) iterative back-projection from its LR frames.

    Args:
        lr: float32 LR frames, frame t first.
        flows_to_t: per other frame k, its HR flow towards frame t (``hr_k(y) ~ hr_t(y + f)``).
        flows_from_t: per other frame k, frame t's HR flow towards it.
        down, up: the degradation and the bicubic upsampling.
        start: The HR estimate to start from (default: the bicubic upsampling of frame t).

    Returns:
        The float32 HR estimate of frame t.
    """
    estimate = up(lr[0]) if start is None else np.asarray(start, np.float32)
    for _ in range(iterations):
        correction = up(lr[0] - down(estimate))
        for image, to_t, from_t in zip(lr[1:], flows_to_t, flows_from_t):
            residual = up(image - down(_warp(estimate, to_t)))
            correction += _warp(residual, from_t)
        estimate = estimate + step * correction / len(lr)
    return estimate


def sr_bound(hr: list, kernel: str, dis: 'cv2.DISOpticalFlow', net=None) -> dict:
    """Return PSNRs of bicubic, 1-frame and 3-frame back-projection (oracle / degraded flows).

    ``hr``: the clean float32 HR frames t, t-1, t+1 (crops to multiples of 4). ``net``: a
    callable from a uint8 LR frame to its float32 HR estimate; the back-projections then
    start from its output of frame t (5 iterations) and the degraded flow is that of its
    outputs.
    """
    height, width = hr[0].shape[:2]
    flag = {'cubic': cv2.INTER_CUBIC, 'area': cv2.INTER_AREA}[kernel]

    def down(x):
        return cv2.resize(x, (width // SR_SCALE, height // SR_SCALE), interpolation=flag)

    def up(x):
        return cv2.resize(x, (width, height), interpolation=cv2.INTER_CUBIC)

    def flow(a, b):
        gray = [cv2.cvtColor(np.clip(x, 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
                for x in (a, b)]
        return dis.calc(gray[0], gray[1], None)

    lr = [np.clip(np.round(down(x)), 0, 255) for x in hr]
    crop = (slice(8, -8), slice(8, -8))
    out = {'bicubic': psnr(up(lr[0])[crop], hr[0][crop])}
    options: dict = {}
    degraded = [up(x) for x in lr]
    if net is not None:
        degraded = [net(x.astype(np.uint8)) for x in lr]
        options = {'start': degraded[0], 'iterations': 5}
        out['network'] = psnr(degraded[0][crop], hr[0][crop])
    out['1 frame'] = psnr(back_projection(lr[:1], [], [], down, up, **options)[crop],
                          hr[0][crop])
    for name, source in (('3 frames, oracle flow', hr), ('3 frames, degraded flow', degraded)):
        to_t = [flow(source[k], source[0]) for k in (1, 2)]
        from_t = [flow(source[0], source[k]) for k in (1, 2)]
        out[name] = psnr(back_projection(lr, to_t, from_t, down, up, **options)[crop],
                         hr[0][crop])
    return out


def single_frame_sr():
    """Return the shipped single-frame SR network as a uint8 LR -> float32 HR callable."""
    from sparse_enhance.nets.inputs import NetworkInputs
    from sparse_enhance.nets.runtime import run_image
    from sparse_enhance.nets.weights import load_weights, weights_path
    net, _ = load_weights(weights_path('sr', 'single'))

    def run(lr: np.ndarray) -> np.ndarray:
        h, w = lr.shape[:2]
        empty = np.zeros((2, h, w), np.uint8)
        inputs = NetworkInputs(current=lr, warped=np.stack([lr, lr]),
                               unwarped=np.stack([lr, lr]), mask=empty.astype(bool),
                               confidence=empty, depth=np.zeros((h, w), np.float16))
        return run_image(net, inputs).astype(np.float32)
    return run


def _image(drive: Path, index: int) -> np.ndarray:
    path = drive / 'image_02' / 'data' / f'{index:010d}.png'
    image = cv2.imread(str(path))
    if image is None:
        raise SystemExit(f'cannot read {path}')
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def main(argv: 'list[str] | None' = None) -> int:
    """Run one bound over a drive's frames and print the means."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('task', choices=('deblur', 'sr'))
    parser.add_argument('drive', type=Path)
    parser.add_argument('--frames', default='10:19', help='frames t, A:B (default 10:19)')
    parser.add_argument('--sigma', type=float, default=2.0, help='deblur: blur sigma, px')
    parser.add_argument('--kernel', default='cubic', choices=('cubic', 'area'))
    parser.add_argument('--net', action='store_true',
                        help='sr: start from the single-frame network (see above)')
    args = parser.parse_args(argv)
    net = single_frame_sr() if args.net and args.task == 'sr' else None
    start, stop = (int(v) for v in args.frames.split(':'))
    rng = np.random.default_rng(0)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    rows: dict = {}
    for t in range(start, stop):
        if args.task == 'deblur':
            clean = _image(args.drive, t)
            result = deblur_bound(clean[:clean.shape[0] // 2 * 2, :clean.shape[1] // 2 * 2],
                                  args.sigma, rng)
        else:
            hr = [_image(args.drive, i)[:372, :1240].astype(np.float32) for i in (t, t - 1, t + 1)]
            result = sr_bound(hr, args.kernel, dis, net)
        for name, value in result.items():
            rows.setdefault(name, []).append(value)
        print(t, '  '.join(f'{k} {v:.2f}' for k, v in result.items()), flush=True)
    print('mean over', stop - start, 'frames:',
          '  '.join(f'{k} {np.mean(v):.2f}' for k, v in rows.items()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
