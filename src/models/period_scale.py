"""Camera fringe period of a restoration net: what it was trained on, and bringing a scan there.

A net restores fringes at the camera period (pixels per fringe period) it was trained on:
a 3x3 or 7x7 neighbourhood spans a very different fraction of a fringe on another rig.
The training run records the range of camera periods its training crops had
(``camera_period_range``, stored as ``hyper_parameters.camera_period``); at inference
a scan whose measured period lies outside that range is resampled so that its period
becomes the trained median (``zoom_for``), restored, and resampled back to the camera
size (``resample``, anti-aliased when shrinking).

Do no harm (``reliable_pixels``, ``keep_reliable``): where the capture already carries
its phase well (no frame clipped, modulation well above the noise) the restored frames
are the captured ones, so classic decoding of those pixels is unchanged by the network
and by the resampling alike.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from src.structured_light.decode import modulation, saturation_aware_fit, saturation_mask
from src.structured_light.fringe_period import PeriodOptions, tile_periods

RANGE_KEY = "camera_period"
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


def zoom_for(period: float, trained: PeriodRange) -> float:
    """Scale factor (new size / old size) that brings a scan of camera ``period`` into ``trained``:
    1 inside the range, else the factor that makes its period the trained median."""
    return 1.0 if trained.contains(period) else trained.median / float(period)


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


def reliable_pixels(frames: Tensor, min_modulation: float, saturation_level: float = 254.0 / 255.0,
                    full_scale: float = 255.0, fit_clipped: bool = False) -> Tensor:
    """``(N, H, W)`` frames in [0, 1] -> ``(H, W)`` bool: no frame at or above ``saturation_level`` and
    modulation ``>= min_modulation`` grey levels of ``full_scale``: pixels classic decoding serves well.

    ``fit_clipped``: also the clipped pixels that the saturation-aware fit serves (>= 3 unclipped frames,
    fitted modulation ``>= min_modulation``), for a decode that fits them (``DecodeOptions.saturated='fit'``).
    """
    batch = frames[None]
    clipped = saturation_mask(batch, saturation_level)[0]
    keep = (modulation(batch)[0] * full_scale >= float(min_modulation)) & ~clipped
    if fit_clipped and frames.shape[0] > 3:  # 3-step: a clipped pixel has < 3 frames left, nothing to fit
        fit = saturation_aware_fit(batch, saturation_level)
        fitted = (fit.n_used[0] >= 3) & (fit.modulation[0] * full_scale >= float(min_modulation))  # NaN: False
        keep = keep | (clipped & fitted)
    return keep


def keep_reliable(captured: Tensor, restored: Tensor, min_modulation: float | None,
                  saturation_level: float = 254.0 / 255.0, fit_clipped: bool = False) -> Tensor:
    """``(N, H, W)`` restored frames with the ``captured`` ones put back on ``reliable_pixels``
    (none when ``min_modulation`` is None)."""
    if min_modulation is None:
        return restored
    keep = reliable_pixels(captured, min_modulation, saturation_level, fit_clipped=fit_clipped)
    return torch.where(keep[None], captured, restored)
