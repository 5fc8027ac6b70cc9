"""Camera fringe period of a restoration net: what it was trained on, and bringing a scan there.

A net restores fringes at the camera period (pixels per fringe period) it was trained on:
a 3x3 or 7x7 neighbourhood spans a very different fraction of a fringe on another rig.
The training run records the range of camera periods its training crops had
(``camera_period_range``, stored as ``hyper_parameters.camera_period``); at inference
a scan whose measured period lies outside that range is resampled so that its period
reaches the nearer end of the range (``zoom_for``), restored, and resampled back to the camera
size (``resample``, anti-aliased when shrinking; ``shrink_frames`` keeps clipping hard).

What a restoration may change of the pixels classic decoding already serves is
``src.models.do_no_harm``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from src.structured_light.fringe_period import PeriodOptions, tile_periods

RANGE_KEY = "camera_period"
CLIPPED_SHARE = 0.5  # a shrunk sample is clipped where most of its footprint is (shrink_frames)
RANGE_PERCENTILES = (5.0, 95.0)  # tiles at the far tails of the training set are too few to have been learnt


@dataclass(frozen=True)
class PeriodRange:
    """Camera periods (px) a net was trained on: ``low``-``high`` (5th-95th percentile of its
    training tiles), ``median``, and ``tile`` the block side they were measured on."""

    low: float
    high: float
    median: float
    tile: int

    def contains(self, period: float) -> bool:
        return self.low <= period <= self.high

    def as_dict(self) -> dict:
        return {"low": float(self.low), "high": float(self.high), "median": float(self.median), "tile": int(self.tile)}

    @classmethod
    def from_dict(cls, value: Mapping) -> "PeriodRange":
        low, high, median = float(value["low"]), float(value["high"]), float(value["median"])
        if not (0 < low <= median <= high and all(map(math.isfinite, (low, high, median)))):
            raise ValueError(f"camera period range needs 0 < low <= median <= high, got {dict(value)}")
        return cls(low, high, median, int(value.get("tile", 0)))

    def __str__(self) -> str:
        return f"{self.low:.1f}-{self.high:.1f} px (median {self.median:.1f})"


def camera_period_range(pool: Sequence[Mapping[str, Tensor]], key: str, tile: int,
                        options: PeriodOptions = PeriodOptions(), chunk: int = 32) -> PeriodRange:
    """Measure the camera periods of a training pool.

    Args:
        pool: samples with ``key`` -> ``(N, H, W)`` phase-shift frames (the net's input).
        tile: block side (the training crop size): the net learns the period of its crops.

    Returns:
        ``PeriodRange`` over every measurable tile of every sample; ``ValueError`` when none is.
    """
    periods = []
    for start in range(0, len(pool), chunk):
        for sample in [pool[i] for i in range(start, min(start + chunk, len(pool)))]:
            if key not in sample:
                raise KeyError(f"camera_period_range: training sample has no {key!r} (keys: {sorted(sample)[:8]})")
            p = tile_periods(sample[key].float()[None], int(tile), options).flatten()
            periods.append(p[torch.isfinite(p)])
    values = torch.cat(periods) if periods else torch.empty(0)
    if values.numel() == 0:
        raise ValueError(f"camera_period_range: no {tile}-px tile of the {len(pool)} training samples "
                         f"({key}) has enough reliable fringe pixels to measure a period")
    low, high = (float(torch.quantile(values, q / 100.0)) for q in RANGE_PERCENTILES)
    return PeriodRange(low, high, float(values.median()), int(tile))


def zoom_for(period: float, trained: PeriodRange, shrink_to: float | None = None) -> float:
    """Scale factor (new size / old size) that brings a scan of camera ``period`` into ``trained``:
    1 inside the range, else the least resampling that does, to the nearer end of the range. A
    shrunk scan keeps the most camera pixels per fringe the net was trained on (detail lost in
    shrinking is lost for good); an enlarged one gains no detail from a larger zoom, only pixels.
    ``shrink_to``: the period (px, inside ``trained``) a scan of longer fringes is shrunk to instead
    of the range's longest: fewer pixels to restore, at the detail lost."""
    if shrink_to is not None and not trained.contains(shrink_to):
        raise ValueError(f"shrink_to={shrink_to!r}: expected a camera period inside the trained {trained}")
    if trained.contains(period):
        return 1.0
    if period > trained.high:
        return (trained.high if shrink_to is None else float(shrink_to)) / float(period)
    return trained.low / float(period)


def resampled_size(size: tuple[int, int], zoom: float) -> tuple[int, int]:
    return max(1, round(size[0] * zoom)), max(1, round(size[1] * zoom))


def resample(images: Tensor, size: tuple[int, int], mode: str = "bicubic") -> Tensor:
    """``(B, C, H, W)`` -> ``(B, C, *size)``; anti-aliased (the filter widened by the shrink factor)
    when shrinking, so the fringes are low-pass filtered instead of aliased. ``mode="nearest"`` for
    maps that must not be blended (a phase with NaN holes)."""
    if tuple(images.shape[-2:]) == tuple(size):
        return images
    if mode == "nearest":
        return F.interpolate(images, size=size, mode="nearest")
    shrink = size[0] < images.shape[-2] or size[1] < images.shape[-1]
    return F.interpolate(images, size=size, mode=mode, align_corners=False, antialias=shrink)


def shrink_frames(frames: Tensor, size: tuple[int, int], saturation_level: float,
                  clipped_share: float | None = CLIPPED_SHARE) -> Tensor:
    """``(B, N, H, W)`` frames in [0, 1] -> ``resample``d to the smaller ``size``, with clipping kept hard:
    in each frame, a sample whose footprint is clipped (``>= saturation_level``) over more than
    ``clipped_share`` of its area is full scale (1.0). ``None``: a plain ``resample``.

    The anti-aliased filter blends a clipped highlight with its unclipped rim into values below full
    scale that read as fringes; a net trained on captures, where a clipped pixel is full scale,
    would take them for measurements. Footprints: ``adaptive_avg_pool2d``'s boxes."""
    out = resample(frames, size)
    if clipped_share is None or tuple(frames.shape[-2:]) == tuple(size):
        return out
    if size[0] > frames.shape[-2] or size[1] > frames.shape[-1]:
        raise ValueError(f"shrink_frames: size {tuple(size)} is larger than the frames' {tuple(frames.shape[-2:])}")
    share = F.adaptive_avg_pool2d((frames >= saturation_level).to(out.dtype), size)
    return torch.where(share > clipped_share, torch.ones_like(out), out)
