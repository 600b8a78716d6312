r"""``sparse-enhance train``: train one enhancement network from a YAML config.

Usage::

    sparse-enhance train --config config/train/sr_ours_m.yaml [--resume] [--device cpu|cuda]

The config (schema: :class:`TrainConfig`, validated at load) names the task and method, the
training data (KITTI raw drive folders and/or seeds of synthetic drives that ``train`` generates
with ``data.synthetic.generate_drive``; never use the evaluation seeds), the sample settings
(sweeps, block size, ego-motion) and the optimisation (steps, batch, crop, learning rate).
Samples are built once through the real flow front-end and cached as ``.npz``
(``data/training.py``); the run writes ``checkpoint.pt`` every ``checkpoint_every`` steps
(``--resume`` continues from it, bit-for-bit the same data order), logs the validation PSNR of
the network and of its input every ``val_every`` steps, and finally writes the weights file
(``nets/weights.py`` format) with the best validation PSNR.

GPU training. On a CUDA machine ``--device cuda`` trains on the GPU (raise ``batch_size`` and
``crop`` in the config, e.g. 32 and 96x96 LR for SR). To train on the full KITTI raw set, list
its drive folders under ``drives:`` (any ``<date>/<date>_drive_XXXX_sync`` folder with the
calibration files in the date folder; leave the evaluation drives out) and point ``cache_dir``
at a disk with room (about 11 MB per deblur / denoise sample, 2 MB per SR sample). Several GPUs:
launch one process per GPU with torchrun, which sets ``WORLD_SIZE`` / ``RANK`` /
``LOCAL_RANK``; the tool then wraps the network in DistributedDataParallel (NCCL), draws a
different sample stream per rank (the effective batch is ``batch_size x WORLD_SIZE``) and only
rank 0 validates and writes checkpoints and weights::

    torchrun --standalone --nproc_per_node=4 $(which sparse-enhance) train \\
        --config config/train/sr_ours_m.yaml --device cuda

Build the sample cache once beforehand (``--prepare-only``) so that the ranks do not race.
"""

import argparse
import dataclasses
from dataclasses import dataclass, field
import logging
import math
import os
from pathlib import Path
import sys
import typing
from typing import Any, Optional

from sparse_enhance.config import MODE_OFFSETS, MODES, TASKS

HELP = 'Train an enhancement network from a YAML config (checkpoints, resume, validation PSNR).'

_LOG = logging.getLogger(__name__)
_NONE = type(None)

_VARIANTS = ('single', 'vefusion', 'dis', 'ours_s', 'ours_m')
#: Flow source of the samples per method.
_FLOW_OF_VARIANT = {'single': 'none', 'vefusion': 'none', 'dis': 'dis', 'ours_s': 'depth',
                    'ours_m': 'depth'}
#: Sample arrays that end with a colour axis (their width axis is -2, others' is -1).
_IMAGE_KEYS = ('current', 'target', 'warped', 'unwarped', 'prior')


