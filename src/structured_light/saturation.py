"""Clipped frames: the saturation mask, the usable-phase mask, and the saturation-aware fit.

A frame at or above the saturation level carries no phase; the saturation-aware fit solves
the N-step least squares on each pixel's unclipped frames instead (>= 3 needed).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .intensity import _check_frames, _check_tensor, _integer_level, _tracks_grad, _work_dtype, raw_full_scale, to_intensity
from .phase_shift import TWO_PI, _modulation_from_terms, _raw_terms, _Terms, _wrap, _wrapped_from_terms, modulation, valid_mask

__all__ = ["SaturationAwareFit", "phase_usable", "saturation_aware_fit", "saturation_aware_phase", "saturation_mask"]


def saturation_mask(frames: Tensor, level: float = 254.0 / 255.0, out: Tensor | None = None) -> Tensor:
    """``(B, H, W)`` bool: any frame at or above ``level`` (image units, i.e. >= 254 of 255)."""
    _check_tensor(frames, "frames", 3, "frames (B, N, H, W)")
    peak = frames.amax(dim=-3)
    if not frames.is_floating_point():
        # Comparing against a tensor takes the vectorised kernel (a scalar operand does not, on the CPU).
        level = _integer_level(level, frames)
        info = torch.iinfo(peak.dtype)
        if level > info.max:  # nothing reaches it
            return torch.ge(peak, info.max, out=out).logical_and_(torch.zeros((), dtype=torch.bool))
        return torch.ge(peak, torch.full_like(peak, max(level, info.min)), out=out)
    return torch.ge(peak, level, out=out)


def phase_usable(
    frames: Tensor,
    min_modulation: float = 1.5,
    saturation_level: float = 254.0 / 255.0,
    underexposure: float = 8.0 / 255.0,
    full_scale: float = 255.0,
) -> Tensor:
    """``(B, H, W)`` bool: pixels whose phase the frames carry. The complement is what MGAF
    calls a non-phase region (paper section 3.1): the modulation is below ``min_modulation``
    grey levels of ``full_scale``, a frame is at or above ``saturation_level``, or the
    brightest frame stays below ``underexposure`` (levels in image units, 0..1).
    """
    _check_frames(frames)
    lit = to_intensity(frames.amax(dim=-3)) >= underexposure
    return valid_mask(modulation(frames), min_modulation, full_scale, saturation_mask(frames, saturation_level)) & lit

# ----------------------------------------------------------------------------- saturation-aware fit
class SaturationAwareFit(NamedTuple):
    """Least-squares N-step fit on each pixel's unsaturated frames (``(B, H, W)`` each).

    ``phase`` (wrapped, offset removed), ``modulation`` and ``background`` are NaN where
    fewer than 3 frames were usable; ``n_used`` counts the frames used (int64).
    """

    phase: Tensor
    modulation: Tensor
    background: Tensor
    n_used: Tensor


def _least_squares_phase(values: Tensor, keep: Tensor, offset: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Closed-form weighted N-step fit of pixels ``values``/``keep`` ``(..., N, P)``.

    Returns ``(phase, modulation, background, ok)``, each ``(..., P)``, in ``values``' units;
    NaN where fewer than 3 frames are kept.
    """
    steps = values.shape[-2]
    d = torch.arange(steps, dtype=torch.float64) * (TWO_PI / steps)
    rows = torch.stack([torch.ones_like(d), torch.cos(d), -torch.sin(d)]).to(dtype=values.dtype, device=values.device)
    # Normal matrix entries sum_i w_i r_a r_b for (a, b) in the upper triangle.
    pairs = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    outer = torch.stack([rows[a] * rows[b] for a, b in pairs])  # (6, N)
    weight = keep.to(values.dtype)
    # (..., 6, P) and (..., 3, P): every per-pixel quantity below is a contiguous row.
    m00, m01, m02, m11, m12, m22 = (outer @ weight).unbind(-2)
    q0, q1, q2 = (rows @ (values * weight)).unbind(-2)
    a00 = m11 * m22 - m12 * m12
    a01 = m02 * m12 - m01 * m22
    a02 = m01 * m12 - m02 * m11
    a11 = m00 * m22 - m02 * m02
    a12 = m01 * m02 - m00 * m12
    a22 = m00 * m11 - m01 * m01
    det = m00 * a00 + m01 * a01 + m02 * a02
    ok = keep.sum(dim=-2) >= 3
    # Keep the unused branch finite so gradients through torch.where stay finite.
    inv_det = 1.0 / torch.where(ok, det, torch.ones_like(det))
    bg = (a00 * q0 + a01 * q1 + a02 * q2) * inv_det
    u = (a01 * q0 + a11 * q1 + a12 * q2) * inv_det
    v = (a02 * q0 + a12 * q1 + a22 * q2) * inv_det
    phase = torch.atan2(v, u)
    if offset:
        phase = phase - offset
    nan = torch.full_like(bg, float("nan"))
    return (
        torch.where(ok, _wrap(phase), nan),
        torch.where(ok, torch.hypot(u, v), nan),
        torch.where(ok, bg, nan),
        ok,
    )


