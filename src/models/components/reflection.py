"""Reflection-aware enhancement: where the capture is clipped or too dark, trust deep context over skips.

The decoder of MA-FusionNet (paper section 3.2.4) has "skip connections ...
along with a reflection-aware enhancement mechanism". The paper gives no
formula; ours is a gated skip: an encoder skip carries what the camera saw,
which inside a saturated plateau is the clipped plateau itself, so the decoder
should lean on the upsampled deep features there and on the skip elsewhere.
The gate sees the skip, the upsampled decoder features and the reflection map
(fraction of saturated / underexposed input pixels in each cell of that scale),
and the reflection map is also handed to the decoder convolution so it knows
where it must inpaint rather than refine.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

REFLECTION_CHANNELS = 2


def reflection_map(fringe: torch.Tensor, saturation_level: float = 254.0 / 255.0, dark_level: float = 4.0 / 255.0) -> torch.Tensor:
    """Per-pixel map of unusable input: channel 0 saturated, channel 1 underexposed (any frame).

    Shapes: ``(B, C, H, W) -> (B, 2, H, W)`` float in {0, 1}.
    """
    saturated = (fringe >= saturation_level).any(dim=1, keepdim=True)
    dark = (fringe <= dark_level).any(dim=1, keepdim=True)
    return torch.cat((saturated, dark), dim=1).to(fringe.dtype)


def pool_reflection(reflection: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Area fraction of each map in cells of the target ``size``: ``(B, 2, H, W) -> (B, 2, h, w)``."""
    if reflection.shape[-2:] == size:
        return reflection
    return F.adaptive_avg_pool2d(reflection, size)


class ReflectionGate(nn.Module):
    """``skip * sigmoid(Conv1x1(skip, up, R))``: one weight per pixel, biased open at initialisation.

    A per-pixel (not per-channel) gate: the question it answers is "is the
    capture trustworthy here", which is a property of the pixel; it also keeps
    the full-resolution level cheap.

    Shapes: skip ``(B, Cs, h, w)``, up ``(B, Cu, h, w)``, reflection ``(B, 2, h, w)`` -> ``(B, Cs, h, w)``.
    """

    def __init__(self, skip_channels: int, up_channels: int) -> None:
        super().__init__()
        self.gate = nn.Conv2d(skip_channels + up_channels + REFLECTION_CHANNELS, 1, 1)
        # Start mostly open (sigmoid(2) = 0.88): early training behaves like a plain U-Net skip.
        nn.init.constant_(self.gate.bias, 2.0)

    def forward(self, skip: torch.Tensor, up: torch.Tensor, reflection: torch.Tensor) -> torch.Tensor:
        return skip * torch.sigmoid(self.gate(torch.cat((skip, up, reflection), dim=1)))
