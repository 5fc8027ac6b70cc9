"""N-step phase shift: wrapped phase, background and modulation of frame stacks ``(B, N, H, W)``.

Conventions (docs/scan_format.md): ``I_i = A + B*cos(phi + offset + 2*pi*i/N)``, wrapped phase
``phi`` in ``[0, 2*pi)`` with the pattern ``offset`` removed. Wrapped phase, background and
modulation are differentiable (``atan2``/``hypot``).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import torch
from torch import Tensor

from .intensity import _check_frames, _tracks_grad, _work_dtype, raw_full_scale, to_intensity

__all__ = ["background", "modulation", "phase_terms", "valid_mask", "wrapped_phase"]

TWO_PI = 2.0 * math.pi


def _step_weights(steps: int, offset: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    return _step_weights64(steps, float(offset)).to(dtype=dtype, device=device)


@functools.lru_cache(maxsize=64)
def _difference_rows(steps: int, offset: float) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """``((i, j), (k, l))`` when the cos row is exactly ``I_i - I_j`` and the sin row
    ``I_k - I_l`` (N = 4 with offset 0, +-pi/2, pi): signs are then frame comparisons."""
    pairs = []
    for row in _step_weights64(steps, float(offset))[1:].tolist():
        plus = [i for i, v in enumerate(row) if v == 1.0]
        minus = [i for i, v in enumerate(row) if v == -1.0]
        if len(plus) != 1 or len(minus) != 1 or sum(v != 0 for v in row) != 2:
            return None
        pairs.append((plus[0], minus[0]))
    return pairs[0], pairs[1]


@functools.lru_cache(maxsize=64)
def _step_weights64(steps: int, offset: float) -> Tensor:
    """``(3, N)`` rows giving ``[sum I, (N/2) B cos(phi), (N/2) B sin(phi)]`` in one product.

    ``phi`` is the phase with the pattern ``offset`` removed: rotating the (cos, sin) rows by
    ``-offset`` costs nothing per pixel. The rows are computed in float64 and snapped to
    exact 0/+-1 where they are (N = 4, offset 0 or -pi: plain differences ``I0 - I2``), so
    integer frames give exact sums.
    """
    d = torch.arange(steps, dtype=torch.float64) * (TWO_PI / steps)
    cos_row, sin_row = torch.cos(d), -torch.sin(d)  # sum I*cos d = (N/2) B cos(psi), psi = phi + offset
    co, so = math.cos(offset), math.sin(offset)
    w = torch.stack([torch.ones_like(d), co * cos_row + so * sin_row, co * sin_row - so * cos_row])
    return torch.where((w - w.round()).abs() < 1e-12, w.round(), w)


class _Terms(NamedTuple):
    total: Tensor  # sum_i I_i, raw units
    neg_cos: Tensor  # -(N/2) B cos(phi)
    neg_sin: Tensor  # -(N/2) B sin(phi)


def _raw_terms(frames: Tensor, offset: float = 0.0) -> _Terms:
    """One pass over the frames: the three sums every N-step quantity derives from."""
    steps, h, w = frames.shape[-3:]
    dtype = _work_dtype(frames)
    rows = _difference_rows(steps, float(offset))
    if rows is not None and not _tracks_grad(frames):
        return _difference_terms(frames, rows, dtype)
    flat = frames.reshape(-1, steps, h * w).to(dtype)
    sums = torch.matmul(_step_weights(steps, offset, dtype, frames.device), flat)  # (b, 3, h*w)
    # Negate in place so that atan2(-s, -c) + pi lands in [0, 2*pi] without a remainder
    # pass; negation (unlike weights of the other sign) keeps s = +0 -> -0, so an exact
    # phi = 0 (I1 == I3 for N = 4) stays 0 instead of becoming 2*pi.
    sums[:, 1:].neg_()
    sums = sums.reshape(*frames.shape[:-3], 3, h, w)
    return _Terms(sums[..., 0, :, :], sums[..., 1, :, :], sums[..., 2, :, :])


def _difference_terms(frames: Tensor, rows: tuple[tuple[int, int], tuple[int, int]], dtype: torch.dtype) -> _Terms:
    """The sums as plain frame differences (N = 4, offset 0 or a multiple of pi/2): a skinny
    (3, 4) matmul is several times slower on the CPU than these five adds. Same rounding
    as the matmul's exact 0/+-1 weights: integer frames give exact sums."""
    (ci, cj), (sk, sl) = rows
    planes = frames.to(dtype).unbind(-3)
    total = torch.add(planes[0], planes[1])
    for plane in planes[2:]:
        total.add_(plane)
    # Negated, not subtracted the other way round, so that an exact 0 becomes -0 (see _raw_terms).
    return _Terms(total, torch.sub(planes[ci], planes[cj]).neg_(), torch.sub(planes[sk], planes[sl]).neg_())


