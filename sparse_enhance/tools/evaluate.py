"""``sparse-enhance eval DATA --task sr|deblur|denoise``: the paper's Tables 1-3 and 5 on a drive.

Every method runs on the same frames t of one KITTI-layout drive (real or synthetic), built by
the training-sample code (data/training.build_samples with the evaluation degradations: SR 4x
bicubic, blur sigma U[1.5, 2.5] per frame (``--blur fixed``: 2.0 for every frame), noise
sigma 20/255; degradation seed 0 per (seed, frame)), so inputs, targets and pixels are
identical for every row:

- the degraded input: for SR its bicubic 4x upscale in the networks' own form (PyTorch bicubic,
  a = -0.75, replicated border; what every SR net adds its residual to), plus a
  ``Bicubic (PIL)`` reference row (a = -0.5, as MATLAB imresize); else the degraded frame;
- single-frame, VEFusion (sparse depth of the Ours-M front-end setting), DIS-flow (OpenCV DIS
  flow between the degraded frames, warped with core.warp.backward_warp);
- Ours-S: the Ours-M weights run with a 1-sweep front-end, and, when
  ``<task>_ours_s.pt`` exists, a second row with its own weights and front-end setting;
- Ours-M; with ``--sensitivity`` also Ours-M with block size 1/3/5/7 (5 sweeps) and sweeps
  1/3/5/7 (its block size), the same weights (Table 5).

Metrics, on 8-bit RGB outputs (network output x 255, rounded): PSNR with peak 255 and SSIM as
skimage.metrics.structural_similarity(channel_axis=2, data_range=255, gaussian_weights=True,
sigma=1.5, use_sample_covariance=False) (Wang et al. 2004), both on the target image cropped by
``--crop`` px on every side (default 8 for SR, 0 otherwise), averaged over frames. Time per
frame is the whole pipeline of the method (depth front-end ``process`` or DIS flows + warps, plus
the network forward), median over frames in this run; 'rel' is that time over Ours-M's. The
front-end runs once per (sweeps, block size) setting and frame, shared by every method that
uses it. A missing weights file gives a row marked 'untrained (no weights)' that runs the
zero-initialised network (it returns its baseline) and a warning line.
"""

import argparse
from dataclasses import dataclass, field
import json
import logging
import math
from pathlib import Path
import sys
import time
from typing import Any, Optional, Sequence

import numpy as np

from sparse_enhance import metrics
from sparse_enhance.config import MODE_OFFSETS, TASKS

HELP = 'Evaluate the enhancement methods on a drive: PSNR, SSIM, time (Tables 1-3 and 5)'

_LOG = logging.getLogger(__name__)

#: Rows of the main table: (method key, weights variant, label).
_MAIN_ROWS = (('single', 'single', 'Single-frame'), ('vefusion', 'vefusion', 'VEFusion'),
              ('dis', 'dis', 'DIS-flow'),
              ('ours_s', 'ours_m', 'Ours-S (Ours-M weights, 1 sweep)'),
              ('ours_s_own', 'ours_s', 'Ours-S (own weights)'), ('ours_m', 'ours_m', 'Ours-M'),
              ('ours_m_alone', 'ours_m', 'Ours-M, temporal slots empty'))
#: Table 5 values.
SENSITIVITY_VALUES = (1, 3, 5, 7)


@dataclass
class Row:
    """One method's results over the evaluated frames.

    Attributes:
        method: Key ('input', 'input_pil', 'single', 'vefusion', 'dis', 'ours_s', 'ours_s_own',
            'ours_m', 'ours_m_alone' (the Ours-M network with frame t in every temporal slot,
            mask and confidence 0: what the node feeds for missing frames, so Ours-M minus it
            is what the temporal frames add), 'ours_m_b<b>', 'ours_m_s<s>').
        label: Table label.
        weights: Weights file used ('' when the row needs none).
        trained: False for a network evaluated untrained (no weights file).
        num_sweeps: Sweeps of the depth front-end (0: none used).
        block_size: Block size of the depth front-end (0: none used).
        psnr: Per-frame PSNR in dB.
        ssim: Per-frame SSIM.
        time_s: Per-frame pipeline seconds.
        sensitivity: True for the Table 5 rows.
    """

    method: str
    label: str
    weights: str = ''
    trained: bool = True
    num_sweeps: int = 0
    block_size: int = 0
    psnr: list[float] = field(default_factory=list)
    ssim: list[float] = field(default_factory=list)
    time_s: list[float] = field(default_factory=list)
    sensitivity: bool = False

    @property
    def mean_psnr(self) -> float:
        """Mean PSNR over frames, dB."""
        return float(np.mean(self.psnr)) if self.psnr else math.nan

    @property
    def mean_ssim(self) -> float:
        """Mean SSIM over frames."""
        return float(np.mean(self.ssim)) if self.ssim else math.nan

    @property
    def median_time_s(self) -> float:
        """Median pipeline time per frame, s."""
        return float(np.median(self.time_s)) if self.time_s else math.nan


