"""Attention modules of RAMA: convolutional spatial/channel attention and PVT spatial-reduction attention."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class SpatialAttention(nn.Module):
    """Paper eq. 8, SAM: ``sigmoid(Conv3x3(F)) * F`` with a one-channel map (a weight per pixel, no pooling).

    Shapes: ``(B, C, H, W) -> (B, C, H, W)``.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.conv(x)) * x


class ChannelAttention(nn.Module):
    """Paper eq. 8, CAM: ``sigmoid(MLP(GAP(F))) * F``, MLP ``C -> C/r -> C`` (CBAM/SE style).

    Shapes: ``(B, C, H, W) -> (B, C, H, W)``.
    """

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        hidden = max(channels // reduction, 4)
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weights = torch.sigmoid(self.mlp(x.mean(dim=(2, 3))))
        return weights[:, :, None, None] * x


class SpatialReductionAttention(nn.Module):
    """PVT's SRA: queries from every token, keys/values from a ``sr_ratio``-strided conv + LayerNorm.

    Shapes: tokens ``(B, H*W, C)`` with their ``(H, W)`` -> ``(B, H*W, C)``.
    Requires ``H, W >= sr_ratio`` (the nets pad their input so it holds).
    """

    def __init__(self, dim: int, heads: int = 1, sr_ratio: int = 1) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"SpatialReductionAttention: dim {dim} is not divisible by heads {heads}")
        self.heads, self.sr_ratio = heads, sr_ratio
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        if sr_ratio > 1:
            self.sr = nn.Conv2d(dim, dim, kernel_size=sr_ratio, stride=sr_ratio)
            self.norm = nn.LayerNorm(dim)

    def forward(self, tokens: torch.Tensor, height: int, width: int) -> torch.Tensor:
        batch, count, dim = tokens.shape
        head_dim = dim // self.heads
        q = self.q(tokens).view(batch, count, self.heads, head_dim).transpose(1, 2)
        context = tokens
        if self.sr_ratio > 1:
            grid = tokens.transpose(1, 2).reshape(batch, dim, height, width)
            context = self.norm(self.sr(grid).flatten(2).transpose(1, 2))
        k, v = self.kv(context).view(batch, -1, 2, self.heads, head_dim).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(batch, count, dim))


class TransformerBlock(nn.Module):
    """PVT block, pre-norm: ``x + SRA(LN(x))`` then ``x + MLP(LN(x))`` with a GELU MLP.

    Shapes: ``(B, C, H, W) -> (B, C, H, W)`` (flattens to tokens internally).
    """

    def __init__(self, dim: int, heads: int = 1, sr_ratio: int = 1, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        hidden = int(dim * mlp_ratio)
        self.norm1 = nn.LayerNorm(dim)
        self.attn = SpatialReductionAttention(dim, heads, sr_ratio)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, dim, height, width = x.shape
        tokens = x.flatten(2).transpose(1, 2)
        tokens = tokens + self.attn(self.norm1(tokens), height, width)
        tokens = tokens + self.mlp(self.norm2(tokens))
        return tokens.transpose(1, 2).reshape(batch, dim, height, width)
