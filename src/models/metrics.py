"""Evaluation metrics (torchmetrics), every state a sum so DDP / ``merge_state`` give the single-process value.

Phase and depth maps are ``(B, H, W)`` with NaN where no point was made;
fringes ``(B, C, H, W)``; masks ``(B, H, W)`` bool (optional: None = every
pixel). A pixel enters a comparison only where both maps are finite and the
mask is set. Decoding restored fringes into phase/depth maps is
``src.models.decoding``; ``src.models.evaluation.RestorationEvaluator`` wires
decode + metrics for the Lightning modules and the eval scripts. The phase metrics'
stateless forms (one call on whole maps) are ``src.models.functional``.
"""

from __future__ import annotations

import math

import kornia
import torch
from torchmetrics import Metric

from src.models.functional.phase import ACCURATE_TOLERANCE, _aae_update, _coverage_update


def _region(value: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None, name: str) -> torch.Tensor:
    """Pixels where both maps are finite (and ``mask``): ``(B, H, W)`` bool."""
    if value.shape != reference.shape:
        raise ValueError(f"{name}: value {tuple(value.shape)} and reference {tuple(reference.shape)} differ in shape")
    region = torch.isfinite(value) & torch.isfinite(reference)
    if mask is not None:
        if mask.shape != value.shape:
            raise ValueError(f"{name}: mask {tuple(mask.shape)} must match the maps {tuple(value.shape)}")
        region &= mask.bool()
    return region


def _nan() -> torch.Tensor:
    return torch.tensor(float("nan"))


