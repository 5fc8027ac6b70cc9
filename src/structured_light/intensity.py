"""Input handling shared by the decoders: tensor checks, integer full scale, image units.

Intensities are float in ``[0, 1]`` or integer images (``uint8`` read as ``value / 255``,
``uint16``/``int16``/``int32`` as ``value / 65535``); integer input is decoded in float32
without first rescaling every frame.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["raw_full_scale", "to_intensity"]

_INT_FULL_SCALE = {torch.uint8: 255.0, torch.int16: 65535.0, torch.int32: 65535.0, torch.bool: 1.0}
if hasattr(torch, "uint16"):
    _INT_FULL_SCALE[torch.uint16] = 65535.0


def _check_tensor(t: Tensor, name: str, min_ndim: int, layout: str) -> Tensor:
    if not isinstance(t, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor {layout}, got {type(t).__name__}")
    if t.ndim < min_ndim:
        raise ValueError(f"{name}: expected {layout}, got shape {tuple(t.shape)}")
    if not t.is_floating_point() and t.dtype not in _INT_FULL_SCALE:
        raise TypeError(f"{name}: expected float or uint8/uint16/int16/int32 intensities, got {t.dtype}")
    return t


def _check_frames(frames: Tensor, name: str = "frames") -> Tensor:
    _check_tensor(frames, name, 3, "phase-shift frames (B, N, H, W)")
    if frames.shape[-3] < 3:
        raise ValueError(
            f"{name}: an N-step phase shift needs N >= 3 frames along dim -3 of (B, N, H, W), "
            f"got shape {tuple(frames.shape)}"
        )
    return frames


def raw_full_scale(t: Tensor) -> float:
    """Value of full scale in ``t``'s own units: 255 for uint8, 65535 for 16-bit, 1 for float."""
    return 1.0 if t.is_floating_point() else _INT_FULL_SCALE[t.dtype]


def _work_dtype(t: Tensor) -> torch.dtype:
    return t.dtype if t.is_floating_point() else torch.float32


def to_intensity(t: Tensor) -> Tensor:
    """Float intensities in ``[0, 1]`` of full scale (float input is returned as is)."""
    if t.is_floating_point():
        return t
    return t.to(torch.float32) / raw_full_scale(t)


def _tracks_grad(t: Tensor) -> bool:
    return t.requires_grad and torch.is_grad_enabled()


def _integer_level(level: float, frames: Tensor) -> int:
    """First integer grey level of ``frames`` at or above ``level`` (image units):
    ``I / full >= level  <=>  I >= ceil(level * full)``; the epsilon absorbs 254/255*255
    evaluating to 254.00000000000003."""
    return math.ceil(level * raw_full_scale(frames) - 1e-6)


def _stack_dims(t: Tensor, like: Tensor, name: str) -> Tensor:
    """Accept one map ``(B, H, W)`` or a one-image stack ``(B, 1, H, W)`` next to ``like``."""
    if not isinstance(t, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if t.ndim == like.ndim - 1:
        t = t.unsqueeze(-3)
    if t.shape != like.shape[:-3] + (1,) + like.shape[-2:]:
        raise ValueError(
            f"{name}: expected shape (..., H, W) or (..., 1, H, W) matching {tuple(like.shape)}, "
            f"got {tuple(t.shape)}"
        )
    return t
