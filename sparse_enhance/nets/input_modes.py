"""What each method feeds the shared architecture: ours, DIS-flow, VEFusion, single-frame.

Every method runs the same task network (same back-end, same depth, about the same parameter
count, see Sec. 4 of Feng et al.); only the per-temporal-frame branch input differs:

- ``'flow'`` (Ours-S, Ours-M, DIS-flow): concat(warped frame WF_k, unwarped frame F_k, current
  frame F_t, validity mask, flow confidence) = 11 channels. Ours and DIS-flow differ only in the
  flow the caller warps with (depth flow or OpenCV DIS flow) and so in their weights; Ours-S and
  Ours-M differ only in the number of LiDAR sweeps of the depth front-end.
- ``'depth'`` (VEFusion): concat(F_k, F_t, projected sparse depth of frame t) = 7 channels; the
  point cloud is fused as an image channel and no flow is used (3 per frame, 4 shared).
- ``'none'`` (single-frame): F_t alone = 3 channels in every branch, so the back-end does the
  same amount of work but never sees a temporal frame.
"""

from typing import Optional

import torch

#: The input modes a network can be built for.
INPUT_MODES = ('flow', 'depth', 'none')

#: Method (weights-file variant) -> input mode.
VARIANTS: dict[str, str] = {
    'single': 'none',
    'vefusion': 'depth',
    'dis': 'flow',
    'ours_s': 'flow',
    'ours_m': 'flow',
}

# Input mode -> (channels of frame t shared by every branch, channels per temporal frame).
_CHANNELS = {'flow': (3, 8), 'depth': (4, 3), 'none': (3, 0)}


def input_channels(mode: str) -> tuple[int, int]:
    """Return the (shared, per-temporal-frame) channels of one branch input for an input mode.

    A branch input is concat(per-frame channels of frame k, shared channels of frame t); the
    front-end convolves the two parts separately and adds them, which equals one convolution
    of the concatenation but computes the frame-t part once for all branches.

    Args:
        mode: One of INPUT_MODES.

    Returns:
        (3, 8) for 'flow', (4, 3) for 'depth', (3, 0) for 'none'.

    Raises:
        ValueError: Unknown mode.
    """
    if mode not in _CHANNELS:
        raise ValueError(f'input mode must be one of {INPUT_MODES}, got {mode!r}')
    return _CHANNELS[mode]


def _check(name: str, x: Optional[torch.Tensor], shape: tuple) -> torch.Tensor:
    if x is None:
        raise ValueError(f'{name} is required by this network')
    if tuple(x.shape) != shape:
        raise ValueError(f'{name} must have shape {shape}, got {tuple(x.shape)}')
    return x


def split_inputs(mode: str, num_temporal: int, current: torch.Tensor,
                 warped: Optional[torch.Tensor], unwarped: Optional[torch.Tensor],
                 mask: Optional[torch.Tensor], confidence: Optional[torch.Tensor],
                 depth: Optional[torch.Tensor]
                 ) -> tuple[list[torch.Tensor], Optional[list[torch.Tensor]]]:
    """Build the shared (frame t) and per-temporal-frame parts of the branch inputs.

    Args:
        mode: One of INPUT_MODES.
        num_temporal: T, the temporal frames the network was built for.
        current: (B, 3, h, w) degraded current frame in [0, 1].
        warped: (B, T, 3, h, w) temporal frames warped onto frame t ('flow' only).
        unwarped: (B, T, 3, h, w) temporal frames ('flow' and 'depth').
        mask: (B, T, 1, h, w) warp validity in {0, 1} ('flow' only).
        confidence: (B, T, 1, h, w) flow confidence in [0, 1] ('flow' only).
        depth: (B, 1, h, w) sparse depth of frame t, metres / 80 ('depth' only).

    Returns:
        The parts of shared (B, Cs, h, w) and of frames (B * T, Cf, h, w) (frame-major within
        each batch item; None for 'none'), (Cs, Cf) = input_channels(mode), to be concatenated
        along channels in the order given (blocks.pack_padded does it in one pass).

    Raises:
        ValueError: Unknown mode, or a needed input is missing or has the wrong shape.
    """
    if current.dim() != 4 or current.shape[1] != 3:
        raise ValueError(f'current must have shape (B, 3, h, w), got {tuple(current.shape)}')
    batch, _, height, width = current.shape
    image_shape = (batch, num_temporal, 3, height, width)
    scalar_shape = (batch, num_temporal, 1, height, width)
    if mode == 'none':
        return [current], None
    if mode == 'depth':
        unwarped = _check('unwarped', unwarped, image_shape)
        depth = _check('depth', depth, (batch, 1, height, width))
        return [current, depth], [unwarped.reshape(batch * num_temporal, 3, height, width)]
    if mode == 'flow':
        warped = _check('warped', warped, image_shape)
        unwarped = _check('unwarped', unwarped, image_shape)
        mask = _check('mask', mask, scalar_shape)
        confidence = _check('confidence', confidence, scalar_shape)
        parts = [warped, unwarped, mask.to(warped.dtype), confidence]
        return [current], [p.reshape(batch * num_temporal, p.shape[2], height, width)
                           for p in parts]
    raise ValueError(f'input mode must be one of {INPUT_MODES}, got {mode!r}')
