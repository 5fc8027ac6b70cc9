"""Fringe period in camera pixels, measured from a capture's own wrapped phase.

A restoration net sees fringes at the period they have on the camera, which
depends on the rig (projector period, magnification, sensor size), not on the
projector period a scan file states. It is measured here as

    period = 2 pi / |grad phi|      (camera pixels per fringe period)

with ``grad phi`` the wrapped phase's finite differences taken modulo 2 pi,
robustly: the median over reliable pixels (unsaturated, modulation well above
the noise, the neighbours used reliable too), over the whole image or per tile.

The differences are taken over a stride ``k`` (``wrap(phi[x + k] - phi[x]) / k``)
so that at long periods the phase noise does not dominate a one-pixel step: a
first pass with ``k = 1`` gives a rough period ``P``, the second uses
``k = max(1, floor(P / 4))``, which stays below the half-period where the wrapped
difference would alias.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .decode import modulation, saturation_mask, wrapped_phase

TWO_PI = 2.0 * math.pi


class PeriodError(ValueError):
    """The capture has too few reliable fringe pixels to measure its period."""


@dataclass(frozen=True)
class PeriodOptions:
    """Which pixels count as reliable, and how many a measurement needs.

    ``min_modulation``: grey levels of 8 bit (``full_scale``) a pixel's modulation must reach;
    ``saturation_level``: a pixel with any frame at or above it (image units) is left out;
    ``min_pixels``: fewest reliable pixels (per image or per tile) for a median.
    """

    min_modulation: float = 8.0
    saturation_level: float = 254.0 / 255.0
    full_scale: float = 255.0
    min_pixels: int = 64


def reliable_fringe_pixels(frames: Tensor, options: PeriodOptions = PeriodOptions()) -> Tensor:
    """``(B, N, H, W)`` phase-shift frames -> ``(B, H, W)`` bool: unsaturated, modulation >= ``options.min_modulation``."""
    strong = modulation(frames) * options.full_scale >= options.min_modulation
    return strong & ~saturation_mask(frames, options.saturation_level)


def _wrap(d: Tensor) -> Tensor:
    """Differences of wrapped phase -> ``[-pi, pi)``."""
    return torch.remainder(d + math.pi, TWO_PI) - math.pi


def phase_gradient(phase: Tensor, reliable: Tensor, stride: int = 1) -> tuple[Tensor, Tensor]:
    """``(B, H, W)`` wrapped phase and reliability -> (``|grad phi|`` rad/px ``(B, H-k, W-k)``, its validity).

    Forward differences over ``stride`` pixels along x and y, each wrapped, divided by the stride;
    valid where the pixel and both of its stride neighbours are reliable.
    """
    k = int(stride)
    if k < 1:
        raise ValueError(f"phase_gradient: stride must be >= 1, got {stride}")
    p, r = phase[..., :-k, :-k], reliable[..., :-k, :-k]
    dx = _wrap(phase[..., :-k, k:] - p) / k
    dy = _wrap(phase[..., k:, :-k] - p) / k
    valid = r & reliable[..., :-k, k:] & reliable[..., k:, :-k]
    return torch.sqrt(dx * dx + dy * dy), valid


def _median_period(grad: Tensor, valid: Tensor, min_pixels: int) -> Tensor:
    """``(..., M)`` gradient magnitudes and validity -> ``(...)`` period ``2 pi / median|grad|``, NaN when too few."""
    g = torch.where(valid & (grad > 0), grad, torch.full_like(grad, float("nan")))
    median = torch.nanmedian(g, dim=-1).values
    period = TWO_PI / median
    enough = valid.sum(-1) >= min_pixels
    return torch.where(enough & torch.isfinite(period), period, torch.full_like(period, float("nan")))


def _strided_period(phase: Tensor, reliable: Tensor, stride: int, min_pixels: int) -> Tensor:
    grad, valid = phase_gradient(phase, reliable, stride)
    return _median_period(grad.flatten(-2), valid.flatten(-2), min_pixels)


def _refine_stride(rough: float) -> int:
    return max(1, int(math.floor(rough / 4.0))) if math.isfinite(rough) else 1


def fringe_period(frames: Tensor, options: PeriodOptions = PeriodOptions(), offset: float = 0.0) -> Tensor:
    """Median fringe period in camera pixels of each capture.

    Args:
        frames: ``(B, N, H, W)`` N-step phase-shift frames, ``N >= 3`` (any dtype ``decode`` takes).
        options: reliable-pixel rule (``PeriodOptions``).
        offset: the sequence's phase offset (does not change the gradient; accepted for symmetry with decode).

    Returns:
        ``(B,)`` float32 periods, NaN for a capture with fewer than ``options.min_pixels`` reliable pixels.
    """
    phase = wrapped_phase(frames, offset).float()
    reliable = reliable_fringe_pixels(frames, options)
    rough = _strided_period(phase, reliable, 1, options.min_pixels)
    out = torch.empty_like(rough)
    for b, p in enumerate(rough.tolist()):
        out[b] = _strided_period(phase[b:b + 1], reliable[b:b + 1], _refine_stride(p), options.min_pixels)[0] \
            if math.isfinite(p) else float("nan")
    return out


def tile_periods(frames: Tensor, tile: int, options: PeriodOptions = PeriodOptions()) -> Tensor:
    """Median fringe period per ``tile x tile`` block (camera pixels).

    Args:
        frames: ``(B, N, H, W)`` phase-shift frames.
        tile: block side in pixels (the last row/column of blocks may be smaller and is dropped when
            it has fewer than ``options.min_pixels`` reliable pixels, like any other block).

    Returns:
        ``(B, ceil(H / tile), ceil(W / tile))`` float32, NaN where a block cannot be measured.
    """
    if tile < 4:
        raise ValueError(f"tile_periods: tile must be >= 4 px, got {tile}")
    phase = wrapped_phase(frames, 0.0).float()
    reliable = reliable_fringe_pixels(frames, options)
    whole = fringe_period(frames, options)
    b, h, w = phase.shape
    ny, nx = math.ceil(h / tile), math.ceil(w / tile)
    out = torch.full((b, ny, nx), float("nan"))
    for i in range(b):
        k = _refine_stride(float(whole[i]))
        grad, valid = phase_gradient(phase[i:i + 1], reliable[i:i + 1], k)
        for ty in range(ny):
            for tx in range(nx):
                block = (slice(None), slice(ty * tile, (ty + 1) * tile), slice(tx * tile, (tx + 1) * tile))
                g, v = grad[block].flatten(-2), valid[block].flatten(-2)
                if v.numel():
                    out[i, ty, tx] = _median_period(g, v, options.min_pixels)[0]
    return out


class FringePeriod:
    """``FringePeriod(options)(frames (B, N, H, W)) -> (B,)`` periods; ``.tiles(frames, tile)`` per block.

    Raises ``PeriodError`` (naming ``name``) where ``strict`` and a capture cannot be measured.
    """

    def __init__(self, options: PeriodOptions = PeriodOptions(), strict: bool = True) -> None:
        self.options, self.strict = options, strict

    def __call__(self, frames: Tensor, name: str = "frames") -> Tensor:
        period = fringe_period(frames, self.options)
        if self.strict and not torch.isfinite(period).all():
            lit = int(reliable_fringe_pixels(frames, self.options).sum())
            raise PeriodError(f"{name}: cannot measure the fringe period: {lit} pixels have modulation >= "
                              f"{self.options.min_modulation:g} grey levels and no clipped frame (need >= "
                              f"{self.options.min_pixels} with reliable neighbours); is it a phase-shift capture?")
        return period

    def tiles(self, frames: Tensor, tile: int) -> Tensor:
        return tile_periods(frames, tile, self.options)


__all__ = ["FringePeriod", "PeriodError", "PeriodOptions", "fringe_period", "phase_gradient",
           "reliable_fringe_pixels", "tile_periods"]
