"""Deblurring network: shared front-end and a recurrent back-end in the spirit of ESTRNN.

ESTRNN (Zhong et al., ECCV 2020) carries a hidden state from frame to frame through a cell of
residual dense blocks (RDB). Here the hidden state starts from the current frame's features and
absorbs the temporal features of each temporal frame in turn through a shared RDB cell (ESTRNN's
global spatio-temporal attention is left out, as the paper does). Everything runs at 1/4
resolution after a pixel-unshuffle, which keeps all input pixels (as channels) at 1/16 the cost.
"""

from sparse_enhance.nets.blocks import EnhancementNet, RecurrentBackend, ResidualDenseBlock
import torch
from torch import nn


class RDBCell(nn.Module):
    """One ESTRNN-style recurrent step: h <- RDB(fuse(concat(temporal, h))).

    Args:
        features: Channels of the hidden state and of the temporal features.
        growth: Growth of the residual dense block.
        num_layers: Dense layers of the residual dense block.
    """

    def __init__(self, features: int, growth: int, num_layers: int) -> None:
        super().__init__()
        self.fuse = nn.Conv2d(2 * features, features, 1)
        self.rdb = ResidualDenseBlock(features, growth, num_layers)

    def forward(self, hidden: torch.Tensor, temporal: torch.Tensor) -> torch.Tensor:
        """Update the (B, F, h, w) state with one temporal frame's (B, F, h, w) features."""
        return self.rdb(torch.relu(self.fuse(torch.cat([temporal, hidden], dim=1))))


class DeblurBackend(RecurrentBackend):
    """Recurrent deblur back-end: a shared RDBCell per temporal frame, then an RDB.

    Args:
        features: Feature channels.
        growth: Growth of the residual dense blocks.
        num_layers: Dense layers per block.
    """

    def __init__(self, features: int, growth: int, num_layers: int) -> None:
        super().__init__()
        self.cell = RDBCell(features, growth, num_layers)
        self.reconstruct = ResidualDenseBlock(features, growth, num_layers)


class DeblurNet(EnhancementNet):
    """Video deblurring: (B, 3, H, W) blurred frames -> (B, 3, H, W), any H and W.

    Args:
        inputs: 'flow' (ours, DIS-flow), 'depth' (VEFusion) or 'none' (single-frame).
        features: Feature channels (default 32).
        scale: Pixel-unshuffle factor (default 4).
        growth: RDB growth (default 16).
        num_layers: RDB dense layers (default 2: with 3 the node missed its latency budget;
            docs/results.md).
        num_temporal: Temporal frames (default 2).
        temporal_blend: Add the per-pixel blend of the warped frames (default True; used by
            'flow' inputs only, see EnhancementNet).
        blend_gate: 'mask' (default) or 'confidence' switches the blend per pixel (see
            EnhancementNet).
        sharpen: Add the per-pixel unsharp mask at full resolution (see EnhancementNet;
            default False, as the weights trained before it).
    """

    def __init__(self, inputs: str = 'flow', features: int = 32, scale: int = 4,
                 growth: int = 16, num_layers: int = 2, num_temporal: int = 2,
                 temporal_blend: bool = True, blend_gate: str = 'mask',
                 sharpen: bool = False) -> None:
        super().__init__(inputs=inputs, features=features, scale=scale, upscale=1,
                         num_temporal=num_temporal, temporal_blend=temporal_blend,
                         blend_gate=blend_gate, sharpen=sharpen)
        self.backend = DeblurBackend(features, growth, num_layers)