@dataclass
class EvalResult:
    """The outcome of :func:`evaluate`.

    Attributes:
        drive: The drive folder.
        task: 'sr', 'deblur' or 'denoise'.
        frames: Frames t every row was evaluated on.
        skipped: Frames t asked for but skipped (no ego-motion or no temporal frames).
        crop: Border crop in target pixels.
        rows: Main rows, then the Table 5 rows.
        warnings: Warning lines (missing weights, skipped frames).
        figure: Method label -> (h, w, 3) uint8 crop of one frame, plus 'Ground truth'.
        figure_frame: The frame of ``figure`` (-1: none).
        blur: The deblurring protocol ('per-frame' or 'fixed'; see data/degrade.py).
    """

    drive: str
    task: str
    frames: list[int]
    skipped: list[int]
    crop: int
    rows: list[Row]
    warnings: list[str]
    figure: dict[str, np.ndarray] = field(default_factory=dict)
    figure_frame: int = -1
    blur: str = 'per-frame'

    def row(self, method: str) -> Row:
        """Return the row of a method key (KeyError if absent)."""
        for r in self.rows:
            if r.method == method:
                return r
        raise KeyError(method)


def parse_frames(text: str) -> tuple[int, int]:
    """Parse ``A:B`` (frames t with A <= t < B) into (A, B).

    Raises:
        ConfigError: Not two integers A < B with A >= 0.
    """
    from sparse_enhance.errors import ConfigError
    parts = text.split(':')
    try:
        start, stop = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f'--frames must be A:B (integers), got {text!r}') from None
    if start < 0 or stop <= start:
        raise ConfigError(f'--frames A:B needs 0 <= A < B, got {text!r}')
    return start, stop


def trained_frames(config: dict[str, Any], drive_dir: Path) -> Optional[list[int]]:
    """Return the [start, stop) a training config took from a drive ([] : all; None: none).

    A config drive is this drive when its resolved path is the drive's; where no config
    drive matches by path (weights trained on another machine), by folder name (KITTI drive
    names are unique within one copy of the data set).

    Args:
        config: A weights file's training config (``TrainConfig`` fields).
        drive_dir: The evaluated drive.
    """
    drives = [Path(d) for d in config.get('drives') or []]
    ranges = config.get('drive_frame_ranges') or [config.get('drive_frames') or []] * len(drives)
    here = Path(drive_dir).resolve()
    matches = [i for i, d in enumerate(drives) if d.resolve() == here]
    if not matches:
        matches = [i for i, d in enumerate(drives) if d.name == here.name]
    if not matches:
        return None
    spans = [list(ranges[i]) for i in matches]
    if any(len(span) != 2 for span in spans):
        return []
    return [min(s[0] for s in spans), max(s[1] for s in spans)]


def _crop(image: np.ndarray, border: int) -> np.ndarray:
    return image[border:image.shape[0] - border, border:image.shape[1] - border]


def _to_u8(tensor: Any) -> np.ndarray:
    """(1, 3, H, W) float in [0, 1] -> (H, W, 3) uint8, rounded."""
    import torch
    array = tensor[0].clamp(0, 1).mul(255).round().to(dtype=torch.uint8)
    return np.ascontiguousarray(array.permute(1, 2, 0).cpu().numpy())


