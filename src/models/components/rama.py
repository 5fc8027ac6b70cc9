"""Reflective-aware multi-attention (RAMA) block, paper section 3.2.3."""

from __future__ import annotations

import torch
from torch import nn

from src.models.components.attention import ChannelAttention, SpatialAttention, TransformerBlock


class RAMABlock(nn.Module):
    """Parallel local (SAM + CAM) and global (PVT transformer) paths fused by a 3x3 conv.

    ``F_local = SAM(F) + CAM(F)`` (eq. 8-9), ``F_global = Transformer(F; SRA)``
    (eq. 10), ``F_RAMA = Conv3x3(F_local (+) F_global)`` (eq. 11). We add the
    block input back (``F + BN(F_RAMA)``): the paper's figure does not say, and
    the identity path keeps stacked blocks trainable from the first step.

    Shapes: ``(B, C, H, W) -> (B, C, H, W)``.
    """

    def __init__(self, dim: int, heads: int = 1, sr_ratio: int = 1, mlp_ratio: float = 4.0, reduction: int = 4) -> None:
        super().__init__()
        self.sam = SpatialAttention(dim)
        self.cam = ChannelAttention(dim, reduction)
        self.transformer = TransformerBlock(dim, heads, sr_ratio, mlp_ratio)
        self.fuse = nn.Sequential(nn.Conv2d(2 * dim, dim, 3, padding=1, bias=False), nn.BatchNorm2d(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        local = self.sam(x) + self.cam(x)
        global_ = self.transformer(x)
        return x + self.fuse(torch.cat((local, global_), dim=1))
