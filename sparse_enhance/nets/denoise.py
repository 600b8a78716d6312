"""Denoising network: shared front-end, concatenated temporal features and a conv stack (DVDnet).

DVDnet (Tassano et al., ICIP 2019) fuses the aligned neighbouring frames by concatenation and
denoises them with a plain convolutional stack. Here the current and temporal features are
concatenated, fused by a 1x1 convolution and sent through residual blocks, all at 1/4 resolution
after a pixel-unshuffle (lossless space-to-depth).
"""


from sparse_enhance.nets.blocks import EnhancementNet, ResBlock
import torch
from torch import nn


class DenoiseBackend(nn.Module):
    """Concatenate current and temporal features, fuse, then ``num_blocks`` ResBlocks.

    Args:
        features: Feature channels.
        num_temporal: Temporal frames T (the fusion sees (T + 1) * features channels).
        num_blocks: Residual blocks of the stack.
    """

    def __init__(self, features: int, num_temporal: int, num_blocks: int) -> None:
        super().__init__()
        self.fuse = nn.Conv2d((num_temporal + 1) * features, features, 1)
        self.stack = nn.Sequential(*(ResBlock(features) for _ in range(num_blocks)))

    def forward(self, current: torch.Tensor, temporal: list[torch.Tensor]) -> torch.Tensor:
        """Fuse (B, F, h, w) current and T temporal features; returns (B, F, h, w)."""
        fused = torch.relu(self.fuse(torch.cat([current] + list(temporal), dim=1)))
        return self.stack(fused) + current


class DenoiseNet(EnhancementNet):
    """Video denoising: (B, 3, H, W) noisy frames -> (B, 3, H, W), any H and W.

    Args:
        inputs: 'flow' (ours, DIS-flow), 'depth' (VEFusion) or 'none' (single-frame).
        features: Feature channels (default 32).
        scale: Pixel-unshuffle factor (default 4).
        num_blocks: Residual blocks (default 3).
        num_temporal: Temporal frames (default 2).
        temporal_blend: Add the per-pixel blend of the warped frames (default True; used by
            'flow' inputs only, see EnhancementNet).
        blend_gate: 'mask' (default) or 'confidence' switches the blend per pixel (see
            EnhancementNet).
    """

    def __init__(self, inputs: str = 'flow', features: int = 32, scale: int = 4,
                 num_blocks: int = 3, num_temporal: int = 2,
                 temporal_blend: bool = True, blend_gate: str = 'mask') -> None:
        super().__init__(inputs=inputs, features=features, scale=scale, upscale=1,
                         num_temporal=num_temporal, temporal_blend=temporal_blend,
                         blend_gate=blend_gate)
        self.backend = DenoiseBackend(features, num_temporal, num_blocks)
