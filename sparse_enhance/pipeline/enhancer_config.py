"""The Enhancer's configuration: :class:`EnhancerConfig` and the choices of its fields.

The ROS node generates its enhancement parameters from these fields (``metadata``:
description, choices or range, ``live``, per-task defaults; see
:func:`~sparse_enhance.config.field_meta`).
"""

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from sparse_enhance.config import (BLOCK_RANGE, BLOCK_SPREADS, check_fields, DEFAULT_BLOCK_SIZE,
                                   DEFAULT_BLOCK_SPREAD, field_meta, MODES, REFINE_MODES,
                                   RUNTIMES, SWEEPS_RANGE, TASKS, VELOCITY_SOURCES)
from sparse_enhance.core.imu import EGOMOTION_MODES, VELOCITY_MODELS
from sparse_enhance.errors import ConfigError

DEVICES = ('cpu', 'cuda')
#: The ego-motion modes a live stream can run: the front-end's, less 'pose' (ground-truth poses,
#: evaluation only).
EGOMOTIONS = tuple(m for m in EGOMOTION_MODES if m != 'pose')
#: Output / input size ratio per task.
UPSCALE = {'sr': 4, 'deblur': 1, 'denoise': 1}
#: The feedback gain per task (EnhancerConfig.feedback): on for denoising, where it pays
#: (docs/results.md, "Recursive temporal feedback"); off (0) elsewhere.
FEEDBACK_DEFAULTS = {'sr': 0.0, 'deblur': 0.0, 'denoise': 0.75}