@dataclass
class TrainConfig:
    """Schema of a training YAML file (every key optional except ``task`` and ``variant``).

    Attributes:
        task: 'sr', 'deblur' or 'denoise'.
        variant: 'single', 'vefusion', 'dis', 'ours_s' or 'ours_m'.
        drives: KITTI-layout drive folders to train on (relative paths: to the YAML file).
        drive_frames: [start, stop) of the frames t taken from each of ``drives`` (empty: all),
            e.g. to keep the other frames of a real drive for evaluation.
        drive_frame_ranges: One [start, stop) per entry of ``drives`` (overrides
            ``drive_frames``; empty: ``drive_frames`` for every drive).
        val_drives: Drive folders whose samples are the validation set (relative paths: to
            the YAML file); empty: the last ``val_fraction`` of each training drive.
        val_drive_frames: One [start, stop) per entry of ``val_drives`` (frames t).
        synth_seeds: Seeds of synthetic drives to generate and train on.
        synth_frames: Frames per synthetic drive.
        synth_moving: Moving vehicles per synthetic drive.
        val_fraction: Fraction of each drive's samples (its last frames) kept for validation.
        max_samples_per_drive: Use at most this many (evenly spaced) frames per drive; 0: all.
        num_sweeps: Sweeps of the depth front-end (default: 1 for ours_s, else 5).
        block_size: Blocked-warp block (default: 3 for SR, 7 otherwise).
        egomotion: Ego-motion source of the front-end ('paper', 'velocity', 'pose').
        mode: Temporal frames: 'centered', 'causal' or 'centered5' (config.MODE_OFFSETS; the
            network needs ``num_temporal`` = its slots in ``arch_kwargs``).
        fill: Depth-flow variants only: fill of the pixels without a LiDAR block
            (``core.fill``: 'none', 'rotation' or 'column'); eval and the node read it from
            the weights' metadata.
        fill_confidence: Largest confidence of a filled pixel.
        fill_search: With a fill, its epipolar search (core/epipolar.py, the Enhancer's
            ``fill_search``) in the samples too.
        refine: Depth-flow variants only: the front-end's photometric ego-motion refinement
            (``core.refine``: 'none', 'rotation', 'rotation_scale'); eval reads it from the
            weights' metadata, the node's ``refine`` parameter should match it.
        block_spread: Depth-flow variants: what a LiDAR point's block copies (``'depth'`` or
            ``'flow'``, the paper's; core/warp.py); empty: the task's, as the node's
            (``config.DEFAULT_BLOCK_SPREAD``).
        blur: Deblurring: ``'per-frame'`` (each frame its own blur, default) or ``'fixed'``.
        degradation: ``'fixed'`` (the fixed protocol of data/degrade.py, default) or
            ``'family'`` (training samples drawn from the degradation family; validation
            samples: every entry of ``degrade.degradation_grid`` on every validation frame).
        degradations_per_frame: ``'family'``: training samples per frame t, each its own draw.
        arch_kwargs: Extra network arguments (e.g. ``{features: 24}``).
        init_weights: Start from this weights file of the same task (relative: to the current
            directory, like ``weights_out``): every tensor whose name and shape the file has
            is copied, every other parameter starts at zero. Ours-M from the single-frame
            weights then starts as the single-frame network (its temporal-frame convolution
            is zero, so every temporal branch sees frame t only, as the single net's do).
        steps: Optimisation steps.
        batch_size: Crops per step (per process).
        crop: [height, width] of a crop in input pixels (SR: low-resolution pixels).
        lr: Initial Adam learning rate (cosine decay to ``lr_min``).
        lr_min: Final learning rate.
        loss: 'l1' or 'charbonnier'.
        missing_frames: Share of the training crops whose temporal frames of one side are
            missing beyond a random depth, filled as the node fills a frame it lacks (frame t,
            mask 0; data/training.py ``empty_slots``): the first and last frames of a stream,
            a frame that did not come. 0 (default): every crop has every temporal frame.
        val_every: Validate every this many steps.
        checkpoint_every: Write checkpoint.pt every this many steps.
        seed: Seed of initialisation, sampling and degradations.
        cache_dir: Sample cache root (relative: to the current directory).
        out_dir: Checkpoints and logs (default ``out/train/<task>_<variant>``).
        weights_out: Final weights file (default ``<out_dir>/<task>_<variant>.pt``).
    """

    task: str
    variant: str
    drives: list[str] = field(default_factory=list)
    drive_frames: list[int] = field(default_factory=list)
    drive_frame_ranges: list[list[int]] = field(default_factory=list)
    val_drives: list[str] = field(default_factory=list)
    val_drive_frames: list[list[int]] = field(default_factory=list)
    synth_seeds: list[int] = field(default_factory=list)
    synth_frames: int = 24
    synth_moving: int = 0
    val_fraction: float = 0.15
    max_samples_per_drive: int = 0
    num_sweeps: Optional[int] = None
    block_size: Optional[int] = None
    egomotion: str = 'paper'
    mode: str = 'centered'
    fill: str = 'none'
    fill_confidence: float = 0.5
    fill_search: bool = False
    refine: str = 'none'
    block_spread: str = ''
    blur: str = 'per-frame'
    degradation: str = 'fixed'
    degradations_per_frame: int = 1
    arch_kwargs: dict[str, Any] = field(default_factory=dict)
    init_weights: str = ''
    steps: int = 2000
    batch_size: int = 8
    crop: list[int] = field(default_factory=lambda: [64, 64])
    lr: float = 1e-3
    lr_min: float = 1e-5
    loss: str = 'l1'
    missing_frames: float = 0.0
    val_every: int = 200
    checkpoint_every: int = 200
    seed: int = 0
    cache_dir: str = '~/.cache/sparse_enhance/train'
    out_dir: str = ''
    weights_out: str = ''

    def __post_init__(self) -> None:
        from sparse_enhance.config import DEFAULT_BLOCK_SIZE
        from sparse_enhance.errors import ConfigError

        def need(ok: bool, message: str) -> None:
            if not ok:
                raise ConfigError(message)

        need(self.task in TASKS, f'task must be one of {TASKS}, got {self.task!r}')
        need(self.variant in _VARIANTS,
             f'variant must be one of {_VARIANTS}, got {self.variant!r}')
        need(bool(self.drives or self.synth_seeds), 'give drives and/or synth_seeds')
        need(self.synth_frames >= 3, 'synth_frames must be >= 3')
        need(len(self.drive_frames) in (0, 2), 'drive_frames must be [start, stop] or empty')
        need(not self.drive_frame_ranges or len(self.drive_frame_ranges) == len(self.drives),
             'drive_frame_ranges needs one [start, stop] per drive')
        need(len(self.val_drive_frames) in (0, len(self.val_drives)),
             'val_drive_frames needs one [start, stop] per val_drives entry')
        need(all(len(r) == 2 and 0 <= r[0] < r[1]
                 for r in self.drive_frame_ranges + self.val_drive_frames),
             'a frame range must be [start, stop] with 0 <= start < stop')
        need(self.degradation in ('fixed', 'family'),
             f"degradation must be 'fixed' or 'family', got {self.degradation!r}")
        need(self.degradations_per_frame >= 1 and (self.degradations_per_frame == 1
                                                   or self.degradation == 'family'),
             "degradations_per_frame must be >= 1, and 1 unless degradation is 'family'")
        need(0.0 <= self.val_fraction < 1.0, 'val_fraction must be in [0, 1)')
        need(self.egomotion in ('paper', 'velocity', 'pose'),
             f"egomotion must be 'paper', 'velocity' or 'pose', got {self.egomotion!r}")
        need(self.mode in MODES, f'mode must be one of {MODES}, got {self.mode!r}')
        slots = len(MODE_OFFSETS[self.mode]) if self.mode in MODES else 2
        need(self.variant == 'single' or int(self.arch_kwargs.get('num_temporal', 2)) == slots,
             f'mode {self.mode} has {slots} temporal frames: set arch_kwargs num_temporal: '
             f'{slots}')
        need(self.fill in ('none', 'rotation', 'column'),
             f"fill must be 'none', 'rotation' or 'column', got {self.fill!r}")
        need(0.0 <= self.fill_confidence <= 1.0, 'fill_confidence must be in [0, 1]')
        from sparse_enhance.config import BLOCK_SPREADS, REFINE_MODES
        need(self.refine in REFINE_MODES, f'refine must be one of {REFINE_MODES}')
        need(self.block_spread in BLOCK_SPREADS + ('',),
             f"block_spread must be one of {BLOCK_SPREADS} (or empty: the task's)")
        need(self.steps >= 1 and self.batch_size >= 1, 'steps and batch_size must be >= 1')
        need(len(self.crop) == 2 and min(self.crop) >= 8, 'crop must be [height, width] >= 8')
        need(self.lr > 0 and 0 <= self.lr_min <= self.lr, 'need lr > 0 and 0 <= lr_min <= lr')
        need(0.0 <= self.missing_frames <= 1.0, 'missing_frames must be in [0, 1]')
        need(self.loss in ('l1', 'charbonnier'),
             f"loss must be 'l1' or 'charbonnier', got {self.loss!r}")
        need(self.val_every >= 1 and self.checkpoint_every >= 1,
             'val_every and checkpoint_every must be >= 1')
        if self.num_sweeps is None:
            self.num_sweeps = 1 if self.variant == 'ours_s' else 5
        if self.block_size is None:
            self.block_size = DEFAULT_BLOCK_SIZE[self.task]
        need(self.num_sweeps >= 1, 'num_sweeps must be >= 1')
        need(self.block_size >= 1 and self.block_size % 2 == 1, 'block_size must be odd')
        if not self.out_dir:
            self.out_dir = f'out/train/{self.task}_{self.variant}'
        if not self.weights_out:
            self.weights_out = str(Path(self.out_dir) / f'{self.task}_{self.variant}.pt')


