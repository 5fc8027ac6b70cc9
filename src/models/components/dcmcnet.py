"""DcMcNet-style baseline (Song et al., paper ref. [19]): deformable convs and multi-scale branches, no attention.

Our reading of "deformable convolution-based multi-scale network": a U-Net
whose encoder and decoder blocks are multi-scale residual blocks with three
parallel branches (a modulated deformable 3x3, a 3x3 at dilation 2 and one at
dilation 4) fused by a 1x1 conv. No attention, no transformer, no phase input.
Same residual output as MA-FusionNet, so the comparison is about the body.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from src.models.components.blocks import ConvBNAct, RestorationOutput, check_fringe, pad_to_multiple
from src.models.components.deform import DeformableConv2d


class MultiScaleDeformBlock(nn.Module):
    """``x + BN(Conv1x1([DCN3x3(x), Conv3x3_d2(x), Conv3x3_d4(x)]))``: ``(B, C, H, W) -> (B, C, H, W)``."""

    def __init__(self, channels: int, dilations: Sequence[int] = (2, 4), dc_impl: str = "auto") -> None:
        super().__init__()
        branch = max(channels // 2, 4)
        self.deform = nn.Sequential(DeformableConv2d(channels, branch, bias=False, impl=dc_impl), nn.BatchNorm2d(branch), nn.ReLU(inplace=True))
        self.dilated = nn.ModuleList(ConvBNAct(channels, branch, dilation=d) for d in dilations)
        self.fuse = nn.Sequential(nn.Conv2d(branch * (1 + len(dilations)), channels, 1, bias=False), nn.BatchNorm2d(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        branches = [self.deform(x)] + [conv(x) for conv in self.dilated]
        return F.relu(x + self.fuse(torch.cat(branches, dim=1)))


class DcMcNet(nn.Module):
    """``forward(fringe (B, C, H, W), phase=None) -> (B, C, H, W)`` in [0, 1].

    Args:
        channels: frames per call (1 or N).
        widths: channels per level, the first at full resolution.
        blocks: multi-scale blocks per encoder level (levels >= 1; level 0 is a plain stem for speed).
        dilations: dilations of the non-deformable branches.
        output: ``residual | sigmoid`` (see ``RestorationOutput``).
    """

    phase_input = "never"

    def __init__(
        self,
        channels: int = 1,
        widths: Sequence[int] = (16, 32, 64, 128, 256),
        blocks: int = 2,
        dilations: Sequence[int] = (2, 4),
        output: str = "residual",
        dc_impl: str = "auto",
        saturation_level: float = 254.0 / 255.0,
    ) -> None:
        super().__init__()
        widths = list(widths)
        self.channels = channels
        self.multiple = 2 ** (len(widths) - 1)
        self.stem = nn.Sequential(ConvBNAct(channels, widths[0]), ConvBNAct(widths[0], widths[0]))
        self.down = nn.ModuleList()
        for a, b in zip(widths[:-1], widths[1:]):
            body = [MultiScaleDeformBlock(b, dilations, dc_impl) for _ in range(blocks)]
            self.down.append(nn.Sequential(ConvBNAct(a, b, stride=2), *body))
        self.up = nn.ModuleList()
        for level in reversed(range(len(widths) - 1)):
            fuse = ConvBNAct(widths[level + 1] + widths[level], widths[level])
            body = [MultiScaleDeformBlock(widths[level], dilations, dc_impl)] if level > 0 else []
            self.up.append(nn.Sequential(fuse, *body))
        self.output = RestorationOutput(widths[0], channels, output, saturation_level)

    def forward(self, fringe: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        check_fringe("DcMcNet", fringe, self.channels)
        if phase is not None:
            raise ValueError("DcMcNet: takes no phase input (phase_input='never'), got a phase tensor")
        x, (height, width) = pad_to_multiple(fringe, self.multiple)
        skips = [self.stem(x)]
        for stage in self.down:
            skips.append(stage(skips[-1]))
        y = skips.pop()
        for stage in self.up:
            skip = skips.pop()
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = stage(torch.cat((y, skip), dim=1))
        return self.output(y, x)[..., :height, :width]