class _SumMetric(Metric):
    """Base: float64 summed states, no cross-batch state dependency."""

    full_state_update = False
    is_differentiable = False

    def _sum_state(self, *names: str) -> None:
        for name in names:
            self.add_state(name, default=torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")


class PhaseAAE(_SumMetric):
    """Average absolute phase error, paper eq. 16: ``sum |Phi - Phi_ref| / P`` over the P valid pixels (rad);
    ``functional.phase_aae`` on whole maps.

    ``average="pixels"`` pools every valid pixel of every image; ``"images"``
    averages the per-image AAE (the paper's per-scene mean; images with no
    valid pixel are skipped).
    """

    higher_is_better = False

    def __init__(self, average: str = "pixels", **kwargs) -> None:
        super().__init__(**kwargs)
        if average not in ("pixels", "images"):
            raise ValueError(f"PhaseAAE: average must be 'pixels' or 'images', got {average!r}")
        self.average = average
        self._sum_state("error_sum", "pixels", "image_aae_sum", "images")

    def update(self, phase: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        per_image_sum, per_image_count = _aae_update(phase, reference, mask, "PhaseAAE")
        self.error_sum += per_image_sum.sum()
        self.pixels += per_image_count.sum()
        has = per_image_count > 0
        self.image_aae_sum += (per_image_sum[has] / per_image_count[has]).sum()
        self.images += has.sum().double()

    def compute(self) -> torch.Tensor:
        if self.average == "images":
            return self.image_aae_sum / self.images if self.images > 0 else _nan()
        return self.error_sum / self.pixels if self.pixels > 0 else _nan()


class Coverage(_SumMetric):
    """Point coverage, paper eq. 17, counted on the reference points (``docs/scan_format.md``).

    Reference points: ``reference`` finite (and ``mask``). ``raw`` = share of
    them where the method made a point (``phase`` finite); ``accurate`` = share
    where it made a point within ``tolerance`` rad (inclusive) of the reference, so a
    hallucinated or wrong-order point does not count (``functional.accurate_coverage``). ``compute`` returns
    ``{"raw": ..., "accurate": ...}`` in [0, 1].
    """

    higher_is_better = True

    def __init__(self, tolerance: float = ACCURATE_TOLERANCE, **kwargs) -> None:
        super().__init__(**kwargs)
        self.tolerance = float(tolerance)
        self._sum_state("reference_points", "made", "accurate")

    def update(self, phase: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        points, made, close = _coverage_update(phase, reference, mask, self.tolerance, "Coverage")
        self.reference_points += points
        self.made += made
        self.accurate += close

    def compute(self) -> dict[str, torch.Tensor]:
        if self.reference_points == 0:
            return {"raw": _nan(), "accurate": _nan()}
        return {"raw": self.made / self.reference_points, "accurate": self.accurate / self.reference_points}


class DepthMAE(_SumMetric):
    """Mean absolute depth error (mm) over foreground pixels where both depth maps exist.

    Missing points are not errors here (they are what ``Coverage`` counts).
    """

    higher_is_better = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._sum_state("error_sum", "pixels")

    def update(self, depth: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        region = _region(depth, reference, mask, "DepthMAE")
        self.error_sum += torch.where(region, (depth.double() - reference.double()).abs(), 0.0).sum()
        self.pixels += region.sum().double()

    def compute(self) -> torch.Tensor:
        return self.error_sum / self.pixels if self.pixels > 0 else _nan()


def _masked_ssim_sums(x: torch.Tensor, y: torch.Tensor, region: torch.Tensor, window_size: int, data_range: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Sum of the Gaussian SSIM map over ``region`` and the pixel count; x, y ``(B, C, H, W)``, region broadcastable."""
    ssim_map = kornia.metrics.ssim(x.double(), y.double(), window_size, max_val=float(data_range), eps=0.0)
    region = region.expand_as(ssim_map)
    return torch.where(region, ssim_map, 0.0).sum(), region.sum().double()


class DepthSSIM(_SumMetric):
    """SSIM of the depth map against the reference over the foreground (paper table 2).

    Per image, both maps are scaled by the reference's range on the region
    (``(d - min) / (max - min)``, region = mask and reference finite); pixels
    outside the region, and holes of the method inside it, are set to 0, so
    missing depth lowers the score. The SSIM map (Gaussian 11x11, sigma 1.5,
    reflect padding, data range 1) is averaged over the region's pixels.
    """

    higher_is_better = True

    def __init__(self, window_size: int = 11, **kwargs) -> None:
        super().__init__(**kwargs)
        self.window_size = window_size
        self._sum_state("ssim_sum", "pixels")

    def update(self, depth: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        if depth.shape != reference.shape:
            raise ValueError(f"DepthSSIM: depth {tuple(depth.shape)} and reference {tuple(reference.shape)} differ in shape")
        region = torch.isfinite(reference)
        if mask is not None:
            region &= mask.bool()
        for d, r, m in zip(depth.double(), reference.double(), region):
            if not m.any():
                continue
            low, high = r[m].min(), r[m].max()
            scale = (high - low).clamp_min(1e-9)
            ref_n = torch.where(m, (r - low) / scale, 0.0)
            pred_n = torch.where(m & torch.isfinite(d), (d - low) / scale, 0.0)
            total, count = _masked_ssim_sums(pred_n[None, None], ref_n[None, None], m[None, None], self.window_size, 1.0)
            self.ssim_sum += total
            self.pixels += count

    def compute(self) -> torch.Tensor:
        return self.ssim_sum / self.pixels if self.pixels > 0 else _nan()


def _check_fringes(name: str, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor | None:
    if pred.shape != target.shape or pred.ndim != 4:
        raise ValueError(f"{name}: pred and target must both be (B, C, H, W), got {tuple(pred.shape)} and {tuple(target.shape)}")
    if mask is None:
        return None
    if mask.shape != (pred.shape[0],) + pred.shape[-2:]:
        raise ValueError(f"{name}: mask must be (B, H, W) = {(pred.shape[0],) + tuple(pred.shape[-2:])}, got {tuple(mask.shape)}")
    return mask.bool()[:, None]


class FringePSNR(_SumMetric):
    """PSNR (dB) of restored fringes, ``10 log10(range^2 / MSE)`` with the MSE pooled over all (masked) pixels and frames."""

    higher_is_better = True

    def __init__(self, data_range: float = 1.0, **kwargs) -> None:
        super().__init__(**kwargs)
        self.data_range = float(data_range)
        self._sum_state("squared_error", "values")

    def update(self, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        region = _check_fringes("FringePSNR", pred, target, mask)
        error = (pred.double() - target.double()) ** 2
        if region is None:
            self.squared_error += error.sum()
            self.values += error.numel()
        else:
            region = region.expand_as(error)
            self.squared_error += torch.where(region, error, 0.0).sum()
            self.values += region.sum().double()

    def compute(self) -> torch.Tensor:
        if self.values == 0:
            return _nan()
        mse = self.squared_error / self.values
        return 10.0 * torch.log10(self.data_range**2 / mse) if mse > 0 else torch.tensor(math.inf, dtype=torch.float64)


class FringeSSIM(_SumMetric):
    """Mean SSIM of restored fringes (Gaussian 11x11, sigma 1.5, reflect padding) over (masked) pixels and frames."""

    higher_is_better = True

    def __init__(self, window_size: int = 11, data_range: float = 1.0, **kwargs) -> None:
        super().__init__(**kwargs)
        self.window_size, self.data_range = window_size, float(data_range)
        self._sum_state("ssim_sum", "values")

    def update(self, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        region = _check_fringes("FringeSSIM", pred, target, mask)
        if region is None:
            region = torch.ones_like(pred[:, :1], dtype=torch.bool)
        total, count = _masked_ssim_sums(pred, target, region, self.window_size, self.data_range)
        self.ssim_sum += total
        self.values += count

    def compute(self) -> torch.Tensor:
        return self.ssim_sum / self.values if self.values > 0 else _nan()
