"""4x super-resolution network: shared front-end and a recurrent back-end in the spirit of RBPN.

RBPN (Haris et al., CVPR 2019) keeps a hidden state and, for each neighbouring frame in turn,
computes a single-image projection of the state and a multi-image projection of the
neighbour's features and adds back their projected difference (back-projection of the residual
error). Here the whole recursion runs at the low-resolution input size, and the high-resolution
output is the bicubic upscale of the current frame plus a residual pixel-shuffled by 4.
"""

from sparse_enhance.nets.blocks import conv3x3, EnhancementNet, RecurrentBackend, ResBlock
import torch
from torch import nn
import torch.nn.functional as F


class ProjectionCell(nn.Module):
    """One RBPN-style projection step: h <- sisr(h) + res(misr(temporal) - sisr(h)).

    Args:
        features: Channels of the hidden state and of the temporal features.
    """

    def __init__(self, features: int) -> None:
        super().__init__()
        self.sisr = conv3x3(features, features)
        self.misr = conv3x3(features, features)
        self.res = nn.Sequential(conv3x3(features, features), nn.ReLU(inplace=True),
                                 conv3x3(features, features))

    def forward(self, hidden: torch.Tensor, temporal: torch.Tensor) -> torch.Tensor:
        """Project one temporal frame's (B, F, h, w) features into the (B, F, h, w) state."""
        single = F.relu(self.sisr(hidden))
        multi = F.relu(self.misr(temporal))
        return single + self.res(multi - single)


class SRBackend(RecurrentBackend):
    """Recurrent SR back-end: one shared ProjectionCell per temporal frame, then ResBlocks.

    Args:
        features: Feature channels.
        num_blocks: ResBlocks of the reconstruction (1: the original layout and state keys).
    """

    def __init__(self, features: int, num_blocks: int = 1) -> None:
        super().__init__()
        if num_blocks < 1:
            raise ValueError(f'num_blocks must be >= 1, got {num_blocks}')
        self.cell = ProjectionCell(features)
        self.reconstruct = (ResBlock(features) if num_blocks == 1 else
                            nn.Sequential(*(ResBlock(features) for _ in range(num_blocks))))


class SRNet(EnhancementNet):
    """4x video super-resolution: (B, 3, h, w) LR frames -> (B, 3, 4h, 4w).

    Args:
        inputs: 'flow' (ours, DIS-flow), 'depth' (VEFusion) or 'none' (single-frame).
        features: Feature channels (default 24).
        num_temporal: Temporal frames (default 2).
        num_blocks: ResBlocks after the projections (default 1).
    """

    def __init__(self, inputs: str = 'flow', features: int = 24, num_temporal: int = 2,
                 num_blocks: int = 1) -> None:
        super().__init__(inputs=inputs, features=features, scale=1, upscale=4,
                         num_temporal=num_temporal)
        self.num_blocks = num_blocks
        self.backend = SRBackend(features, num_blocks)