def load_config(path: 'Path | str') -> TrainConfig:
    """Read and validate a training YAML file.

    Args:
        path: The YAML file.

    Returns:
        The config; relative ``drives`` are resolved against the file's folder.

    Raises:
        ConfigError: Unreadable YAML, unknown keys, wrong types or invalid values.
    """
    import yaml

    from sparse_enhance.errors import ConfigError
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f'{path}: cannot read config ({exc})') from exc
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: a training config is a YAML mapping')
    names = {f.name: f for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f'{path}: unknown keys {unknown}; known: {sorted(names)}')
    for key, value in data.items():
        _check_type(path, key, value, names[key].type)
    try:
        config = TrainConfig(**data)
    except TypeError as exc:
        raise ConfigError(f'{path}: {exc}') from exc
    except ConfigError as exc:
        raise ConfigError(f'{path}: {exc}') from exc
    config.drives = [str((path.parent / d).resolve()) if not Path(d).is_absolute() else d
                     for d in config.drives]
    config.val_drives = [str((path.parent / d).resolve()) if not Path(d).is_absolute() else d
                         for d in config.val_drives]
    return config


def _type_ok(value: Any, annotation: Any) -> bool:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Union:
        return any(value is None if a is _NONE else _type_ok(value, a) for a in args)
    if origin is list:
        return isinstance(value, list) and all(_type_ok(v, args[0]) for v in value)
    if origin is dict:
        return isinstance(value, dict)
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, annotation)


