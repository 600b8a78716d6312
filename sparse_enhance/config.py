"""Config-field metadata and the one validator of the config dataclasses.

:class:`~sparse_enhance.pipeline.enhancer_config.EnhancerConfig`, the node's ``NodeConfig`` and
:class:`~sparse_enhance.core.frontend.FrontEndConfig` describe each field in its metadata
(:func:`field_meta`: description, choices, an int range with a step or a float range, whether
it may change while running, per-task defaults); :func:`check_field` validates a value
against it, so a limit is written once and the ROS parameter descriptors (ros/node.py) show the
same one. The limits that other code sizes itself by (the sweep buffers by
:data:`MAX_SWEEPS`) live here too. No ROS or torch imports.
"""

import dataclasses
from typing import Any, Sequence

from sparse_enhance.errors import ConfigError

#: The enhancement tasks, in the paper's order: 4x super-resolution, deblurring, denoising.
TASKS = ('sr', 'deblur', 'denoise')
#: Temporal frames: centered (t-1, t+1; one frame of latency), causal (t-1, t-2) or centered5
#: (t-1, t+1, t-2, t+2: five frames, two of latency); the enhancer's and front-end's.
MODES = ('centered', 'causal', 'centered5')
#: Frame offsets of the temporal slots of each mode, in slot order.
MODE_OFFSETS: dict[str, tuple[int, ...]] = {'centered': (-1, 1), 'causal': (-1, -2),
                                            'centered5': (-1, 1, -2, 2)}
#: Where the ego-motion's velocity comes from (enhancer and front-end).
VELOCITY_SOURCES = ('auto', 'topic', 'lidar')
#: CPU runtimes of the networks (nets/runtime.py): eager PyTorch, a frozen jit trace, OpenVINO
#: in float32 or with its bfloat16 arithmetic.
RUNTIMES = ('eager', 'jit', 'openvino', 'openvino_bf16')
#: Most LiDAR sweeps merged into one frame (``num_sweeps``); sweep buffers are sized from it.
MAX_SWEEPS = 10
#: Largest block size b of the blocked warp (odd).
MAX_BLOCK = 15
#: Block size b of the blocked warp per task (Sec. 4 of the paper: 3 for SR, 7 otherwise).
DEFAULT_BLOCK_SIZE: dict[str, int] = {'sr': 3, 'deblur': 7, 'denoise': 7}
#: Photometric refinement of each frame pair's ego-motion (core/refine.py): none, the rotation
#: of the temporal camera, or that and the scale of the translation.
REFINE_MODES = ('none', 'rotation', 'rotation_scale')
#: What a LiDAR point's block copies (core/warp.py): ``'depth'``, each pixel of the block Eq. 1
#: at its own coordinates with the point's depth; ``'flow'``, the point's flow (the paper's).
BLOCK_SPREADS = ('depth', 'flow')
#: What a LiDAR point's block copies per task (``BLOCK_SPREADS``): its depth, each
#: pixel its own Eq. 1, on SR's 4x-down input (nearly half the flow error there, at ~0.1 ms);
#: its flow, the paper's, at full size (level on the real drive, +2-3 ms a frame on 2 cores;
#: docs/results.md, "Blocks that spread depth instead of flow").
DEFAULT_BLOCK_SPREAD: dict[str, str] = {'sr': 'depth', 'deblur': 'flow', 'denoise': 'flow'}
#: Tasks whose networks read frame t through a prior (nets/inputs.py ``frame_prior``): the
#: deblur networks read it deconvolved with its estimated blur (core/deconvolve.py).
PRIOR_TASKS = ('deblur',)
#: ``int_range`` of a block size: odd, 1..MAX_BLOCK.
BLOCK_RANGE = (1, MAX_BLOCK, 2)
#: ``int_range`` of a number of merged sweeps: 1..MAX_SWEEPS.
SWEEPS_RANGE = (1, MAX_SWEEPS, 1)


def field_meta(description: str, *, choices: 'Sequence[str] | None' = None,
               int_range: 'tuple[int, int, int] | None' = None,
               float_range: 'tuple[float, float] | None' = None, live: bool = False,
               task_defaults: 'dict[str, Any] | None' = None) -> dict[str, Any]:
    """Return the metadata of one config field, as :func:`check_field` reads it.

    Args:
        description: What the field sets (also the ROS parameter's description).
        choices: Allowed values of a string field (None: any).
        int_range: ``(from, to, step)`` of an int field: from + k step, at most to.
        float_range: ``(from, to)`` of a float field, both included.
        live: Whether the value may change while running (a read-write ROS parameter).
        task_defaults: Task -> the field's default for that task.

    Returns:
        The metadata dict (keys description, choices, int_range, float_range, live,
        task_defaults).
    """
    return {'description': description, 'choices': tuple(choices) if choices else None,
            'int_range': int_range, 'float_range': float_range, 'live': live,
            'task_defaults': task_defaults or {}}


def check_field(config_class: type, name: str, value: Any) -> None:
    """Validate one value of a config dataclass field against its type and metadata.

    Args:
        config_class: A dataclass whose fields carry :func:`field_meta` metadata.
        name: Field name.
        value: Proposed value (an int field takes a Python int, not a bool; a float field
            an int or a float).

    Raises:
        ConfigError: Unknown field, wrong type, value outside the choices or range (the
            message is the reason a parameter change is rejected with).
    """
    fields = {f.name: f for f in dataclasses.fields(config_class)}
    if name not in fields:
        raise ConfigError(f'unknown option {name!r} of {config_class.__name__}')
    _check_value(fields[name], value)


def check_fields(config: Any) -> None:
    """Validate every field of a config dataclass instance (:func:`check_field`).

    Raises:
        ConfigError: Naming the first invalid field and why.
    """
    for f in dataclasses.fields(config):
        _check_value(f, getattr(config, f.name))


def _check_value(f: 'dataclasses.Field', value: Any) -> None:
    name, meta = f.name, f.metadata
    kind = getattr(f.type, '__name__', f.type)
    if kind == 'int' and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(f'{name} must be an integer, got {value!r}')
    if kind == 'float' and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise ConfigError(f'{name} must be a number, got {value!r}')
    if kind == 'bool' and not isinstance(value, bool):
        raise ConfigError(f'{name} must be a bool, got {value!r}')
    if kind == 'str' and not isinstance(value, str):
        raise ConfigError(f'{name} must be a string, got {value!r}')
    if meta.get('choices') and value not in meta['choices']:
        raise ConfigError(f'{name} must be one of {", ".join(meta["choices"])}, got {value!r}')
    if meta.get('int_range'):
        lo, hi, step = meta['int_range']
        if not lo <= value <= hi or (value - lo) % step:
            what = 'an odd integer' if step == 2 and lo % 2 else 'an integer'
            raise ConfigError(f'{name} must be {what} in {lo}..{hi}, got {value}')
    if meta.get('float_range'):
        lo, hi = meta['float_range']
        if not lo <= value <= hi:
            raise ConfigError(f'{name} must be in [{lo}, {hi}], got {value}')