@functools.lru_cache(maxsize=8)
def _below_two_pi(dtype: torch.dtype) -> float:
    two_pi = torch.tensor(TWO_PI, dtype=dtype)
    return float(torch.nextafter(two_pi, torch.zeros((), dtype=dtype)))


def _wrap(phase: Tensor) -> Tensor:
    """Map to ``[0, 2*pi)``; rounding can land exactly on 2*pi, which means 0."""
    phase = torch.remainder(phase, TWO_PI)
    return phase.masked_fill(phase >= TWO_PI, 0.0)


def _wrapped_from_terms(terms: _Terms, out: Tensor | None = None) -> Tensor:
    # atan2(-s, -c) + pi = atan2(s, c) mod 2*pi, in [0, 2*pi]; a result that rounds onto
    # 2*pi is clamped to the float just below (same angle to within one ulp).
    if _tracks_grad(terms.neg_sin):
        phase = torch.atan2(terms.neg_sin, terms.neg_cos)
        return (phase + math.pi).clamp(max=_below_two_pi(phase.dtype))
    phase = torch.atan2(terms.neg_sin, terms.neg_cos, out=out)
    return phase.add_(math.pi).clamp_(max=_below_two_pi(phase.dtype))


def _modulation_from_terms(terms: _Terms, steps: int, raw_scale: float = 1.0, out: Tensor | None = None) -> Tensor:
    scale = 2.0 / (steps * raw_scale)
    if _tracks_grad(terms.neg_sin):
        return torch.hypot(terms.neg_sin, terms.neg_cos) * scale
    # sqrt(s*s + c*c) in place: half the time of hypot, and the sums are far from overflow.
    mod = torch.mul(terms.neg_sin, terms.neg_sin, out=out)
    return mod.addcmul_(terms.neg_cos, terms.neg_cos).sqrt_().mul_(scale)

# ----------------------------------------------------------------------------- N-step phase shift
def phase_terms(frames: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(A, B cos(phi), B sin(phi))`` per pixel, each ``(B, H, W)``, image units.

    The building block of wrapped phase, background and modulation (and what HDR-style
    networks predict as numerator/denominator).
    """
    _check_frames(frames)
    steps = frames.shape[-3]
    t = _raw_terms(frames)
    scale = 1.0 / raw_full_scale(frames)
    return t.total * (scale / steps), t.neg_cos * (-2 * scale / steps), t.neg_sin * (-2 * scale / steps)


def wrapped_phase(frames: Tensor, offset: float = 0.0) -> Tensor:
    """Wrapped phase ``phi = atan2(-sum I_i sin d_i, sum I_i cos d_i) - offset`` in ``[0, 2*pi)``.

    Args:
        frames: ``(B, N, H, W)`` phase-shift frames, ``N >= 3``, equally spaced shifts.
        offset: the projected pattern's phase at ``x = 0`` (radians), removed here.

    Returns:
        ``(B, H, W)``, dtype float32 for integer input, else the input's.
    """
    _check_frames(frames)
    return _wrapped_from_terms(_raw_terms(frames, offset))


def background(frames: Tensor) -> Tensor:
    """Background intensity ``A = mean_i I_i``, ``(B, H, W)`` in image units."""
    _check_frames(frames)
    steps = frames.shape[-3]
    return to_intensity(frames).sum(dim=-3) / steps


def modulation(frames: Tensor) -> Tensor:
    """Modulation ``B = (2/N) * sqrt(S**2 + C**2)``, ``(B, H, W)`` in image units (0..1)."""
    _check_frames(frames)
    steps = frames.shape[-3]
    return _modulation_from_terms(_raw_terms(frames), steps, raw_full_scale(frames))

def valid_mask(
    modulation: Tensor,
    min_modulation: float = 1.5,
    full_scale: float = 255.0,
    saturated: Tensor | None = None,
) -> Tensor:
    """Pixels worth a measurement: ``B * full_scale >= min_modulation`` and not saturated.

    Args:
        modulation: ``(B, H, W)`` in image units (0..1), as :func:`modulation` returns.
        min_modulation: threshold in grey levels of ``full_scale`` (paper: B = 1.5 of 255).
        full_scale: grey levels of full scale the threshold is expressed in.
        saturated: optional ``(B, H, W)`` bool to exclude.
    """
    valid = torch.isfinite(modulation) & (modulation >= min_modulation / full_scale)
    if saturated is not None:
        valid = valid & ~saturated  # not in place: ONNX export has no in-place `and` (the fringe head calls this)
    return valid
