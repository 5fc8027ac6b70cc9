"""Convolution building blocks and the bounded residual output shared by the restoration nets."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from src.models.components.fringe_space import (
    filter_harmonic,
    from_harmonic,
    gate_by_amplitude,
    ideal_fringes,
    ideal_harmonic,
    project_to_fringes,
)
from src.structured_light.decode import phase_usable


class ConvBNAct(nn.Sequential):
    """``Conv(k) -> BatchNorm -> ReLU``; ``(B, Cin, H, W) -> (B, Cout, H / stride, W / stride)``.

    BatchNorm (not GroupNorm/InstanceNorm) because in eval mode it is a fixed
    per-channel affine map, so tiled inference gives the same value at a pixel
    whatever tile it falls in.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1, dilation: int = 1, act: bool = True) -> None:
        padding = dilation * (kernel_size - 1) // 2
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, out_channels, kernel_size, stride, padding, dilation=dilation, bias=False),
            nn.BatchNorm2d(out_channels),
        ]
        if act:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class ConvBlock(nn.Module):
    """Plain residual block ``x + BN(Conv(ReLU(BN(Conv(x)))))`` then ReLU: the ``use_rama=false`` stand-in.

    Shapes: ``(B, C, H, W) -> (B, C, H, W)``.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(ConvBNAct(channels, channels), ConvBNAct(channels, channels, act=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.body(x))


def clamp_unit(x: torch.Tensor) -> torch.Tensor:
    """Clamp to [0, 1] with a straight-through gradient in training.

    A hard clamp has zero gradient wherever ``x`` is out of range, so a saturated
    pixel predicted above 1 could never be pulled down; the straight-through form
    keeps the clamped value but passes the gradient as if unclamped.
    """
    clamped = x.clamp(0.0, 1.0)
    if not torch.is_grad_enabled() or not x.requires_grad:
        return clamped
    return x + (clamped - x).detach()


class RestorationOutput(nn.Module):
    """Turn the decoder's last features into a fringe in [0, 1].

    ``mode="residual"``: ``clamp(base + delta)`` where ``base`` is the input
    fringe where it is valid and ``fill`` (mid-grey, the mean of a [0, 1]
    fringe) where it is saturated; the head is zero-initialised, so an untrained
    net returns its input outside the saturated pixels and learning starts from
    the identity. ``mode="sigmoid"``: ``sigmoid(head)``, no shortcut.
    ``mode="fringe"``: ideal fringes (``components.fringe_space``): ``base`` is the
    capture's own phase at the ideal amplitude where it is usable (flat where
    clipped), the head's correction is added and the sum projected onto an
    exact N-step sinusoid.

    ``kernel_size`` K > 0 (fringe mode only): the base is first filtered with a
    K x K kernel per pixel that the net predicts (softmax weights over the
    neighbours' unit phasors, a kernel-prediction network as in burst
    denoising), so at low modulation the net averages the capture's phase over
    the neighbours it judges to share it instead of regressing the correction.
    The kernel starts near the identity (centre logit ``identity_logit``: 94 %
    of a 5 x 5 kernel's weight on the centre), so an untrained head returns
    about the capture's phase. ``compensation``: the neighbours are first rotated by the local phase
    ramp measured on the capture (``fringe_space.compensate_phase_ramp``), so on smooth surfaces they
    all carry the centre's phase and the kernel may average across the fringes as well as along them.

    Shapes: features ``(B, F, H, W)``, fringe ``(B, C, H, W)`` -> ``(B, C, H, W)``.
    """

    MODES = ("residual", "sigmoid", "fringe")

    def __init__(self, in_channels: int, channels: int, mode: str = "residual", saturation_level: float = 254.0 / 255.0, fill: float = 0.5,
                 confidence_floor: float = 0.0, kernel_size: int = 0, identity_logit: float = 6.0,
                 compensation: bool = False) -> None:
        super().__init__()
        if mode not in self.MODES:
            raise ValueError(f"RestorationOutput: mode must be one of {self.MODES}, got {mode!r}")
        if not 0.0 <= confidence_floor < 1.0:
            raise ValueError(f"RestorationOutput: confidence_floor must be in [0, 1), got {confidence_floor}")
        self.mode, self.saturation_level, self.fill = mode, saturation_level, fill
        self.confidence_floor = float(confidence_floor)
        if mode == "fringe" and channels < 3:
            raise ValueError(f"RestorationOutput: mode 'fringe' needs a whole N-step stack per call (channels >= 3), got {channels}; "
                             "set the model's frames to N")
        if kernel_size and (mode != "fringe" or kernel_size < 3 or kernel_size % 2 == 0):
            raise ValueError(f"RestorationOutput: kernel_size must be 0 or an odd size >= 3 with mode 'fringe', got {kernel_size} ({mode!r})")
        self.head = nn.Conv2d(in_channels, channels, 3, padding=1)
        if mode in ("residual", "fringe"):
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)
        self.kernel_size = int(kernel_size)
        self.compensation = bool(compensation)
        self.kernel_head = nn.Conv2d(in_channels, self.kernel_size**2, 3, padding=1) if self.kernel_size else None
        if self.kernel_head is not None:
            nn.init.zeros_(self.kernel_head.weight)
            with torch.no_grad():
                self.kernel_head.bias.zero_()
                self.kernel_head.bias[self.kernel_size**2 // 2] = identity_logit

    def _fringe_base(self, features: torch.Tensor, fringe: torch.Tensor) -> torch.Tensor:
        """The capture's usable phase as ideal fringes ``(B, N, H, W)``, kernel-filtered when ``kernel_size``."""
        usable = phase_usable(fringe, saturation_level=self.saturation_level)
        if self.kernel_head is None:
            return ideal_fringes(fringe, usable)
        weights = torch.softmax(self.kernel_head(features), dim=1)
        # Not scaled back to the ideal amplitude: neighbours that disagree shrink the sum, and that is the
        # base's confidence (what the eval gate reads).
        return from_harmonic(*filter_harmonic(*ideal_harmonic(fringe, usable), weights, self.compensation), fringe.shape[1])

    def forward(self, features: torch.Tensor, fringe: torch.Tensor) -> torch.Tensor:
        delta = self.head(features)
        if self.mode == "sigmoid":
            return torch.sigmoid(delta)
        if self.mode == "fringe":
            restored = project_to_fringes(self._fringe_base(features, fringe) + delta)
            if self.confidence_floor > 0 and not self.training:
                restored = gate_by_amplitude(restored, self.confidence_floor)
            return clamp_unit(restored)
        base = torch.where(fringe >= self.saturation_level, torch.full_like(fringe, self.fill), fringe)
        return clamp_unit(base + delta)


def pad_to_multiple(x: torch.Tensor, multiple: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """Replicate-pad ``(B, C, H, W)`` on the bottom/right to multiples of ``multiple``; returns the original size."""
    height, width = x.shape[-2:]
    pad_h, pad_w = (-height) % multiple, (-width) % multiple
    if pad_h or pad_w:
        x = F.pad(x, (0, pad_w, 0, pad_h), mode="replicate")
    return x, (height, width)


def check_fringe(name: str, fringe: torch.Tensor, channels: int) -> None:
    """Raise a clear error unless ``fringe`` is ``(B, channels, H, W)`` floating point."""
    if fringe.ndim != 4 or fringe.shape[1] != channels or not fringe.is_floating_point():
        raise ValueError(
            f"{name}: expected a float fringe tensor (B, {channels}, H, W), got {tuple(fringe.shape)} {fringe.dtype}"
        )
