"""pix2pix PatchGAN discriminator (Isola et al. 2017), conditioned on the captured fringe."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class PatchDiscriminator(nn.Module):
    """``forward(condition (B, C, H, W), fringe (B, C, H, W)) -> logits (B, 1, h, w)``, one per receptive-field patch.

    ``Conv4x4 s2`` stack with LeakyReLU(0.2) and BatchNorm after the first
    layer, a stride-1 layer, then a 1-channel conv: with ``widths=(64, 128,
    256, 512)`` this is the 70x70 PatchGAN.
    """

    def __init__(self, channels: int = 1, widths: Sequence[int] = (64, 128, 256, 512)) -> None:
        super().__init__()
        widths = list(widths)
        self.channels = channels
        layers: list[nn.Module] = [nn.Conv2d(2 * channels, widths[0], 4, 2, 1), nn.LeakyReLU(0.2, inplace=True)]
        for index, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
            stride = 1 if index == len(widths) - 2 else 2
            layers += [nn.Conv2d(a, b, 4, stride, 1, bias=False), nn.BatchNorm2d(b), nn.LeakyReLU(0.2, inplace=True)]
        layers.append(nn.Conv2d(widths[-1], 1, 4, 1, 1))
        self.body = nn.Sequential(*layers)

    def forward(self, condition: torch.Tensor, fringe: torch.Tensor) -> torch.Tensor:
        if condition.shape != fringe.shape or condition.shape[1] != self.channels:
            raise ValueError(
                f"PatchDiscriminator: condition and fringe must both be (B, {self.channels}, H, W), "
                f"got {tuple(condition.shape)} and {tuple(fringe.shape)}"
            )
        return self.body(torch.cat((condition, fringe), dim=1))
