"""Training losses: fringe restoration (paper eq. 12-15), segmentation (BCE + Dice)."""

from __future__ import annotations

import kornia
import torch
import torch.nn.functional as F
from torch import nn


def _weighted_mean(values: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``(B, C, H, W)`` values with optional ``(B, 1, H, W)`` pixel weights."""
    if weight is None:
        return values.mean()
    weight = weight.expand_as(values)
    return (values * weight).sum() / weight.sum().clamp_min(1e-12)


class FringeLoss(nn.Module):
    """``L = mse * MSE + ssim * (1 - SSIM) + grad * gradient-L1`` (paper eq. 12-15), optional NPR weighting.

    - MSE: eq. 13.
    - ``1 - SSIM``: eq. 14, Gaussian 11x11 window (sigma 1.5), from
      ``kornia.losses.ssim_loss`` which returns ``(1 - SSIM) / 2``, hence x 2.
    - gradient-L1: eq. 15, ``|dx - dx_gt| + |dy - dy_gt|`` of
      ``kornia.filters.spatial_gradient`` (normalised Sobel).
    - ``npr_weight``: every term is a weighted pixel mean with weight
      ``1 + npr_weight * npr``, so the saturated / non-phase regions, a small
      share of the pixels but the whole point of the network, count more.

    Shapes: pred, target ``(B, C, H, W)``; npr ``(B, H, W)`` or ``(B, 1, H, W)`` bool/float, optional.
    ``forward`` returns the scalar total; ``terms`` the weighted parts by name.
    """

    def __init__(self, mse: float = 1.0, ssim: float = 1.0, grad: float = 1.0, npr_weight: float = 0.0, window_size: int = 11) -> None:
        super().__init__()
        if min(mse, ssim, grad, npr_weight) < 0:
            raise ValueError(f"FringeLoss: weights must be >= 0, got mse={mse} ssim={ssim} grad={grad} npr_weight={npr_weight}")
        self.weights = {"mse": float(mse), "ssim": float(ssim), "grad": float(grad)}
        self.npr_weight, self.window_size = float(npr_weight), window_size

    def _pixel_weight(self, npr: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor | None:
        if npr is None or self.npr_weight == 0:
            return None
        if npr.ndim == 3:
            npr = npr.unsqueeze(1)
        if npr.shape[0] != like.shape[0] or npr.shape[1] != 1 or npr.shape[-2:] != like.shape[-2:]:
            raise ValueError(f"FringeLoss: npr must be (B, H, W) matching {tuple(like.shape)}, got {tuple(npr.shape)}")
        return 1.0 + self.npr_weight * npr.to(like.dtype)

    def terms(self, pred: torch.Tensor, target: torch.Tensor, npr: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        if pred.shape != target.shape or pred.ndim != 4:
            raise ValueError(f"FringeLoss: pred and target must both be (B, C, H, W), got {tuple(pred.shape)} and {tuple(target.shape)}")
        weight = self._pixel_weight(npr, pred)
        out: dict[str, torch.Tensor] = {}
        if self.weights["mse"]:
            out["mse"] = self.weights["mse"] * _weighted_mean((pred - target) ** 2, weight)
        if self.weights["ssim"]:
            dissim = 2.0 * kornia.losses.ssim_loss(pred, target, self.window_size, reduction="none")
            out["ssim"] = self.weights["ssim"] * _weighted_mean(dissim, weight)
        if self.weights["grad"]:
            diff = kornia.filters.spatial_gradient(pred) - kornia.filters.spatial_gradient(target)  # (B, C, 2, H, W)
            out["grad"] = self.weights["grad"] * _weighted_mean(diff.abs().sum(dim=2), weight)
        return out

    def forward(self, pred: torch.Tensor, target: torch.Tensor, npr: torch.Tensor | None = None) -> torch.Tensor:
        terms = self.terms(pred, target, npr)
        if not terms:
            raise ValueError("FringeLoss: all weights are zero")
        return torch.stack(list(terms.values())).sum()


class SegmentationLoss(nn.Module):
    """``bce * BCEWithLogits + dice * (1 - soft Dice)`` for the binary foreground mask.

    Shapes: logits ``(B, 1, H, W)``, target ``(B, H, W)`` or ``(B, 1, H, W)`` in {0, 1}.
    Dice is computed per image (smoothing 1) and averaged, so a small object counts as much as a large one.
    """

    def __init__(self, bce: float = 1.0, dice: float = 1.0, smooth: float = 1.0) -> None:
        super().__init__()
        self.bce, self.dice, self.smooth = float(bce), float(dice), float(smooth)

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if target.ndim == 3:
            target = target.unsqueeze(1)
        if logits.shape != target.shape or logits.shape[1] != 1:
            raise ValueError(f"SegmentationLoss: logits (B, 1, H, W) and target must match, got {tuple(logits.shape)} and {tuple(target.shape)}")
        target = target.to(logits.dtype)
        loss = logits.new_zeros(())
        if self.bce:
            loss = loss + self.bce * F.binary_cross_entropy_with_logits(logits, target)
        if self.dice:
            prob = torch.sigmoid(logits).flatten(1)
            flat = target.flatten(1)
            dice = (2 * (prob * flat).sum(1) + self.smooth) / (prob.sum(1) + flat.sum(1) + self.smooth)
            loss = loss + self.dice * (1 - dice).mean()
        return loss