def _check_type(path: Path, key: str, value: Any, annotation: Any) -> None:
    from sparse_enhance.errors import ConfigError
    if not _type_ok(value, annotation):
        name = getattr(annotation, '__name__', str(annotation).replace('typing.', ''))
        raise ConfigError(f'{path}: {key} must be of type {name}, got {value!r}')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the train options."""
    parser.add_argument('--config', required=True, help='training YAML (config/train/*.yaml)')
    parser.add_argument('--resume', action='store_true',
                        help='continue from <out_dir>/checkpoint.pt')
    parser.add_argument('--device', choices=['cpu', 'cuda'], default='cpu',
                        help='training device (default cpu)')
    parser.add_argument('--steps', type=int, default=None, help='override the config steps')
    parser.add_argument('--prepare-only', action='store_true',
                        help='build the sample cache and stop')


# --------------------------------------------------------------------------- data
def prepare_samples(config: TrainConfig, progress: bool = True) -> tuple[list[Path], list[Path]]:
    """Generate the synthetic drives and cache every sample; split train / validation.

    Args:
        config: The training config.
        progress: Show tqdm bars.

    Returns:
        (training sample files, validation sample files).

    Raises:
        DataError: A drive cannot be read.
        ConfigError: No sample could be built.
    """
    import numpy as np

    from sparse_enhance.data.training import (cache_samples, fill_settings, refine_setting,
                                              SampleSpec)
    from sparse_enhance.errors import ConfigError
    cache = Path(os.path.expanduser(config.cache_dir))
    drives = [Path(d) for d in config.drives]
    # One frame range per configured drive ([]: all frames; None: a synthetic drive).
    ranges: list[Optional[list[int]]] = [
        list(config.drive_frame_ranges[i]) if config.drive_frame_ranges else config.drive_frames
        for i in range(len(drives))]
    for seed in config.synth_seeds:
        drive = cache / 'synth' / f'seed{seed}_f{config.synth_frames}_m{config.synth_moving}'
        if not (drive / 'image_02').is_dir():
            from sparse_enhance.data.synthetic import generate_drive
            generate_drive(drive, frames=config.synth_frames, seed=seed,
                           moving=config.synth_moving, progress=progress, force=True)
        drives.append(drive)
        ranges.append(None)
    spec = SampleSpec(config.task, flow=_FLOW_OF_VARIANT[config.variant],
                      num_sweeps=config.num_sweeps, block_size=config.block_size,
                      egomotion=config.egomotion, mode=config.mode, seed=config.seed,
                      blur=config.blur, degradation=config.degradation,
                      copies=config.degradations_per_frame,
                      refine=refine_setting(dataclasses.asdict(config)),
                      block_spread=config.block_spread,
                      **fill_settings(dataclasses.asdict(config)))
    train, val = [], []
    split = not config.val_drives
    for drive, span in zip(drives, ranges):
        frames = None
        start, stop = span or (0, 1 << 30)
        if config.max_samples_per_drive or span is not None:
            from sparse_enhance.data.kitti import KittiDrive
            count = KittiDrive(drive).num_frames
            start, stop = max(start, 1), min(stop, count - 1)
            frames = list(range(start, stop))
            if config.max_samples_per_drive and len(frames) > config.max_samples_per_drive:
                frames = sorted(set(np.linspace(start, stop - 1, config.max_samples_per_drive)
                                    .round().astype(int).tolist()))
        files = cache_samples(drive, spec, cache / 'samples', frames=frames, progress=progress)
        num_val = int(round(len(files) * config.val_fraction)) if split else 0
        if split and config.val_fraction > 0 and len(files) >= 2:
            num_val = max(1, num_val)
        train += files[:len(files) - num_val]
        val += files[len(files) - num_val:]
    if not train:
        raise ConfigError('no training sample could be built from the configured drives')
    return train, val + _validation_samples(config, spec, cache, progress)


def _validation_samples(config: TrainConfig, spec: Any, cache: Path,
                        progress: bool) -> list[Path]:
    """Cache the samples of ``val_drives``: every grid degradation under 'family'."""
    from sparse_enhance.data import degrade as deg
    from sparse_enhance.data.training import cache_samples
    if not config.val_drives:
        return []
    names = (['fixed'] if config.degradation == 'fixed' else
             [d.name for d in deg.degradation_grid(config.task)])
    files = []
    for i, drive in enumerate(config.val_drives):
        frames = (list(range(*config.val_drive_frames[i])) if config.val_drive_frames
                  else None)
        for name in names:
            val_spec = dataclasses.replace(spec, degradation=name, copies=1,
                                           evaluation=True)
            files += cache_samples(drive, val_spec, cache / 'samples', frames=frames,
                                   progress=progress)
    return files


def _to_tensors(items: list[dict[str, Any]], device: Any) -> tuple[dict[str, Any], Any]:
    import numpy as np

    from sparse_enhance.nets.inputs import image_tensor, input_tensors
    return input_tensors(items, device), image_tensor(np.stack([i['target'] for i in items]),
                                                      device)


def _batch(files: list[Path], config: TrainConfig, upscale: int, rng: Any,
           device: Any) -> tuple[dict[str, Any], Any]:
    import numpy as np

    from sparse_enhance.data.training import empty_slots, load_sample, missing_slots, random_crop
    items = []
    for index in rng.integers(0, len(files), config.batch_size):
        crop = random_crop(load_sample(files[int(index)]), tuple(config.crop), upscale, rng)
        if rng.random() < 0.5:  # A mirrored drive is a drive; flows mirror with the images.
            crop = {k: np.flip(v, axis=-2 if k in _IMAGE_KEYS else -1) for k, v in crop.items()}
        if config.missing_frames > 0 and rng.random() < config.missing_frames:
            crop = empty_slots(crop, missing_slots(MODE_OFFSETS[config.mode], rng))
        items.append(crop)
    return _to_tensors(items, device)


def psnr(output: Any, target: Any) -> float:
    """Return the PSNR in dB of (..., 3, H, W) tensors in [0, 1] (all pixels, RGB)."""
    mse = float(((output.clamp(0, 1) - target) ** 2).mean())
    from sparse_enhance.metrics import psnr_from_mse
    return psnr_from_mse(max(mse, 1e-12), peak=1.0)


def validate(net: Any, files: list[Path], device: Any) -> tuple[float, float]:
    """Return the mean (network, input baseline) PSNR over full validation frames.

    Args:
        net: The network (put in eval mode for the call, then back).
        files: Validation sample files.
        device: Torch device.

    Returns:
        (mean PSNR of the network, mean PSNR of its baseline: the input or its bicubic
        upscale), in dB; NaN when there is no validation sample.
    """
    import torch

    from sparse_enhance.data.training import load_sample
    if not files:
        return float('nan'), float('nan')
    was_training = net.training
    net.eval()
    ours, base = [], []
    with torch.inference_mode():
        for path in files:
            inputs, target = _to_tensors([load_sample(path)], device)
            ours.append(psnr(net(**inputs), target))
            base.append(psnr(net.baseline(inputs['current']), target))
    net.train(was_training)
    return sum(ours) / len(ours), sum(base) / len(base)


# --------------------------------------------------------------------------- training
def train(config: TrainConfig, *, device: str = 'cpu', resume: bool = False,
          progress: bool = True, log: Any = print) -> dict[str, Any]:
    """Train one network; write checkpoints and the final weights file.

    Args:
        config: The validated config.
        device: 'cpu' or 'cuda'.
        resume: Continue from ``<out_dir>/checkpoint.pt``.
        progress: Show tqdm bars.
        log: Function taking one line of text (validation results).

    Returns:
        Summary: steps, final loss, best validation PSNR, baseline PSNR, weights path.

    Raises:
        ConfigError: CUDA asked for but unavailable, or no samples.
        SparseEnhanceError: From the data or weights layers.
    """
    world, rank, dev = _start_processes(device)
    train_files, val_files = prepare_samples(config, progress=progress and rank == 0)
    trainer = _Trainer(config, dev, world, rank, resume=resume, log=log)
    if rank == 0:
        from sparse_enhance.nets import count_parameters
        log(f'{config.task}/{config.variant}: {count_parameters(trainer.net)} parameters, '
            f'{len(train_files)} training / {len(val_files)} validation samples, device {dev}'
            + (f', {world} processes' if world > 1 else ''))
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm
        bar = tqdm(total=config.steps, initial=trainer.step,
                   desc=f'train {config.task}_{config.variant}', unit='step')
    while trainer.step < config.steps:
        trainer.optimise_step(train_files)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f'{trainer.loss:.4f}')
        if rank == 0:
            trainer.validate_and_checkpoint(val_files)
    if bar is not None:
        bar.close()
    summary = {'steps': trainer.step, 'loss': trainer.loss, 'val_psnr': trainer.best,
               'base_psnr': trainer.base_psnr, 'weights': None}
    if rank == 0:
        summary['weights'] = str(trainer.write_weights())
    if world > 1:
        import torch.distributed as dist
        dist.destroy_process_group()
    return summary


def _start_processes(device: str) -> tuple[int, int, Any]:
    """Return (world size, rank, torch device); joins the process group under torchrun."""
    import torch

    from sparse_enhance.errors import ConfigError
    if device == 'cuda' and not torch.cuda.is_available():
        raise ConfigError('--device cuda but torch sees no CUDA device')
    world = int(os.environ.get('WORLD_SIZE', '1'))
    rank = int(os.environ.get('RANK', '0'))
    dev = torch.device(device)
    if world > 1:
        import torch.distributed as dist
        dist.init_process_group('nccl' if device == 'cuda' else 'gloo')
        if device == 'cuda':
            dev = torch.device('cuda', int(os.environ.get('LOCAL_RANK', '0')))
            torch.cuda.set_device(dev)
    return world, rank, dev


class _Trainer:
    """The network, its optimiser and where the run stands (what a checkpoint holds).

    Args:
        config: The validated config.
        dev: Torch device.
        world: Number of processes.
        rank: This process's rank (0 validates and writes).
        resume: Continue from the checkpoint (else start from ``init_weights``, if any).
        log: Function taking one line of text.
    """

    def __init__(self, config: TrainConfig, dev: Any, world: int, rank: int, *, resume: bool,
                 log: Any) -> None:
        import numpy as np
        import torch

        from sparse_enhance.nets import build_net
        self.config, self.dev, self.log = config, dev, log
        torch.manual_seed(config.seed)
        net = build_net(config.task, config.variant, **config.arch_kwargs)
        if config.init_weights and not resume:
            init_from_weights(net, config.init_weights, config.task)
        self.net = net.to(dev).train()
        self.model = self.net
        if world > 1:
            from torch.nn.parallel import DistributedDataParallel
            self.model = DistributedDataParallel(
                self.net, device_ids=[dev.index] if dev.type == 'cuda' else None)
        self.optimiser = torch.optim.Adam(self.net.parameters(), lr=config.lr)
        self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(
            self.optimiser, config.steps, eta_min=config.lr_min)
        out_dir = Path(config.out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        self.ckpt_path = out_dir / 'checkpoint.pt'
        self.rng = np.random.default_rng([config.seed, rank])
        self.step, self.best, self.best_state = 0, -math.inf, None
        self.base_psnr = self.loss = float('nan')
        if resume:
            self._load_checkpoint()

    def _load_checkpoint(self) -> None:
        import torch

        from sparse_enhance.errors import ConfigError
        if not self.ckpt_path.is_file():
            raise ConfigError(f'--resume but no checkpoint at {self.ckpt_path}')
        ckpt = torch.load(self.ckpt_path, map_location=self.dev, weights_only=True)
        self.net.load_state_dict(ckpt['net'])
        self.optimiser.load_state_dict(ckpt['optimiser'])
        self.scheduler.load_state_dict(ckpt['scheduler'])
        self.step, self.best, self.base_psnr = ckpt['step'], ckpt['best_psnr'], ckpt['base_psnr']
        self.best_state = ckpt['best_state']
        self.rng.bit_generator.state = ckpt['rng']
        torch.set_rng_state(ckpt['torch_rng'])

    def optimise_step(self, files: list[Path]) -> None:
        """Run one optimisation step on a random batch of the training samples."""
        import torch
        inputs, target = _batch(files, self.config, self.net.upscale, self.rng, self.dev)
        output = self.model(**inputs)
        diff = output - target
        loss = (torch.sqrt(diff * diff + 1e-6).mean() if self.config.loss == 'charbonnier'
                else diff.abs().mean())
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()
        self.scheduler.step()
        self.step += 1
        self.loss = float(loss.detach())

    def validate_and_checkpoint(self, files: list[Path]) -> None:
        """Validate every ``val_every`` steps (keep the best state), checkpoint likewise."""
        config, step = self.config, self.step
        if step % config.val_every == 0 or step == config.steps:
            val_psnr, self.base_psnr = validate(self.net, files, self.dev)
            if math.isnan(val_psnr) or val_psnr > self.best:
                self.best = val_psnr if not math.isnan(val_psnr) else self.best
                self.best_state = {k: v.detach().clone()
                                   for k, v in self.net.state_dict().items()}
            self.log(f'step {step}: loss {self.loss:.4f}, validation PSNR {val_psnr:.2f} dB '
                     f'(input {self.base_psnr:.2f} dB, best {self.best:.2f} dB)')
        if step % config.checkpoint_every == 0 or step == config.steps:
            self._save_checkpoint()

    def _save_checkpoint(self) -> None:
        import torch
        tmp = self.ckpt_path.with_suffix('.tmp')
        torch.save({'net': self.net.state_dict(), 'optimiser': self.optimiser.state_dict(),
                    'scheduler': self.scheduler.state_dict(), 'step': self.step,
                    'best_psnr': self.best, 'base_psnr': self.base_psnr,
                    'best_state': self.best_state, 'rng': self.rng.bit_generator.state,
                    'torch_rng': torch.get_rng_state()}, tmp)
        os.replace(tmp, self.ckpt_path)

    def write_weights(self) -> Path:
        """Write the weights file of the best validated state; return its path."""
        from sparse_enhance.nets import save_weights
        config, best = self.config, self.best
        if self.best_state is not None:
            self.net.load_state_dict(self.best_state)
        training_data = [str(d) for d in config.drives] + [
            f'synthetic seed {s} ({config.synth_frames} frames, {config.synth_moving} moving)'
            for s in config.synth_seeds]
        path = save_weights(
            config.weights_out, self.net.cpu(), task=config.task, variant=config.variant,
            block_size=config.block_size, num_sweeps=config.num_sweeps,
            training_data=training_data, val_psnr=None if math.isinf(best) else best,
            config=dataclasses.asdict(config),
            extra={'steps': self.step, 'val_input_psnr': self.base_psnr,
                   'egomotion': config.egomotion, 'mode': config.mode})
        self.log(f'wrote {path} (validation PSNR {best:.2f} dB, input {self.base_psnr:.2f} dB)')
        return path


def init_from_weights(net: Any, path: 'Path | str', task: str) -> list[str]:
    """Copy the tensors of a weights file into ``net`` where names and shapes agree; zero the rest.

    Args:
        net: The freshly built network.
        path: A weights file (nets/weights.py format) of ``task``.
        task: The network's task.

    Returns:
        The names of the state tensors set to zero (those the file lacks or shapes differently).

    Raises:
        WeightsError: Unreadable file, or weights of another task.
    """
    import torch

    from sparse_enhance.errors import WeightsError
    from sparse_enhance.nets.weights import read_weights
    payload = read_weights(path)
    source_task = payload['metadata'].get('task')
    if source_task != task:
        raise WeightsError(f'{path}: init_weights are for task {source_task!r}, not {task!r}')
    source = payload['state_dict']
    state = net.state_dict()
    zeroed = []
    with torch.no_grad():
        for name, tensor in state.items():
            if name in source and tuple(source[name].shape) == tuple(tensor.shape):
                tensor.copy_(source[name])
            else:
                tensor.zero_()
                zeroed.append(name)
    return zeroed


def run(args: argparse.Namespace) -> int:
    """Run ``sparse-enhance train``."""
    config = load_config(args.config)
    if args.steps is not None:
        config = dataclasses.replace(config, steps=args.steps)
    if args.prepare_only:
        train_files, val_files = prepare_samples(config)
        print(f'{len(train_files)} training / {len(val_files)} validation samples cached')
        return 0
    summary = train(config, device=args.device, resume=args.resume)
    print(f"done: {summary['steps']} steps, validation PSNR {summary['val_psnr']:.2f} dB "
          f"(input {summary['base_psnr']:.2f} dB), weights {summary['weights']}")
    return 0


if __name__ == '__main__':
    from sparse_enhance.tools.cli import main
    sys.exit(main(['train'] + sys.argv[1:]))
