"""Paired spatial transforms on sample dicts.

A sample is a ``dict[str, Tensor]`` (keys as in docs/CONTRACTS.md). Every
tensor whose last two dims are the image size ``(H, W)`` is *spatial*: the
input frames, the target frames, the phase, depth, masks. A crop or flip must
move all of them together, or the supervision no longer lines up with the
input. Non-spatial entries (``family``, ``index``, ``bracket/times``) pass
through untouched.
"""
from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

Sample = dict[str, Tensor]


def image_size(sample: Mapping[str, Tensor]) -> tuple[int, int]:
    """``(H, W)`` of a sample: from ``truth/mask`` when present, else the
    largest trailing 2-D shape among its tensors."""
    if "truth/mask" in sample:
        return tuple(sample["truth/mask"].shape[-2:])  # type: ignore[return-value]
    shapes = [tuple(v.shape[-2:]) for v in sample.values() if isinstance(v, Tensor) and v.dim() >= 2]
    if not shapes:
        raise ValueError(f"sample has no image tensor (keys: {sorted(sample)})")
    return max(shapes, key=lambda s: s[0] * s[1])  # type: ignore[return-value]


def spatial_keys(sample: Mapping[str, Tensor]) -> list[str]:
    """Keys whose tensors end in the sample's ``(H, W)``."""
    size = image_size(sample)
    return [k for k, v in sample.items() if isinstance(v, Tensor) and v.dim() >= 2 and tuple(v.shape[-2:]) == size]


def crop(sample: Mapping[str, Tensor], top: int, left: int, height: int, width: int) -> Sample:
    """Crop every spatial tensor to ``[top:top+height, left:left+width]`` and
    record ``crop/origin (2,)`` = (top, left) in the uncropped image."""
    H, W = image_size(sample)
    if not (0 <= top and 0 <= left and top + height <= H and left + width <= W):
        raise ValueError(f"crop window {(top, left, height, width)} outside the image {(H, W)}")
    keys = set(spatial_keys(sample))
    out = {k: (v[..., top : top + height, left : left + width] if k in keys else v) for k, v in sample.items()}
    # Where the crop sits in the camera image, for depth on crops (src.models.decoding).
    origin = torch.tensor([top, left], dtype=torch.long)
    out["crop/origin"] = sample["crop/origin"] + origin if "crop/origin" in sample else origin
    return out


def flip(sample: Mapping[str, Tensor], horizontal: bool, vertical: bool) -> Sample:
    """Mirror every spatial tensor. A mirror keeps the per-pixel relation
    ``I_i = A + B cos(phi + 2 pi i / N)`` between frames, phase and target,
    but not the camera geometry: ``crop/flip (2,)`` bool = (horizontal,
    vertical) says so."""
    dims = ([-1] if horizontal else []) + ([-2] if vertical else [])
    keys = set(spatial_keys(sample))
    out = {k: (torch.flip(v, dims) if k in keys and dims else v) for k, v in sample.items()}
    # Recorded on every sample (so batches collate): a mirrored crop no longer
    # matches the rig, and whoever triangulates it must know.
    out["crop/flip"] = torch.tensor([horizontal, vertical])
    return out


class PairedRandomCrop:
    """Random ``size x size`` crop applied to all spatial tensors at once.

    Args:
        size: crop side in pixels; ``None`` keeps the full image.
        center: deterministic centre crop (validation).
    """

    def __init__(self, size: int | None, center: bool = False) -> None:
        self.size = size
        self.center = center

    def __call__(self, sample: Mapping[str, Tensor], generator: torch.Generator | None = None) -> Sample:
        if self.size is None:
            return dict(sample)
        H, W = image_size(sample)
        if self.size > H or self.size > W:
            raise ValueError(f"crop_size={self.size} is larger than the images ({H}x{W}): lower data.crop_size")
        if self.center:
            top, left = (H - self.size) // 2, (W - self.size) // 2
        else:
            top = int(torch.randint(0, H - self.size + 1, (1,), generator=generator))
            left = int(torch.randint(0, W - self.size + 1, (1,), generator=generator))
        return crop(sample, top, left, self.size, self.size)


class PairedRandomFlip:
    """Horizontal and vertical mirror, each with probability ``p``."""

    def __init__(self, p: float = 0.5, horizontal: bool = True, vertical: bool = True) -> None:
        self.p, self.horizontal, self.vertical = p, horizontal, vertical

    def __call__(self, sample: Mapping[str, Tensor], generator: torch.Generator | None = None) -> Sample:
        draws = torch.rand(2, generator=generator)
        return flip(sample, self.horizontal and bool(draws[0] < self.p), self.vertical and bool(draws[1] < self.p))