def _figure_box(shape: tuple[int, int], task: str) -> tuple[int, int, int, int]:
    # The lower middle of the frame: road, vehicles and the LiDAR-covered structure.
    height, width = shape
    ch, cw = min(height, 160), min(width, 320)
    y0 = max(0, min(height - ch, int(height * 0.55) - ch // 2))
    x0 = (width - cw) // 2
    return y0, y0 + ch, x0, x0 + cw


def evaluate(drive_dir: 'Path | str', task: str, *, frames: Optional[tuple[int, int]] = None,
             sensitivity: bool = False, weights_dir: 'Path | str | None' = None,
             crop: Optional[int] = None, seed: int = 0, figure: bool = False,
             progress: bool = False, blur: str = 'per-frame', degradation: str = 'fixed',
             methods: Optional[Sequence[str]] = None,
             fill_search: Optional[bool] = None) -> EvalResult:
    """Evaluate every method of one task on one drive.

    Args:
        drive_dir: A KITTI-layout drive folder (real or synthetic).
        task: 'sr', 'deblur' or 'denoise'.
        frames: (A, B): evaluate frames A <= t < B (clipped to frames with both temporal
            frames); default: every usable frame after the frames of this drive that any loaded
            weights file was trained on (its metadata's config drives / drive_frames).
        sensitivity: Add the Table 5 rows.
        weights_dir: Folder of ``<task>_<variant>.pt`` (default: the shipped weights).
        crop: Border crop in target pixels (default 8 for SR, 0 otherwise).
        seed: Degradation seed (noise of denoising, per-frame blur of deblurring).
        blur: Deblurring protocol: 'per-frame' (each frame its own sigma) or 'fixed'.
        degradation: 'fixed' (the fixed evaluation protocol) or the name of one entry of
            ``degrade.degradation_grid`` (every frame that degradation).
        methods: Method keys of the main rows to run (default: all); the input rows always
            run.
        figure: Keep a labelled crop of each method's output on the middle frame.
        progress: Show a tqdm bar on stderr.
        fill_search: The depth-flow rows' fill with (True) or without (False) the node's
            epipolar search (core/epipolar.py); None: as Ours-M's weights were trained.

    Returns:
        The :class:`EvalResult`.

    Raises:
        ConfigError: Bad task, frames or crop.
        DataError: The drive cannot be read or gives no usable frame.
        WeightsError: A weights file exists but is corrupt or does not fit.
    """
    from sparse_enhance.data.kitti import KittiDrive
    from sparse_enhance.data.training import fill_settings, refine_setting
    from sparse_enhance.errors import ConfigError, DataError

    if task not in TASKS:
        raise ConfigError(f'--task must be one of {list(TASKS)}, got {task!r}')
    border = (8 if task == 'sr' else 0) if crop is None else int(crop)
    if border < 0:
        raise ConfigError(f'--crop must be >= 0, got {border}')
    drive_dir = Path(drive_dir)
    if not drive_dir.is_dir():
        raise DataError(drive_dir, 'no such drive folder')
    drive = KittiDrive(drive_dir)
    warnings: list[str] = []
    nets = _load_nets(task, weights_dir, warnings)
    plan = _plan_rows(task, nets, methods, sensitivity)
    wanted = _eval_frames(frames, nets, drive)
    # The depth-flow fill and ego-motion refinement Ours-M was trained with (none for older
    # weights); they change only the warp inputs, which single-frame, VEFusion and DIS-flow
    # do not read from the samples.
    ours_config = {'variant': 'ours_m', **(nets['ours_m'][1].get('config') or {})}
    # The blocks spread what the weights' config names, else what the node's front-end
    # spreads for the task (its default; older weights' samples had the paper's copied flow).
    flow_options = {**fill_settings(ours_config), 'refine': refine_setting(ours_config),
                    'block_spread': ours_config.get('block_spread') or ''}
    if fill_search is not None and flow_options['fill'] != 'none':
        flow_options['fill_search'] = fill_search     # the node's way (its default: on)
    scorer = _Scorer(task, border, nets, plan, wanted[len(wanted) // 2] if figure else -1)
    specs = {used: dict(num_sweeps=used[0], block_size=used[1], mode=used[2], seed=seed,
                        blur=blur, degradation=degradation, **flow_options)
             for used in plan.settings()}
    _run_settings(drive, task, wanted, specs, scorer, progress)
    common, skipped = _common_frames(drive, wanted, plan.rows, scorer.per_frame)
    if skipped:
        warnings.append(f'frames {skipped} skipped (no ego-motion for every setting)')
    fig, fig_frame = scorer.fig, scorer.fig_frame
    if fig_frame not in common:
        fig, fig_frame = {}, -1
    return EvalResult(str(drive.drive_dir), task, common, skipped, border, plan.rows, warnings,
                      fig, fig_frame, blur)


#: A loaded network: (module, weights metadata, weights path, trained).
_Net = tuple[Any, dict[str, Any], str, bool]
#: A front-end setting: (num_sweeps, block_size, mode); the mode (config.MODE_OFFSETS) is the
#: one the weights were trained in.
_Setting = tuple[int, int, str]


def _load_nets(task: str, weights_dir: 'Path | str | None',
               warnings: list[str]) -> dict[str, _Net]:
    """Load one network per weights variant (missing file: the zero-initialised net)."""
    from sparse_enhance.nets import build_net, load_weights, weights_path

    nets: dict[str, _Net] = {}
    for variant in ('single', 'vefusion', 'dis', 'ours_m', 'ours_s'):
        path = weights_path(task, variant, weights_dir)
        if path.is_file():
            net, meta = load_weights(path, task, variant)
            nets[variant] = (net, meta, str(path), True)
        elif variant != 'ours_s':
            net = build_net(task, variant).eval()
            nets[variant] = (net, {}, str(path), False)
            warnings.append(f'{path}: no weights file; {variant} is evaluated untrained '
                            '(zero-initialised: its bicubic / identity baseline)')
        else:
            warnings.append(f'{path}: no separate Ours-S weights; Ours-S is the Ours-M '
                            'weights with a 1-sweep front-end')
    return nets


def _net_setting(nets: dict[str, _Net], task: str, variant: str,
                 default_sweeps: int) -> _Setting:
    """Return the front-end setting a variant's weights were trained with (or the defaults)."""
    from sparse_enhance.nets import DEFAULT_BLOCK_SIZE

    meta = nets[variant][1]
    return (int(meta.get('num_sweeps') or default_sweeps),
            int(meta.get('block_size') or DEFAULT_BLOCK_SIZE[task]), _net_mode(nets, variant))


def _net_mode(nets: dict[str, _Net], variant: str) -> str:
    """Return the mode a variant's weights were trained in ('centered' for older files)."""
    return str(nets[variant][1].get('mode') or 'centered') if variant in nets else 'centered'


def _eval_frames(frames: Optional[tuple[int, int]], nets: dict[str, _Net],
                 drive: Any) -> list[int]:
    """Return the frames t to evaluate (default: after any loaded weights' training frames).

    Raises:
        ConfigError: No frame t with both temporal frames is left.
    """
    from sparse_enhance.errors import ConfigError

    # KITTI drive folder names are unique; config paths are relative to their YAML file.
    if frames is None:
        start = 0
        for _, meta, _, _ in nets.values():
            span = trained_frames(meta.get('config') or {}, drive.drive_dir)
            if span is not None:
                # Without a frame range the whole drive was trained on: nothing is held out.
                start = max(start, int(span[1]) if len(span) == 2 else drive.num_frames)
        frames = (start, drive.num_frames)
    # Frames whose temporal frames exist in the widest mode of the loaded weights.
    reach = max(max(abs(o) for o in MODE_OFFSETS[_net_mode(nets, v)]) for v in nets)
    wanted = [t for t in range(frames[0], min(frames[1], drive.num_frames - reach))
              if t >= reach]
    if not wanted:
        raise ConfigError(f'--frames {frames[0]}:{frames[1]} leaves no frame t with every '
                          f'temporal frame in a drive of {drive.num_frames} frames')
    return wanted


@dataclass
class _Plan:
    """The rows of one evaluation and the network and front-end setting of each method.

    Attributes:
        rows: Input rows, main rows, then the Table 5 rows.
        methods: Method key -> (weights variant, front-end setting), main rows first.
        main_setting: Ours-M's setting (the input rows are scored on its samples).
    """

    rows: list[Row]
    methods: dict[str, tuple[str, _Setting]]
    main_setting: _Setting

    def settings(self) -> list[_Setting]:
        """Return every setting a method needs, Ours-M's first."""
        used = {s for _, s in self.methods.values()} | {self.main_setting}
        return sorted(used, key=lambda s: (s != self.main_setting, s))


def _plan_rows(task: str, nets: dict[str, _Net], methods: Optional[Sequence[str]],
               sensitivity: bool) -> _Plan:
    """Plan the rows: which network and front-end setting each method runs."""
    from sparse_enhance.nets import DEFAULT_NUM_SWEEPS

    sweeps_m, block_m, mode_m = _net_setting(nets, task, 'ours_m', DEFAULT_NUM_SWEEPS['ours_m'])
    main_setting = (sweeps_m, block_m, mode_m)
    # Each temporal method on the samples of the mode its weights were trained in
    # (single-frame reads frame t alone: Ours-M's samples).
    used_by: dict[str, Optional[_Setting]] = {'dis': (sweeps_m, block_m, _net_mode(nets, 'dis'))}
    used_by.update({
        'ours_s': (1, block_m, mode_m),
        'ours_s_own': (_net_setting(nets, task, 'ours_s', 1) if 'ours_s' in nets else None),
        'vefusion': (_net_setting(nets, task, 'vefusion', DEFAULT_NUM_SWEEPS['vefusion'])[0],
                     block_m, _net_mode(nets, 'vefusion')),
        'ours_m': main_setting, 'ours_m_alone': main_setting})
    rows: list[Row] = [Row('input', 'Bicubic' if task == 'sr' else 'Degraded input')]
    if task == 'sr':
        rows.append(Row('input_pil', 'Bicubic (PIL)'))
    plan: dict[str, tuple[str, _Setting]] = {}
    for method, variant, label in _MAIN_ROWS:
        if variant not in nets or (methods is not None and method not in methods):
            continue
        _, _, path, trained = nets[variant]
        used = used_by.get(method)
        plan[method] = (variant, used if used is not None else main_setting)
        front = used[:2] if used is not None and method != 'dis' else (0, 0)
        rows.append(Row(method, label + ('' if trained else ' [untrained (no weights)]'),
                        path, trained, *front))
    if sensitivity:
        _, _, path, trained = nets['ours_m']
        tag = '' if trained else ' [untrained (no weights)]'
        for b in SENSITIVITY_VALUES:
            plan[f'ours_m_b{b}'] = ('ours_m', (sweeps_m, b, mode_m))
            rows.append(Row(f'ours_m_b{b}', f'Ours-M b={b}, {sweeps_m} sweeps{tag}', path,
                            trained, sweeps_m, b, sensitivity=True))
        for s in SENSITIVITY_VALUES:
            plan[f'ours_m_s{s}'] = ('ours_m', (s, block_m, mode_m))
            rows.append(Row(f'ours_m_s{s}', f'Ours-M {s} sweeps, b={block_m}{tag}', path,
                            trained, s, block_m, sensitivity=True))
    return _Plan(rows, plan, main_setting)


class _Scorer:
    """Scores every method of a plan on the samples of each front-end setting, frame by frame.

    Attributes:
        per_frame: Method key -> frame t -> (PSNR dB, SSIM, pipeline seconds).
        fig: Method label -> (h, w, 3) uint8 crop of frame ``fig_frame``, plus 'Ground truth'.
        fig_frame: The frame of the figure crops (-1: none).
    """

    def __init__(self, task: str, border: int, nets: dict[str, _Net], plan: _Plan,
                 fig_frame: int) -> None:
        import torch

        from sparse_enhance.nets.blocks import BicubicPhases

        self.task, self.border, self.nets, self.plan = task, border, nets, plan
        self.by_method = {r.method: r for r in plan.rows}
        self.phases = BicubicPhases(4) if task == 'sr' else None
        self.shuffle = torch.nn.PixelShuffle(4) if task == 'sr' else None
        self.per_frame: dict[str, dict[int, tuple[float, float, float]]] = {
            r.method: {} for r in plan.rows}
        self.memo: dict[tuple[str, _Setting, int], tuple[float, float, float]] = {}
        self.fig_frame = fig_frame
        self.fig: dict[str, np.ndarray] = {}
        self.box: Optional[tuple[int, int, int, int]] = None
        self.warm: set = set()

    def process(self, used: _Setting, sample: dict[str, np.ndarray], front_s: float) -> None:
        """Score every method of one front-end setting on one frame's sample."""
        from sparse_enhance.nets.inputs import input_tensors

        t = int(sample['frame'])
        target = sample['target']
        if self.box is None:
            self.box = _figure_box(target.shape[:2], self.task)
        box = self.box
        if t == self.fig_frame and 'Ground truth' not in self.fig:
            self.fig['Ground truth'] = target[box[0]:box[1], box[2]:box[3]].copy()
        inputs = input_tensors(sample, 'cpu')
        if used == self.plan.main_setting:
            self._score_inputs(t, sample, inputs)
        for method in [m for m, (_, s) in self.plan.methods.items() if s == used]:
            variant = self.plan.methods[method][0]
            if method == 'dis':
                self.per_frame[method][t] = self._run_dis(variant, t, sample)
                continue
            if method == 'ours_m_alone':
                from sparse_enhance.data.training import empty_slots
                alone = empty_slots(sample, range(len(sample['mask'])))
                output, net_s = self._run_net(variant, input_tensors(alone, 'cpu'))
                self.per_frame[method][t] = self._score(method, t, output, target, net_s)
                continue
            # Main rows come first in the plan, so a main row never reuses a Table 5
            # row's result (which keeps no figure crop).
            key = (variant, used, t)
            if key in self.memo:
                self.per_frame[method][t] = self.memo[key]
                continue
            output, net_s = self._run_net(variant, inputs)
            extra = 0.0 if method == 'single' else front_s
            self.memo[key] = self.per_frame[method][t] = self._score(
                method, t, output, target, net_s + extra)

    def _score_inputs(self, t: int, sample: dict[str, np.ndarray],
                      inputs: dict[str, Any]) -> None:
        """Score the input rows (for SR: the nets' bicubic and PIL's)."""
        from sparse_enhance.data import degrade as deg

        target = sample['target']
        if self.task != 'sr':
            self.per_frame['input'][t] = self._score('input', t, sample['current'], target,
                                                     0.0)
            return
        start = time.perf_counter()
        base = _to_u8(self.shuffle(self.phases(inputs['current'])))
        base_s = time.perf_counter() - start
        self.per_frame['input'][t] = self._score('input', t, base, target, base_s)
        start = time.perf_counter()
        pil = deg.upscale_bicubic(sample['current'])
        self.per_frame['input_pil'][t] = self._score('input_pil', t, pil, target,
                                                     time.perf_counter() - start)

    def _run_dis(self, variant: str, t: int,
                 sample: dict[str, np.ndarray]) -> tuple[float, float, float]:
        """Run DIS-flow: DIS flows + backward warps replace the sample's depth warps."""
        from sparse_enhance.data.training import dis_warp
        from sparse_enhance.nets.inputs import input_tensors, quantize_confidence

        start = time.perf_counter()
        dis_inputs = dict(sample)
        warped = np.zeros_like(sample['warped'])
        mask = np.zeros_like(sample['mask'])
        for k, image_k in enumerate(sample['unwarped']):
            _, warped[k], mask[k] = dis_warp(sample['current'], image_k)
        flow_s = time.perf_counter() - start
        dis_inputs.update(warped=warped, mask=mask, confidence=quantize_confidence(mask))
        output, net_s = self._run_net(variant, input_tensors(dis_inputs, 'cpu'))
        return self._score('dis', t, output, sample['target'], flow_s + net_s)

    def _run_net(self, variant: str, inputs: dict[str, Any]) -> tuple[np.ndarray, float]:
        """Run one network: (output (H, W, 3) uint8, forward seconds of a warm call)."""
        import torch

        net = self.nets[variant][0]
        with torch.inference_mode():
            if variant not in self.warm:  # The first call allocates and picks kernels: untimed.
                net(**inputs)
                self.warm.add(variant)
            start = time.perf_counter()
            out = net(**inputs)
            seconds = time.perf_counter() - start
        return _to_u8(out), seconds

    def _score(self, method: str, t: int, output: np.ndarray, target: np.ndarray,
               seconds: float) -> tuple[float, float, float]:
        """Return (PSNR, SSIM, seconds) of one output; keep its figure crop on the figure frame."""
        row = self.by_method[method]
        if t == self.fig_frame and not row.sensitivity:
            box = self.box
            self.fig[row.label] = output[box[0]:box[1], box[2]:box[3]].copy()
        out_c, tgt_c = _crop(output, self.border), _crop(target, self.border)
        return metrics.psnr(out_c, tgt_c), metrics.ssim(out_c, tgt_c), seconds


def _run_settings(drive: Any, task: str, wanted: list[int], specs: dict[_Setting, dict],
                  scorer: _Scorer, progress: bool) -> None:
    """Build each setting's samples and score them.

    The settings' front-ends advance round-robin, frame by frame, so that every method's time
    is measured under the same load of this (shared) machine.
    """
    import torch

    from sparse_enhance.data.training import build_samples, SampleSpec

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(specs) * len(wanted), desc=f'eval {task}', unit='frame',
                   file=sys.stderr)
    streams = []
    for used, options in specs.items():
        spec = SampleSpec(task, flow='depth', evaluation=True, **options)
        timings: list[float] = []
        streams.append((used, build_samples(drive, spec, wanted, timings=timings), timings))
    with torch.inference_mode():
        while streams:
            for stream in list(streams):
                used, samples, timings = stream
                sample = next(samples, None)
                if sample is None:
                    streams.remove(stream)
                    continue
                scorer.process(used, sample, timings[-1])
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()


def _common_frames(drive: Any, wanted: list[int], rows: list[Row],
                   per_frame: dict[str, dict[int, tuple[float, float, float]]]
                   ) -> tuple[list[int], list[int]]:
    """Fill the rows with the frames every setting could process: (common, skipped).

    Raises:
        DataError: No frame could be evaluated.
    """
    from sparse_enhance.errors import DataError

    common = sorted(set.intersection(*(set(v) for v in per_frame.values())))
    if not common:
        raise DataError(drive.drive_dir, f'no frame of {wanted[0]}..{wanted[-1]} could be '
                        'evaluated (no ego-motion or LiDAR data)')
    for r in rows:
        r.psnr = [per_frame[r.method][t][0] for t in common]
        r.ssim = [per_frame[r.method][t][1] for t in common]
        r.time_s = [per_frame[r.method][t][2] for t in common]
    return common, [t for t in wanted if t not in common]


@dataclass
class GridResult:
    """The outcome of :func:`evaluate_grid`: one :class:`EvalResult` per (degradation, drive).

    Attributes:
        task: 'sr', 'deblur' or 'denoise'.
        degradations: The grid's degradation names, in order.
        results: ``results[name]``: one EvalResult per drive, in the drives' order.
    """

    task: str
    degradations: list[str]
    results: dict[str, list[EvalResult]]

    def mean_psnr(self, name: str, method: str) -> float:
        """Frame-weighted mean PSNR (dB) of a method over every drive under one degradation."""
        values = [p for r in self.results[name] for p in r.row(method).psnr]
        return float(np.mean(values)) if values else math.nan


#: Methods of the degradation grid: the input rows, single-frame, Ours-M and the Ours-M network
#: without its temporal frames.
GRID_METHODS = ('single', 'ours_m', 'ours_m_alone')


def evaluate_grid(drive_dirs: Sequence['Path | str'], task: str, *,
                  frames: 'Optional[Sequence[Optional[tuple[int, int]]]]' = None,
                  weights_dir: 'Path | str | None' = None, crop: Optional[int] = None,
                  seed: int = 0, progress: bool = False,
                  fill_search: Optional[bool] = None) -> GridResult:
    """Evaluate the input, single-frame and Ours-M under each degradation of the task's grid.

    Each entry of ``degrade.degradation_grid(task)`` (SR: each downscaling kernel, no shift)
    degrades every frame of every drive; the frames are :func:`evaluate`'s (default: after
    the frames the weights trained on from each drive).

    Args:
        drive_dirs: KITTI-layout drive folders.
        task: 'sr', 'deblur' or 'denoise'.
        frames: One (A, B) or None per drive (None: :func:`evaluate`'s default), or None.
        weights_dir: Folder of the weights (default: the shipped ones).
        crop: Border crop in target pixels (default 8 for SR, 0 otherwise).
        seed: Degradation seed (the noise).
        progress: Show tqdm bars on stderr.
        fill_search: See :func:`evaluate`.

    Returns:
        The :class:`GridResult`.
    """
    from sparse_enhance.data import degrade as deg
    from sparse_enhance.errors import ConfigError
    names = [d.name for d in deg.degradation_grid(task)]
    frames = list(frames) if frames is not None else [None] * len(drive_dirs)
    if len(frames) != len(drive_dirs):
        raise ConfigError(f'give one frame range per drive: {len(frames)} for '
                          f'{len(drive_dirs)} drives')
    results = {name: [evaluate(d, task, frames=f, weights_dir=weights_dir, crop=crop,
                               seed=seed, progress=progress, degradation=name,
                               methods=GRID_METHODS, fill_search=fill_search)
                      for d, f in zip(drive_dirs, frames)]
               for name in names}
    return GridResult(task, names, results)


def format_grid(grid: GridResult) -> str:
    """Return the printed degradation-grid table (PSNR dB, frame-weighted over the drives)."""
    first = grid.results[grid.degradations[0]]
    drives = ', '.join(f'{Path(r.drive).parent.parent.name}/{Path(r.drive).name} '
                       f't {r.frames[0]}..{r.frames[-1]}' for r in first)
    methods = [r.method for r in first[0].rows]
    labels = {'input': 'Bicubic' if grid.task == 'sr' else 'Input',
              'input_pil': 'Bic.PIL', 'single': 'Single', 'ours_m': 'Ours-M',
              'ours_m_alone': 'M alone'}
    lines = [f'{grid.task} degradation grid, PSNR dB: {drives}']
    header = f'{"degradation":<16}' + ''.join(f'{labels.get(m, m):>9}' for m in methods)
    header += f'{"M-input":>9}{"M-single":>9}'
    alone = 'ours_m_alone' in methods
    if alone:   # what the temporal frames add to the Ours-M network
        header += f'{"M-alone":>9}'
    lines += [header, '-' * len(header)]
    for name in grid.degradations:
        values = {m: grid.mean_psnr(name, m) for m in methods}
        line = f'{name:<16}' + ''.join(f'{values[m]:9.2f}' for m in methods)
        line += f'{values["ours_m"] - values["input"]:+9.2f}' if 'ours_m' in values else ''
        if 'ours_m' in values and 'single' in values:
            line += f'{values["ours_m"] - values["single"]:+9.2f}'
        if alone and 'ours_m' in values:
            line += f'{values["ours_m"] - values["ours_m_alone"]:+9.2f}'
        lines.append(line)
    return '\n'.join(lines)


def grid_to_json(grid: GridResult) -> dict[str, Any]:
    """Return a degradation grid as a JSON-ready dict (per degradation: means and drives)."""
    out = {'task': grid.task, 'degradations': []}
    for name in grid.degradations:
        methods = [r.method for r in grid.results[name][0].rows]
        out['degradations'].append({
            'name': name,
            'psnr_db': {m: grid.mean_psnr(name, m) for m in methods},
            'drives': [to_json(r) for r in grid.results[name]],
        })
    return out


def format_table(result: EvalResult) -> str:
    """Return the printed table of a result (main rows, then Table 5 rows)."""
    ours_m = result.row('ours_m').median_time_s
    lines = [f'{result.task}: {Path(result.drive).name}, frames {result.frames[0]}..'
             f'{result.frames[-1]} ({len(result.frames)}), crop {result.crop} px'
             + (f', blur {result.blur}' if result.task == 'deblur' else '')]
    header = f'{"method":<58} {"PSNR dB":>8} {"SSIM":>7} {"ms/frame":>9} {"rel":>6}'
    lines += [header, '-' * len(header)]
    for i, r in enumerate(result.rows):
        if r.sensitivity and not result.rows[i - 1].sensitivity:
            lines += ['', 'Table 5 (sensitivity, Ours-M weights):', header, '-' * len(header)]
        ms = r.median_time_s * 1e3
        time_text = f'{ms:9.1f}' if ms > 0 else f'{"-":>9}'
        rel = f'{r.median_time_s / ours_m:6.2f}' if ms > 0 and ours_m > 0 else f'{"-":>6}'
        lines.append(f'{r.label:<58} {r.mean_psnr:8.2f} {r.mean_ssim:7.4f} {time_text} {rel}')
    return '\n'.join(lines)


def to_json(result: EvalResult) -> dict[str, Any]:
    """Return every figure of a result as a JSON-ready dict."""
    ours_m = result.row('ours_m').median_time_s

    def finite(x: float) -> Optional[float]:
        return float(x) if math.isfinite(x) else None

    return {
        'drive': result.drive, 'task': result.task, 'frames': result.frames,
        'skipped_frames': result.skipped, 'crop_px': result.crop, 'blur': result.blur,
        'metrics': {'psnr': 'dB, 8-bit RGB, peak 255, mean over frames',
                    'ssim': {'function': 'skimage.metrics.structural_similarity',
                             **metrics.SSIM_SETTINGS},
                    'time': 'median seconds per frame: front-end or DIS + network'},
        'warnings': result.warnings,
        'rows': [{
            'method': r.method, 'label': r.label, 'weights': r.weights, 'trained': r.trained,
            'num_sweeps': r.num_sweeps, 'block_size': r.block_size,
            'sensitivity': r.sensitivity, 'psnr_db': finite(r.mean_psnr),
            'ssim': finite(r.mean_ssim), 'time_ms': finite(r.median_time_s * 1e3),
            'time_rel_ours_m': finite(r.median_time_s / ours_m) if ours_m > 0 else None,
            'per_frame': [{'frame': t, 'psnr_db': finite(p), 'ssim': s, 'time_ms': dt * 1e3}
                          for t, p, s, dt in zip(result.frames, r.psnr, r.ssim, r.time_s)],
        } for r in result.rows],
    }


def figure_grid(result: EvalResult, columns: int = 4) -> np.ndarray:
    """Lay the figure crops out as a labelled grid (ground truth first), like the paper's Fig. 4.

    Args:
        result: A result evaluated with ``figure=True``.
        columns: Tiles per grid row.

    Returns:
        (H, W, 3) uint8 RGB image.

    Raises:
        DataError: The result holds no figure.
    """
    import cv2

    from sparse_enhance.errors import DataError
    if not result.figure:
        raise DataError(Path(result.drive), 'no figure frame was evaluated')
    names = ['Ground truth'] + [r.label for r in result.rows if r.label in result.figure]
    tile_h, tile_w = result.figure['Ground truth'].shape[:2]
    label_h = 22
    rows = -(-len(names) // columns)
    grid = np.full((rows * (tile_h + label_h), columns * tile_w, 3), 255, np.uint8)
    for i, name in enumerate(names):
        y, x = (i // columns) * (tile_h + label_h), (i % columns) * tile_w
        grid[y + label_h:y + label_h + tile_h, x:x + tile_w] = result.figure[name]
        text = name.replace(' [untrained (no weights)]', ' [untrained]').replace(
            'Ours-M weights', 'M weights')
        row = next((r for r in result.rows if r.label == name), None)
        if row is not None:
            psnr_frame = row.psnr[result.frames.index(result.figure_frame)]
            text += f' {psnr_frame:.2f}dB'
        cv2.putText(grid, text[:tile_w // 6], (x + 3, y + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return grid


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``eval`` options."""
    parser.add_argument('data', metavar='DATA', nargs='+',
                        help='KITTI-layout drive folder (several with --degradation-grid)')
    parser.add_argument('--task', required=True, choices=TASKS)
    parser.add_argument('--json', metavar='F', help='write every figure to this JSON file')
    parser.add_argument('--figure', metavar='F',
                        help='write a PNG grid of one frame crop per method and ground truth')
    parser.add_argument('--sensitivity', action='store_true',
                        help='add Table 5: Ours-M with block size and sweeps 1/3/5/7')
    parser.add_argument('--frames', metavar='A:B', action='append',
                        help='evaluate frames A <= t < B (default: after the frames the '
                        'weights trained on from this drive; once, or once per DATA drive)')
    parser.add_argument('--weights-dir', metavar='D',
                        help='folder of <task>_<variant>.pt (default: the shipped weights)')
    parser.add_argument('--crop', type=int, metavar='PX',
                        help='border crop of the metrics in target pixels (default 8 for sr, '
                        '0 otherwise)')
    parser.add_argument('--seed', type=int, default=0, help='degradation seed (default 0)')
    parser.add_argument('--blur', choices=('per-frame', 'fixed'), default='per-frame',
                        help='deblur: each frame its own blur sigma U[1.5, 2.5] (default) or '
                             'one 2.0 px blur for every frame (see data/degrade.py)')
    parser.add_argument('--degradation-grid', action='store_true',
                        help='evaluate input, single-frame and Ours-M under each degradation '
                        "of the task's grid (SR: each downscaling kernel; data/degrade.py) "
                        'over every DATA drive')
    parser.add_argument('--fill-search', choices=('on', 'off'), default=None,
                        help="Ours-M's fill with or without the node's epipolar search "
                             '(core/epipolar.py; default: as the weights were trained)')
    parser.add_argument('--no-progress', action='store_true', help='hide the progress bar')


def _write_json(path: str, data: dict) -> None:
    """Write the JSON report (parent folders made) and say so."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(data, indent=1))
    print(f'wrote {path}')


def run(args: argparse.Namespace) -> int:
    """Run the evaluation, print the table, write the JSON and figure files."""
    from PIL import Image

    from sparse_enhance.errors import ConfigError
    ranges = [parse_frames(text) for text in args.frames or []]
    if len(ranges) > 1 and len(ranges) != len(args.data):
        raise ConfigError(f'--frames: give it once, or once per DATA drive ({len(args.data)})')
    frames = ranges[0] if ranges else None
    search = None if args.fill_search is None else args.fill_search == 'on'
    start = time.perf_counter()
    if args.degradation_grid:
        if args.figure or args.sensitivity:
            raise ConfigError('--degradation-grid takes neither --figure nor --sensitivity')
        per_drive = ranges if len(ranges) > 1 else [frames] * len(args.data)
        grid = evaluate_grid(args.data, args.task, frames=per_drive, weights_dir=args.weights_dir,
                             crop=args.crop, seed=args.seed, progress=not args.no_progress,
                             fill_search=search)
        for line in sorted({w for rs in grid.results.values() for r in rs for w in r.warnings}):
            print(f'warning: {line}')
        print(format_grid(grid))
        print(f'({time.perf_counter() - start:.1f} s)')
        if args.json:
            _write_json(args.json, grid_to_json(grid))
        return 0
    if len(args.data) != 1:
        raise ConfigError('give one DATA drive (several only with --degradation-grid)')
    result = evaluate(args.data[0], args.task, frames=frames, sensitivity=args.sensitivity,
                      weights_dir=args.weights_dir, crop=args.crop, seed=args.seed,
                      figure=bool(args.figure), progress=not args.no_progress,
                      blur=args.blur, fill_search=search)
    for line in result.warnings:
        print(f'warning: {line}')
    print(format_table(result))
    print(f'({time.perf_counter() - start:.1f} s)')
    if args.json:
        _write_json(args.json, to_json(result))
    if args.figure:
        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(figure_grid(result)).save(args.figure)
        print(f'wrote {args.figure} (frame {result.figure_frame})')
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``sparse-enhance eval`` (for ``python -m``)."""
    from sparse_enhance.tools.cli import main as cli_main
    return cli_main(['eval', *(argv if argv is not None else sys.argv[1:])])


if __name__ == '__main__':
    sys.exit(main())