def _saturation_aware(frames: Tensor, level: float, offset: float) -> tuple[SaturationAwareFit, _Terms]:
    """The fit in the frames' raw units, plus the plain N-step sums (for the background)."""
    steps, h, w = frames.shape[-3:]
    keep = ~_frame_saturation(frames, level)  # (..., N, H, W)
    n_used = keep.sum(dim=-3)
    terms = _raw_terms(frames, offset)
    lost = (n_used < steps).reshape(-1, h * w)
    n_lost = int(lost.sum())
    flat = frames.reshape(-1, steps, h * w)
    if n_lost > lost.numel() // 4:
        # Mostly saturated: fitting every pixel beats gathering and scattering the subset.
        fitted = _least_squares_phase(flat.to(_work_dtype(frames)), keep.reshape(-1, steps, h * w), offset)
        phase, mod, bg = (t.reshape(n_used.shape) for t in fitted[:3])
        return SaturationAwareFit(phase, mod, bg, n_used), terms
    phase = _wrapped_from_terms(terms)
    mod = _modulation_from_terms(terms, steps)
    bg = terms.total / steps
    if n_lost:
        # Only pixels that lost frames need the per-pixel 3x3 least squares.
        b_idx, p_idx = lost.nonzero(as_tuple=True)
        values = flat[b_idx, :, p_idx].T.to(_work_dtype(frames))  # (N, M)
        kept = keep.reshape(-1, steps, h * w)[b_idx, :, p_idx].T
        fitted = _least_squares_phase(values, kept, offset)
        outputs = []
        for full, sub in zip((phase, mod, bg), fitted[:3]):
            full = full.reshape(-1, h * w)
            if _tracks_grad(full) or sub.requires_grad:
                full = full.index_put((b_idx, p_idx), sub)
            else:
                full.index_put_((b_idx, p_idx), sub)
            outputs.append(full.reshape(n_used.shape))
        phase, mod, bg = outputs
    return SaturationAwareFit(phase, mod, bg, n_used), terms


def saturation_aware_fit(frames: Tensor, level: float = 254.0 / 255.0, offset: float = 0.0) -> SaturationAwareFit:
    """Fit ``I_i = A + B cos(phi + offset + d_i)`` to the unsaturated frames of every pixel.

    With 0/1 weights ``w_i`` (frame below ``level``) the normal equations are a 3x3 system
    per pixel in ``p = [A, B cos(phi), B sin(phi)]`` with rows ``r_i = [1, cos d_i, -sin d_i]``;
    it is solved in closed form (adjugate), vectorised, differentiable, and only for the
    pixels that lost a frame (the others get the identical plain N-step result). Any 3
    distinct phase steps make it non-singular.
    """
    _check_frames(frames)
    fit, _ = _saturation_aware(frames, level, offset)
    scale = 1.0 / raw_full_scale(frames)
    if scale == 1.0:
        return fit
    return fit._replace(modulation=fit.modulation * scale, background=fit.background * scale)


def saturation_aware_phase(
    frames: Tensor, level: float = 254.0 / 255.0, offset: float = 0.0
) -> tuple[Tensor, Tensor, Tensor]:
    """``(phase, modulation, n_used)`` of :func:`saturation_aware_fit` (needs >= 3 frames)."""
    fit = saturation_aware_fit(frames, level, offset)
    return fit.phase, fit.modulation, fit.n_used


def _frame_saturation(frames: Tensor, level: float) -> Tensor:
    if frames.is_floating_point():
        return frames >= level
    return frames >= _integer_level(level, frames)
