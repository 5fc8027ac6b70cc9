"""Phase metrics on ``(B, H, W)`` maps with NaN where no point was made: AAE and coverage.

Paper eq. 16 (AAE) and eq. 17 (coverage ``C = P_m / P_b``, counted on the reference points);
accurate coverage counts only the points within ``tolerance`` rad of the reference. The tie
rule is inclusive: an error of exactly ``tolerance`` is accurate (``|Phi - Phi_ref| <=
tolerance``), for every caller (docs/structured_light.md, "Coverage").
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["ACCURATE_TOLERANCE", "accurate_coverage", "accurate_points", "coverage", "phase_aae", "reference_points"]

ACCURATE_TOLERANCE = 0.1  # rad: an accurate point lies within this of the reference phase


def _check_maps(phase: Tensor, reference: Tensor, mask: Tensor | None, name: str) -> None:
    if phase.shape != reference.shape:
        raise ValueError(f"{name}: phase {tuple(phase.shape)} and reference {tuple(reference.shape)} differ in shape")
    if mask is not None and mask.shape != reference.shape:
        raise ValueError(f"{name}: mask {tuple(mask.shape)} must match the maps {tuple(reference.shape)}")


def reference_points(reference: Tensor, mask: Tensor | None = None) -> Tensor:
    """``(B, H, W)`` bool: the points a method is measured on, ``reference`` finite (and ``mask``)."""
    points = torch.isfinite(reference)
    return points if mask is None else points & mask.bool()


def accurate_points(phase: Tensor, reference: Tensor, tolerance: float = ACCURATE_TOLERANCE) -> Tensor:
    """``(B, H, W)`` bool: both maps finite and ``|phase - reference| <= tolerance`` (rad)."""
    return (phase.double() - reference.double()).abs() <= tolerance  # NaN (a missing map) compares False


# ----------------------------------------------------------------------------- AAE (eq. 16)
def _aae_update(phase: Tensor, reference: Tensor, mask: Tensor | None = None, name: str = "phase_aae") -> tuple[Tensor, Tensor]:
    """Per-image ``(error sum, pixel count)``, ``(B,)`` float64 each, over pixels where both maps are finite (and ``mask``)."""
    _check_maps(phase, reference, mask, name)
    region = torch.isfinite(phase) & reference_points(reference, mask)
    error = torch.where(region, (phase.double() - reference.double()).abs(), 0.0)
    return error.flatten(1).sum(1), region.flatten(1).sum(1).double()


def _aae_compute(error_sum: Tensor, pixels: Tensor) -> Tensor:
    return error_sum / pixels if pixels > 0 else torch.tensor(float("nan"), dtype=torch.float64)


def phase_aae(phase: Tensor, reference: Tensor, mask: Tensor | None = None, average: str = "pixels") -> Tensor:
    """Average absolute phase error, eq. 16, rad: ``sum |Phi - Phi_ref| / P`` over the P pixels both maps have.

    ``average="pixels"`` pools every pixel of every image; ``"images"`` averages the per-image
    AAE (images with no pixel are skipped). NaN when there is no pixel.
    """
    if average not in ("pixels", "images"):
        raise ValueError(f"phase_aae: average must be 'pixels' or 'images', got {average!r}")
    per_image_sum, per_image_count = _aae_update(phase, reference, mask)
    if average == "pixels":
        return _aae_compute(per_image_sum.sum(), per_image_count.sum())
    has = per_image_count > 0
    return _aae_compute((per_image_sum[has] / per_image_count[has]).sum(), has.sum().double())


# ----------------------------------------------------------------------------- coverage (eq. 17)
def _coverage_update(phase: Tensor, reference: Tensor, mask: Tensor | None = None,
                     tolerance: float = ACCURATE_TOLERANCE, name: str = "coverage") -> tuple[Tensor, Tensor, Tensor]:
    """``(reference points, made, accurate)`` counts, float64 scalars."""
    _check_maps(phase, reference, mask, name)
    points = reference_points(reference, mask)
    made = points & torch.isfinite(phase)
    close = made & accurate_points(phase, reference, tolerance)
    return points.sum().double(), made.sum().double(), close.sum().double()


def _coverage_compute(points: Tensor, made: Tensor) -> Tensor:
    return made / points if points > 0 else torch.tensor(float("nan"), dtype=torch.float64)


def coverage(phase: Tensor, reference: Tensor, mask: Tensor | None = None) -> Tensor:
    """Coverage, eq. 17: the share of reference points where ``phase`` is finite, in [0, 1] (NaN: no reference point)."""
    points, made, _ = _coverage_update(phase, reference, mask)
    return _coverage_compute(points, made)


def accurate_coverage(phase: Tensor, reference: Tensor, mask: Tensor | None = None,
                      tolerance: float = ACCURATE_TOLERANCE) -> Tensor:
    """The share of reference points where ``phase`` is within ``tolerance`` rad (inclusive) of ``reference``."""
    points, _, close = _coverage_update(phase, reference, mask, tolerance, "accurate_coverage")
    return _coverage_compute(points, close)
