"""Surface texture of the shiny parts: smooth noise, scratches, machining marks.

All textures live on the scene's height-map grid (plane coordinates), so
they stay attached to the object whatever the camera sees. Random lattices
and scratch end points come from the planner's CPU generator; the maps are
built on the render device.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from . import shapes
from .draw import Draw

__all__ = ["machining_marks", "scratch_map", "value_noise"]


def value_noise(d: Draw, shape: tuple[int, int], cells: tuple[int, ...] = (3, 7, 15), device="cpu",
                channels: int = 1) -> Tensor:
    """Band-limited noise in about [-1, 1], ``(channels, h, w)``: random lattices, bilinearly upsampled.

    ``cells`` are the lattice sizes of the octaves (amplitude halves per
    octave). The octaves are summed on the finest lattice and upsampled to
    the full size once, the one pass over the full-size texture.
    """
    h, w = shape
    fine = cells[-1] + 1
    total = torch.zeros(1, channels, fine, fine)
    weight = 0.0
    for octave, n in enumerate(cells):
        lattice = d.tensor(1, channels, n + 1, n + 1) * 2 - 1
        amp = 0.5**octave
        total += amp * F.interpolate(lattice, size=(fine, fine), mode="bilinear", align_corners=True)
        weight += amp
    lattice = (total / weight).to(device)
    if shapes.KERNEL.accepts(lattice):  # the last pass (the only full-size one) compiled, to float rounding
        out = torch.empty(channels, h, w)
        shapes.UPSAMPLE(lattice=lattice.contiguous(), out=out, gain=1.7, lo=-1.0, hi=1.0)
        return out
    up = F.interpolate(lattice, size=(h, w), mode="bilinear", align_corners=True)[0]
    return (up * 1.7).clamp(-1.0, 1.0)


def scratch_map(d: Draw, shape: tuple[int, int], count: int, device="cpu") -> Tensor:
    """0/1 map of ``count`` straight scratches (one texel wide, random length and direction)."""
    h, w = shape
    out = torch.zeros(h * w, device=device)
    if count == 0:
        return out.view(h, w)
    ends = d.tensor(count, 4)  # x0, y0, angle, length in [0, 1)
    if shapes.KERNEL.accepts(out, ends):  # rasterised in one compiled pass (the same texels up to float rounding)
        shapes.SCRATCHES(out=out.view(h, w), ends=ends.contiguous())
        return out.view(h, w)
    samples = 4 * max(h, w)
    t = torch.linspace(0.0, 1.0, samples)
    x0, y0 = ends[:, 0:1] * (w - 1), ends[:, 1:2] * (h - 1)
    angle = ends[:, 2:3] * math.pi
    length = (0.1 + 0.5 * ends[:, 3:4]) * max(h, w)
    xs = (x0 + torch.cos(angle) * length * t).round().long()
    ys = (y0 + torch.sin(angle) * length * t).round().long()
    ok = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    index = (ys * w + xs)[ok].to(device)
    out[index] = 1.0
    return out.view(h, w)


def machining_marks(field: Tensor, spacing: float, slope: float, texel: float) -> tuple[Tensor, Tensor]:
    """Slope perturbation ``(sx, sy)`` of grooves following the level lines of ``field``.

    The grooves are a sinusoidal relief ``b = A sin(2 pi field / spacing)`` with
    slope amplitude ``slope``; its gradient is taken analytically along the
    numerical gradient direction of ``field`` (``texel`` mm per grid step).
    """
    gy, gx = torch.gradient(field, spacing=texel)
    norm = torch.sqrt(gx * gx + gy * gy).clamp(min=1e-9)
    wave = slope * torch.cos(2 * math.pi * field / spacing)
    return wave * gx / norm, wave * gy / norm