@dataclass(frozen=True)
class EnhancerConfig:
    """Everything the enhancement pipeline is configured by (ROS parameters come from this).

    Field metadata carries the description, choices, ranges (int: (from, to, step)), whether
    the field may change while running (``live``) and per-task defaults; see
    :meth:`for_task` and :meth:`validate`.
    """

    task: str = field(default='sr', metadata=field_meta(
        'Enhancement task: 4x super-resolution, deblurring or denoising', choices=TASKS))
    weights: str = field(default='', metadata=field_meta(
        'Weights file (.pt); empty: the shipped weights of the task, or an untrained network '
        '(its bicubic / identity baseline) when none ship'))
    fallback_weights: str = field(default='', metadata=field_meta(
        'Single-frame network (.pt) for frames without temporal data (no IMU / LiDAR / '
        'neighbour); empty: the shipped <task>_single.pt when weights is empty, else the '
        'weights network itself with frame t in every temporal slot'))
    block_size: int = field(default=DEFAULT_BLOCK_SIZE['sr'], metadata=field_meta(
        'Block size b of the blocked warp, odd (paper: 3 for sr, 7 otherwise)',
        int_range=BLOCK_RANGE, live=True, task_defaults=DEFAULT_BLOCK_SIZE))
    num_sweeps: int = field(default=5, metadata=field_meta(
        'LiDAR sweeps registered into frame t (paper: 5)', int_range=SWEEPS_RANGE, live=True))
    mode: str = field(default='centered', metadata=field_meta(
        'Temporal frames: centered (t-1, t+1; one frame of latency), causal (t-1, t-2) or '
        'centered5 (t-1, t+1, t-2, t+2; two frames of latency; weights with 4 temporal slots)',
        choices=MODES))
    sync_tolerance: float = field(default=0.05, metadata=field_meta(
        'Largest stamp difference in seconds between a frame and its LiDAR sweep',
        float_range=(0.0, 1.0)))
    sensor_wait: float = field(default=0.3, metadata=field_meta(
        'How far in seconds the newest stamp may run past a frame before it is enhanced '
        'without the IMU / LiDAR data it still lacks', float_range=(0.0, 5.0)))
    stale_after: float = field(default=0.5, metadata=field_meta(
        'IMU / LiDAR data older than this many seconds before a frame counts as missing',
        float_range=(0.01, 10.0)))
    device: str = field(default='cpu', metadata=field_meta(
        'Inference device; cuda falls back to cpu with a warning when unavailable',
        choices=DEVICES))
    runtime: str = field(default='eager', metadata=field_meta(
        'Network runtime: eager PyTorch, jit (a frozen torch.jit trace per frame size), '
        'openvino (OpenVINO CPU, converted from the torch net per frame size; cpu only) or '
        'openvino_bf16 (the same with bfloat16 arithmetic where the CPU has it: outputs '
        'within a few 8-bit levels); traces and conversions are made at warm-up or on the '
        'first frame (see bench nets)',
        choices=RUNTIMES))
    egomotion: str = field(default='paper', metadata=field_meta(
        'Ego-motion source: paper (IMU integration) or velocity (measured velocity + gyro)',
        choices=EGOMOTIONS))
    velocity_source: str = field(default='auto', metadata=field_meta(
        'Velocity of the ego-motion: auto (LiDAR odometry until a velocity or odometry topic '
        'speaks, then that), topic (velocity / odometry topics only) or lidar (LiDAR '
        'odometry only)', choices=VELOCITY_SOURCES))
    velocity_model: str = field(default='measured', metadata=field_meta(
        'Velocity measurements: measured (as given) or nonholonomic (forward speed only: '
        'wheeled vehicles; KITTI, whose OXTS velocity carries a steady sideslip)',
        choices=VELOCITY_MODELS))
    odometry_process: bool = field(default=False, metadata=field_meta(
        'LiDAR odometry in a process of its own, beside the frames (live streams): a frame '
        'takes the registrations of the sweeps up to the stamp its ego-motion starts from, '
        "the later sweeps' reach the frames after it; off: each sweep is registered on "
        'arrival'))
    velocity_carry: bool = field(default=False, metadata=field_meta(
        "Carry the LiDAR odometry's velocities of the newest sweeps (a least-squares slope "
        'that cannot be centred on them yet) to their stamps with the accelerometer; with '
        'odometry_process a frame has no later sweep to centre on (flow-eval rows "proc '
        'carry": docs/results.md)'))
    refine: str = field(default='none', metadata=field_meta(
        "Photometric refinement of each frame pair's ego-motion before the warp: none, "
        'rotation (a small rotation of the temporal camera: the offset a coarse gyro leaves) '
        'or rotation_scale (and the scale of the translation); core/refine.py',
        choices=REFINE_MODES))
    block_spread: str = field(default='depth', metadata=field_meta(
        "What a LiDAR point's b x b block copies: depth (each pixel of the block takes Eq. 1 "
        "at its own coordinates with the point's depth: the rotation's flow and the "
        "translation's change across the block exact) or flow (the point's flow: the "
        "paper's blocked warping); core/warp.py. Per task: depth for sr (its 4x-down "
        'frames), flow otherwise (the cost at full size)', choices=BLOCK_SPREADS,
        task_defaults=DEFAULT_BLOCK_SPREAD))
    feedback: float = field(default=0.0, metadata=field_meta(
        'Recursive temporal feedback (deblur / denoise): the previous enhanced frame, warped '
        "onto frame t with the flow to t-1 and clamped to the range of frame t's output "
        'around each pixel, blended into the output with this weight times their '
        'photometric agreement; 0: off (core/feedback.py; measured in docs/results.md)',
        float_range=(0.0, 0.95), task_defaults=FEEDBACK_DEFAULTS))
    feedback_clamp: int = field(default=4, metadata=field_meta(
        'Levels (of 255) the clamp range of the feedback is widened by: how far the previous '
        "output may pull a pixel beyond its neighbours' range in frame t's output",
        int_range=(0, 255, 1)))
    fill_search: bool = field(default=True, metadata=field_meta(
        "Search the fill's inverse depth along epipolar lines with both temporal frames and "
        'take it where it matches clearly better: moving traffic, pixels above the LiDAR '
        'band (networks whose weights fill, i.e. denoise; core/epipolar.py)'))
    debug: bool = field(default=False, metadata=field_meta(
        'Also return (publish) the projected depth and the flow of frame t'))

    @classmethod
    def for_task(cls, task: str, **overrides: Any) -> 'EnhancerConfig':
        """Return the config of a task with its per-task defaults, then the overrides.

        Args:
            task: One of TASKS.
            **overrides: Field values that replace the defaults.

        Returns:
            The validated config.

        Raises:
            ConfigError: On an unknown task, field or invalid value.
        """
        values: dict[str, Any] = {'task': task}
        for f in dataclasses.fields(cls):
            if task in f.metadata['task_defaults']:
                values[f.name] = f.metadata['task_defaults'][task]
        unknown = set(overrides) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f'unknown enhancer option(s): {", ".join(sorted(unknown))}')
        values.update(overrides)
        return cls(**values).validate()

    def validate(self) -> 'EnhancerConfig':
        """Check every field against its choices and ranges.

        Returns:
            self, for chaining.

        Raises:
            ConfigError: Naming the first invalid field and why.
        """
        check_fields(self)
        if self.feedback and UPSCALE[self.task] != 1:
            raise ConfigError(f'feedback works on tasks whose output is the input size, not '
                              f'{self.task} (set feedback: 0.0)')
        return self
