"""Plain U-Net: the restoration baseline, the pix2pix generator and MGAF's foreground segmenter."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from src.models.components.blocks import ConvBNAct, RestorationOutput, check_fringe, pad_to_multiple

UNET_OUTPUTS = ("residual", "sigmoid", "logits")


class DoubleConv(nn.Sequential):
    """Two ``Conv3x3 -> BN -> ReLU``: ``(B, Cin, H, W) -> (B, Cout, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int, dropout: float = 0.0) -> None:
        layers: list[nn.Module] = [ConvBNAct(in_channels, out_channels), ConvBNAct(out_channels, out_channels)]
        if dropout > 0:
            layers.append(nn.Dropout2d(dropout))
        super().__init__(*layers)


class UNet(nn.Module):
    """U-Net (max-pool down, bilinear up, concatenated skips).

    ``forward(fringe (B, C, H, W), phase=None) -> (B, out_channels, H, W)``;
    ``output="residual" | "sigmoid"`` give a fringe in [0, 1] (see
    ``RestorationOutput``), ``"logits"`` raw scores (the segmenter). It takes
    no phase: ``phase_input`` is always ``"never"``.

    Args:
        channels: input channels (frames, or stacked images for the segmenter).
        out_channels: output channels; None = ``channels``.
        widths: channels per level, the first at full resolution.
        dropout: Dropout2d in the two deepest decoder levels (pix2pix's noise source).
    """

    phase_input = "never"

    def __init__(
        self,
        channels: int = 1,
        out_channels: int | None = None,
        widths: Sequence[int] = (16, 32, 64, 128),
        output: str = "residual",
        dropout: float = 0.0,
        saturation_level: float = 254.0 / 255.0,
    ) -> None:
        super().__init__()
        if output not in UNET_OUTPUTS:
            raise ValueError(f"UNet: output must be one of {UNET_OUTPUTS}, got {output!r}")
        widths = list(widths)
        self.channels, self.out_channels = channels, out_channels or channels
        if output == "residual" and self.out_channels != channels:
            raise ValueError(f"UNet: output='residual' needs out_channels == channels, got {self.out_channels} vs {channels}")
        self.output_mode = output
        self.multiple = 2 ** (len(widths) - 1)
        self.encoder = nn.ModuleList([DoubleConv(channels, widths[0])])
        self.encoder.extend(DoubleConv(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.decoder = nn.ModuleList()
        for level in reversed(range(len(widths) - 1)):
            deep = level >= len(widths) - 3
            self.decoder.append(DoubleConv(widths[level + 1] + widths[level], widths[level], dropout if deep else 0.0))
        if output == "logits":
            self.head = nn.Conv2d(widths[0], self.out_channels, 1)
        else:
            self.head = RestorationOutput(widths[0], self.out_channels, output, saturation_level)

    def forward(self, fringe: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        check_fringe("UNet", fringe, self.channels)
        if phase is not None:
            raise ValueError("UNet: takes no phase input (phase_input='never'), got a phase tensor")
        x, (height, width) = pad_to_multiple(fringe, self.multiple)
        skips = []
        y = x
        for index, block in enumerate(self.encoder):
            y = block(y if index == 0 else F.max_pool2d(y, 2))
            skips.append(y)
        y = skips.pop()
        for block in self.decoder:
            skip = skips.pop()
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = block(torch.cat((y, skip), dim=1))
        out = self.head(y) if self.output_mode == "logits" else self.head(y, x)
        return out[..., :height, :width]
