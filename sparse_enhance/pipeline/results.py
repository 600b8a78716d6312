"""What the Enhancer returns per frame: :class:`Enhanced` and the fallback reasons."""

from dataclasses import dataclass, field
from typing import Any

import numpy as np

FALLBACK_NONE = ''
FALLBACK_NO_IMU = 'no_imu'
FALLBACK_NO_LIDAR = 'no_lidar'
FALLBACK_EGOMOTION = 'egomotion_error'
FALLBACK_NO_FRAMES = 'no_temporal_frames'


@dataclass
class Enhanced:
    """One enhanced frame and how it was made.

    Attributes:
        stamp_ns: Stamp of the input frame it enhances (int ns).
        image: (H, W, 3) uint8 RGB; for SR 4x the input size.
        K: 3x3 float64 intrinsics of the output image.
        meta: Whatever the caller attached to the input frame (e.g. its frame_id).
        fallback: '' on the full path, else why it was enhanced single-frame ('no_imu',
            'no_lidar', 'egomotion_error', 'no_temporal_frames').
        network: Which network ran: the weights file name ('denoise_single.pt'),
            'untrained <task>' or, for a network passed in, its class name.
        reason: Human-readable detail of the fallback ('' when none).
        flow_coverage: Mean fraction of pixels with a valid warp over the temporal frames.
        neighbour_stamps: Stamps of the temporal frames used (ns; empty on fallback).
        timings_ms: Per stage wall time: 'flow' (the front-end call) with the front-end's
            own stages where it reports them ('egomotion', 'sweeps', 'projection_flow',
            'remap', 'confidence', 'refine': core.frontend ``last_timings_ms``), 'warp' (the
            temporal slots, 'fill' included), 'fill', 'net' (tensors in and out included),
            'total'.
        depth: (h, w) float32 metres of the projected LiDAR in frame t (debug only, 0 = none).
        flow: (h, w, 2) float32 flow to the first temporal frame (debug only).
    """

    stamp_ns: int
    image: np.ndarray
    K: np.ndarray
    meta: Any = None
    fallback: str = FALLBACK_NONE
    reason: str = ''
    network: str = ''
    flow_coverage: float = 0.0
    neighbour_stamps: tuple[int, ...] = ()
    timings_ms: dict[str, float] = field(default_factory=dict)
    depth: 'np.ndarray | None' = None
    flow: 'np.ndarray | None' = None
