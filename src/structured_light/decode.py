"""Decoding of phase-shift + Gray-code captures on batched torch tensors.

All functions take frame stacks ``(B, N, H, W)`` (any leading batch shape works, also
none) on any device. Intensities are float in ``[0, 1]`` or integer images (``uint8``
read as ``value / 255``, ``uint16``/``int16``/``int32`` as ``value / 65535``); integer input
is decoded in float32 without first rescaling every frame, which is what makes a
2-megapixel scan decode in tens of milliseconds on a CPU.

Conventions (``docs/scan_format.md``): ``I_i = A + B*cos(phi + 2*pi*i/N)``, wrapped
phase ``phi`` in ``[0, 2*pi)`` with the pattern ``offset`` removed, absolute phase
``Phi = phi + 2*pi*k`` with ``k = floor(x / period)`` from the Gray code, so that
``Phi = 2*pi*x/period``. Wrapped phase, background and modulation are differentiable
(``atan2``/``hypot``); fringe orders and masks are not (they are integers/booleans), but
``absolute_phase`` passes the gradient of the wrapped phase through.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from src.utils.kernels import KERNELS, Buffer, Dim, Float, Floats, Int, Threads

from .patterns import check_gray_capacity

__all__ = [
    "DecodeResult",
    "SaturationAwareFit",
    "absolute_phase",
    "background",
    "complementary_order",
    "decode_sequence",
    "fringe_order",
    "gray_bits",
    "gray_threshold",
    "modulation",
    "native_available",
    "phase_terms",
    "phase_usable",
    "saturation_aware_fit",
    "saturation_aware_phase",
    "saturation_mask",
    "set_native_decode",
    "valid_mask",
    "wrapped_phase",
]

TWO_PI = 2.0 * math.pi
# DecodeResult.order: int32 holds any Gray code the format allows (<= 30 bits) at half the
# memory traffic of int64, and the decoder is memory-bound.
ORDER_DTYPE = torch.int32
THRESHOLD_MODES = ("auto", "inverse", "white_black", "background")
_INT_FULL_SCALE = {torch.uint8: 255.0, torch.int16: 65535.0, torch.int32: 65535.0, torch.bool: 1.0}
if hasattr(torch, "uint16"):
    _INT_FULL_SCALE[torch.uint16] = 65535.0


# ----------------------------------------------------------------------------- input handling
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


def _tracks_grad(t: Tensor) -> bool:
    return t.requires_grad and torch.is_grad_enabled()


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


def _integer_level(level: float, frames: Tensor) -> int:
    """First integer grey level of ``frames`` at or above ``level`` (image units):
    ``I / full >= level  <=>  I >= ceil(level * full)``; the epsilon absorbs 254/255*255
    evaluating to 254.00000000000003."""
    return math.ceil(level * raw_full_scale(frames) - 1e-6)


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


# ----------------------------------------------------------------------------- Gray code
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


def _resolve_mode(
    mode: str, inverse: Tensor | None, white: Tensor | None, black: Tensor | None, has_background: bool = True
) -> str:
    if mode not in THRESHOLD_MODES:
        raise ValueError(f"gray threshold mode: expected one of {THRESHOLD_MODES}, got {mode!r}")
    if mode != "auto":
        return mode
    if inverse is not None:
        return "inverse"
    if white is not None and black is not None:
        return "white_black"
    if has_background:
        return "background"
    raise ValueError("gray threshold: give inverse images, white and black, or a background")


def gray_threshold(
    mode: str = "auto",
    inverse: Tensor | None = None,
    white: Tensor | None = None,
    black: Tensor | None = None,
    background: Tensor | None = None,
) -> Tensor:
    """Per-pixel reference the Gray-code images are compared against.

    Modes (``"auto"`` picks the first available, in the order of docs/scan_format.md):

    - ``"inverse"``: the inverse images themselves, ``(B, bits, H, W)``;
    - ``"white_black"``: ``(white + black) / 2``, ``(B, 1, H, W)``;
    - ``"background"``: the background ``A`` of the first phase-shift sequence,
      ``(B, H, W)`` -> ``(B, 1, H, W)``.

    Integer ``white``/``black`` give an integer reference ``floor((white + black) / 2)``,
    which compares exactly like the half-integer mean against integer images.
    """
    mode = _resolve_mode(mode, inverse, white, black, background is not None)
    if mode == "inverse":
        if inverse is None:
            raise ValueError("gray threshold mode 'inverse' needs the `inverse` Gray-code images")
        return _check_tensor(inverse, "inverse", 3, "inverse Gray-code images (B, bits, H, W)")
    if mode == "white_black":
        if white is None or black is None:
            raise ValueError("gray threshold mode 'white_black' needs both `white` and `black` images")
        _check_tensor(white, "white", 2, "white image (B, 1, H, W)")
        _check_tensor(black, "black", 2, "black image (B, 1, H, W)")
        if white.shape != black.shape:
            raise ValueError(f"white/black: shapes differ, {tuple(white.shape)} vs {tuple(black.shape)}")
        if white.dtype == black.dtype and not white.is_floating_point():
            # floor((w + b) / 2) without overflow: (w & b) + ((w ^ b) >> 1).
            return (white & black) + ((white ^ black) >> 1)
        return (to_intensity(white) + to_intensity(black)) * 0.5
    if background is None:
        raise ValueError("gray threshold mode 'background' needs the phase-shift `background` map")
    return _check_tensor(background, "background", 2, "background map (B, H, W)").unsqueeze(-3)


def gray_bits(images: Tensor, reference: Tensor) -> Tensor:
    """``images > reference`` per pixel, comparing like with like: ``(B, bits, H, W)`` bool.

    ``reference`` broadcasts against ``images`` (see :func:`gray_threshold`). Integer images
    against a float reference (image units) compare against ``floor(reference * full)``,
    which is exact for integers and avoids converting every image to float.
    NaN in the reference gives 0 bits.
    """
    _check_tensor(images, "images", 3, "Gray-code images (B, bits, H, W)")
    _check_tensor(reference, "reference", 2, "reference broadcastable to (B, bits, H, W)")
    if images.is_floating_point() == reference.is_floating_point() and images.dtype == reference.dtype:
        return images > reference
    if not images.is_floating_point():
        full = raw_full_scale(images)
        ref = reference if reference.is_floating_point() else to_intensity(reference)
        # For integers, I > r  <=>  I >= floor(r) + 1; a first level above full scale
        # (or a NaN reference) means no pixel is above it.
        first = torch.floor(torch.nan_to_num(ref * full, nan=full)) + 1
        bits = images >= first.clamp(0, full).to(images.dtype)
        return bits & (first <= full)
    return images > to_intensity(reference).to(images.dtype)


def _code_dtype(nbits: int) -> torch.dtype:
    # The narrowest integer with room for m + 1 (k2 = (m + 1) >> 1); uint8 ops are cheapest.
    if nbits <= 7:
        return torch.uint8
    return torch.int16 if nbits <= 14 else torch.int32


def _pack_gray(planes: Tensor | list[Tensor]) -> Tensor:
    """MSB-first bool bit planes (``(..., n, H, W)`` or a list of ``(..., H, W)``) -> Gray code."""
    if isinstance(planes, Tensor):
        planes = list(planes.unbind(-3))
    dtype = _code_dtype(len(planes))
    code = planes[0].to(dtype)
    for plane in planes[1:]:
        # bool and uint8 share a layout, so view instead of converting.
        code.bitwise_left_shift_(1).bitwise_or_(plane.view(torch.uint8) if dtype == torch.uint8 else plane.to(dtype))
    return code


def _gray_to_binary(code: Tensor, nbits: int) -> Tensor:
    """Inverse Gray code (in place) by prefix XOR: ``b = g ^ (g >> 1) ^ (g >> 2) ^ ...``."""
    shift = 1
    while shift < nbits:
        code ^= code >> shift
        shift *= 2
    return code


def _phase_regions(wrapped: Tensor, frames: Tensor, offset: float) -> tuple[Tensor, Tensor]:
    """uint8 0/1 masks ``(phi < pi/2, phi > 3*pi/2)``.

    For integer frames whose sums are plain differences (N = 4) these are the signs of
    ``C = I_i - I_j`` and ``S = I_k - I_l``, i.e. integer frame comparisons, which are
    exact and several times cheaper on the CPU than comparing float phases. At the
    quadrant edges themselves (phi = pi/2, 3*pi/2) both orders agree, so the two forms
    are interchangeable.
    """
    rows = None if frames.is_floating_point() else _difference_rows(frames.shape[-3], float(offset))
    if rows is None:
        low = (wrapped < (0.5 * math.pi)).view(torch.uint8)
        return low, (wrapped > (1.5 * math.pi)).view(torch.uint8)
    (ci, cj), (sk, sl) = rows
    cos_positive = (frames[..., ci, :, :] > frames[..., cj, :, :]).view(torch.uint8)
    sin_negative = (frames[..., sk, :, :] < frames[..., sl, :, :]).view(torch.uint8)
    high = cos_positive & sin_negative
    return cos_positive.bitwise_and_(sin_negative ^ 1), high


def _corrected_order(wrapped: Tensor, half_order: Tensor, regions: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """Fringe order from ``m``, the decoded ``(bits+1)``-bit code, as an integer tensor.

    Same rule as :func:`absolute_phase` with ``order2`` (``k = m >> 1``, ``k2 = (m + 1) >> 1``),
    written without ``torch.where`` (slow on CPU): ``k = k2 - c`` with ``c = 1`` where
    ``phi > 3*pi/2`` or, mid-period, where ``m`` is odd (there ``k = k2 - 1``).
    Returns int8 for codes of up to 7 bits (k in [-1, 64]), else ``half_order``'s dtype.
    """
    if regions is None:
        low = (wrapped < (0.5 * math.pi)).view(torch.uint8)
        high = (wrapped > (1.5 * math.pi)).view(torch.uint8)
    else:
        low, high = regions
    if half_order.dtype == torch.uint8:
        correction = (half_order & 1).bitwise_and_(low.bitwise_xor_(1)).bitwise_or_(high)
        order = ((half_order + 1) >> 1).sub_(correction)
        return order.view(torch.int8)  # k2 = 0 with c = 1 wraps to 255, i.e. -1
    correction = (half_order & 1).bitwise_and_(low.bitwise_xor_(1).to(half_order.dtype))
    correction.bitwise_or_(high.to(half_order.dtype))
    return ((half_order + 1) >> 1).sub_(correction)


def _check_bits_tensor(bits: Tensor, name: str = "bits") -> Tensor:
    if not isinstance(bits, Tensor) or bits.dtype != torch.bool or bits.ndim < 3:
        got = tuple(bits.shape) if isinstance(bits, Tensor) else type(bits).__name__
        raise ValueError(f"{name}: expected bool bit planes (B, bits, H, W), got {got}")
    if not 1 <= bits.shape[-3] <= 30:
        raise ValueError(f"{name}: expected 1..30 bit planes along dim -3, got {bits.shape[-3]}")
    return bits


def fringe_order(bits: Tensor) -> Tensor:
    """Fringe order ``k`` from Gray-code bit planes ``(B, bits, H, W)`` (MSB first) -> ``(B, H, W)`` int64."""
    _check_bits_tensor(bits)
    return _gray_to_binary(_pack_gray(bits), bits.shape[-3]).long()


def _orders_with_complementary(bits: Tensor, complementary: Tensor) -> tuple[Tensor, Tensor]:
    """``(k, k2)`` in the code dtype: ``k = m >> 1``, ``k2 = (m + 1) >> 1`` where ``m`` decodes
    the ``(bits+1)``-bit Gray code (the complementary bit is its LSB)."""
    _check_bits_tensor(bits)
    if complementary.dtype != torch.bool or complementary.shape != bits.shape[:-3] + bits.shape[-2:]:
        raise ValueError(
            f"complementary: expected bool (B, H, W) matching bits {tuple(bits.shape)}, "
            f"got {complementary.dtype} {tuple(complementary.shape)}"
        )
    m = _gray_to_binary(_pack_gray([*bits.unbind(-3), complementary]), bits.shape[-3] + 1)
    return m >> 1, (m + 1) >> 1


def complementary_order(bits: Tensor, complementary: Tensor) -> Tensor:
    """``k2 = floor((x + period/2) / period)`` from the Gray bits and the complementary bit.

    Args:
        bits: ``(B, bits, H, W)`` bool, MSB first.
        complementary: ``(B, H, W)`` bool, the complementary pattern's bit.

    Returns:
        ``(B, H, W)`` int64.
    """
    return _orders_with_complementary(bits, complementary)[1].long()


def _select_order(wrapped: Tensor, order: Tensor, order2: Tensor) -> Tensor:
    # Standard complementary scheme: near phi = 0 the true order is k2, near 2*pi it is
    # k2 - 1; mid-period k (which is unreliable only at the period edges) is kept.
    low = wrapped < (0.5 * math.pi)
    high = wrapped > (1.5 * math.pi)
    return torch.where(low, order2, torch.where(high, order2 - 1, order))


def absolute_phase(wrapped: Tensor, order: Tensor, order2: Tensor | None = None) -> Tensor:
    """``Phi = phi + 2*pi*k``, ``(B, H, W)``; gradients flow through ``wrapped``.

    Args:
        wrapped: ``(B, H, W)`` wrapped phase in ``[0, 2*pi)``.
        order: ``(B, H, W)`` integer fringe order ``k`` from the Gray code.
        order2: optional ``(B, H, W)`` ``k2`` from the complementary bit; then ``k2`` is used
            where ``phi < pi/2``, ``k2 - 1`` where ``phi > 3*pi/2`` and ``k`` elsewhere.
    """
    if order2 is not None:
        order = _select_order(wrapped, order, order2)
    return wrapped + order.to(wrapped.dtype) * TWO_PI


# ----------------------------------------------------------------------------- full sequence
@dataclass
class DecodeResult:
    """Everything a scan decodes to; every field is ``(B, H, W)``.

    ``phase``: absolute phase, NaN where not ``valid``. ``wrapped``: wrapped phase in
    ``[0, 2*pi)``. ``order``: fringe order used (after the complementary correction), int32.
    ``modulation``/``background``: image units (0..1). ``saturated``: any phase-shift frame
    at or above the saturation level. ``valid``: modulation above threshold, finite, and
    (plain N-step) not saturated / (saturation-aware) >= 3 usable frames.
    ``n_used``: frames used per pixel by the saturation-aware fit, else ``None``.
    """

    phase: Tensor
    wrapped: Tensor
    order: Tensor
    modulation: Tensor
    background: Tensor
    saturated: Tensor
    valid: Tensor
    period: float
    n_used: Tensor | None = None

    @property
    def projector_x(self) -> Tensor:
        """Projector coordinate along the coded axis, pixels: ``Phi * period / (2*pi)``."""
        return self.phase * (self.period / TWO_PI)


def _complementary_bit(comp: Tensor, mode: str, reference: Tensor, gray: Tensor, inverse: Tensor | None) -> Tensor:
    """``(B, H, W)`` bool: the complementary image above its reference (see ``_complementary_reference``).

    Integer inverse-mode images compare exactly: ``C > sum(G + I) / (2 bits)`` as
    ``2 bits C > sum(G + I)`` in integers, so no float rounding decides a tie.
    """
    if mode == "inverse" and not comp.is_floating_point() and comp.dtype == gray.dtype == inverse.dtype:
        pair_sum = gray.sum(dim=-3, dtype=torch.int32) + inverse.sum(dim=-3, dtype=torch.int32)
        return comp[..., 0, :, :].to(torch.int32).mul_(2 * gray.shape[-3]) > pair_sum
    return gray_bits(comp, _complementary_reference(mode, reference, gray, inverse))[..., 0, :, :]


def _complementary_reference(
    mode: str, reference: Tensor, gray: Tensor, inverse: Tensor | None
) -> Tensor:
    if mode == "inverse":
        # The format has no inverse of the complementary image; every Gray/inverse pair
        # averages to (white + black) / 2 at that pixel, so use their mean.
        pair_sum = to_intensity(gray).sum(dim=-3, keepdim=True) + to_intensity(inverse).sum(dim=-3, keepdim=True)
        return pair_sum / (2 * gray.shape[-3])
    return reference


def decode_sequence(
    ps_frames: Tensor,
    gray: Tensor,
    *,
    period: float,
    offset: float = 0.0,
    inverse: Tensor | None = None,
    complementary: Tensor | None = None,
    white: Tensor | None = None,
    black: Tensor | None = None,
    threshold: str = "auto",
    min_modulation: float = 1.5,
    full_scale: float = 255.0,
    saturation_aware: bool = False,
    saturation_level: float = 254.0 / 255.0,
    coded_width: int | None = None,
    background_frames: Tensor | None = None,
    min_gray_contrast: float = 0.0,
    order_repair: bool = False,
) -> DecodeResult:
    """Decode one phase-shift sequence with its Gray code into absolute phase.

    Args:
        ps_frames: ``(B, N, H, W)`` phase-shift frames, ``N >= 3``.
        gray: ``(B, bits, H, W)`` Gray-code images, most significant bit first.
        period: projector pixels per fringe period (kept on the result for ``projector_x``).
        offset: pattern phase at ``x = 0`` in radians (``-pi`` for crest mid-period rigs).
        inverse: optional ``(B, bits, H, W)`` inverted Gray-code images.
        complementary: optional ``(B, H, W)`` or ``(B, 1, H, W)`` complementary image.
        white, black: optional ``(B, H, W)`` or ``(B, 1, H, W)`` projector on / off images.
        threshold: Gray threshold mode, see :func:`gray_threshold`.
        min_modulation: validity threshold in grey levels of ``full_scale``.
        full_scale: grey levels the threshold is expressed in (255: 8-bit).
        saturation_aware: fit only each pixel's unsaturated frames (needs >= 3 of them).
        saturation_level: frames at or above this (image units) count as saturated.
        coded_width: projector pixels along the coded axis; when given, checks that the
            Gray code has enough bits (:func:`check_gray_capacity`).
        background_frames: phase-shift frames ``(B, N', H, W)`` whose background thresholds
            the Gray code in ``"background"`` mode; docs/scan_format.md says the *first* sequence's,
            so pass it when decoding another one. Default: ``ps_frames``.
        min_gray_contrast: Gray-code reliability limit in grey levels of ``full_scale``: a pixel
            whose weakest bit (complementary included) differs from its reference by less
            is unreliable (both clipped in a highlight, or lost in the dark); 0 = off.
            With inverse images the contrast is ``|pattern - inverse|``, else
            ``|pattern - threshold|`` (half the swing). See ``order_repair``.
        order_repair: with ``min_gray_contrast``, give unreliable pixels the fringe order
            of their reliable neighbours (``order_repair.repair_order``) instead of
            dropping them; pixels no reliable pixel reaches are invalid.
    """
    _check_frames(ps_frames, "ps_frames")
    _check_tensor(gray, "gray", 3, "Gray-code images (B, bits, H, W)")
    lead, (h, w) = ps_frames.shape[:-3], ps_frames.shape[-2:]
    if gray.shape[:-3] != lead or gray.shape[-2:] != (h, w):
        raise ValueError(
            f"gray: expected (B, bits, H, W) matching ps_frames {tuple(ps_frames.shape)}, got {tuple(gray.shape)}"
        )
    if inverse is not None and inverse.shape != gray.shape:
        raise ValueError(f"inverse: expected the shape of gray {tuple(gray.shape)}, got {tuple(inverse.shape)}")
    if coded_width is not None:
        check_gray_capacity(coded_width, period, gray.shape[-3])
    white = None if white is None else _stack_dims(white, gray, "white")
    black = None if black is None else _stack_dims(black, gray, "black")
    comp = None if complementary is None else _stack_dims(complementary, gray, "complementary")
    mode = _resolve_mode(threshold, inverse, white, black)
    if mode == "background" and background_frames is not None:
        _check_frames(background_frames, "background_frames")
        if background_frames.shape[:-3] != lead or background_frames.shape[-2:] != (h, w):
            raise ValueError(
                f"background_frames: expected (B, N', H, W) matching ps_frames {tuple(ps_frames.shape)}, "
                f"got {tuple(background_frames.shape)}"
            )
    else:
        background_frames = None
    inputs = dict(ps=ps_frames, gray=gray, inverse=inverse, comp=comp, white=white, black=black, bg_frames=background_frames)
    options = dict(
        offset=offset, mode=mode, min_modulation=min_modulation, full_scale=full_scale, level=saturation_level
    )
    if min_gray_contrast < 0:
        raise ValueError(f"min_gray_contrast: expected >= 0 grey levels, got {min_gray_contrast}")
    result = _decode_maps(inputs, options, period, saturation_aware)
    if min_gray_contrast > 0:
        result = _gray_reliability(result, inputs, mode, min_gray_contrast / full_scale, order_repair)
    return result


def _decode_maps(inputs: dict, options: dict, period: float, saturation_aware: bool) -> DecodeResult:
    ps_frames = inputs["ps"]
    lead, (h, w) = ps_frames.shape[:-3], ps_frames.shape[-2:]
    if saturation_aware:
        return _decode_block(**inputs, **options, period=period, saturation_aware=True)
    if _native_applies(inputs, options):
        return _native_decode(inputs, options, period)
    grad = any(t is not None and t.requires_grad for t in inputs.values()) and torch.is_grad_enabled()
    rows = max(1, _BLOCK_PIXELS // w)
    if grad or ps_frames.device.type != "cpu" or h <= 2 * rows:
        return _decode_block(**inputs, **options, period=period)
    # CPU: decode row blocks that stay in cache, straight into the full-size outputs; the
    # pipeline is memory-bound and this saves ~25 %.
    dtype = _work_dtype(ps_frames)
    empty = lambda dt: torch.empty((*lead, h, w), dtype=dt)  # noqa: E731
    result = DecodeResult(
        phase=empty(dtype), wrapped=empty(dtype), order=empty(ORDER_DTYPE), modulation=empty(dtype),
        background=empty(dtype), saturated=empty(torch.bool), valid=empty(torch.bool), period=float(period),
    )
    for r in range(0, h, rows):
        block = {k: None if t is None else t[..., r : r + rows, :] for k, t in inputs.items()}
        out = DecodeResult(**{f: getattr(result, f)[..., r : r + rows, :] for f in _MAP_FIELDS}, period=float(period))
        _decode_block(**block, **options, period=period, out=out)
    return result


# ----------------------------------------------------------------------------- compiled CPU path
# The optional compiled decoder (setup.py, ``_decode_kernel.c``); the torch path above is the reference.
_KERNEL = KERNELS.register("decode", f"{__package__}._decode_kernel", "SHINYSCAN_NATIVE_DECODE")
_NATIVE_MODES = {"background": 0, "inverse": 1, "white_black": 2}
_MAX_STEPS, _MAX_BITS = 64, 30  # the kernel's fixed tables (_decode_kernel.c)
_planes = lambda n, optional=False: Buffer(n, torch.uint8, ("N", "S" if n == "ps" else "K", "H", "W"),  # noqa: E731
                                            optional=optional)
_maps = lambda n, dtype: Buffer(n, dtype, ("N", "H", "W"))  # noqa: E731
_DECODE_U8 = _KERNEL.function(
    "decode_u8",
    _planes("ps"), _planes("gray"), _planes("inverse", optional=True),
    *(Buffer(n, torch.uint8, ("N", 1, "H", "W"), optional=True) for n in ("white", "black", "comp")),
    *(_maps(n, torch.float32) for n in ("phase", "wrapped")), _maps("order", ORDER_DTYPE),
    *(_maps(n, torch.float32) for n in ("modulation", "background")), _maps("saturated", torch.bool),
    _maps("valid", torch.bool),
    Dim("N"), Dim("H", "W"), Dim("S"), Dim("K"), Int("mode", 0, 2), Int("difference", 0, 1),
    *(Int(n, 0, 3) for n in ("ci", "cj", "sk", "sl")), Floats("cos_row", "S"), Floats("sin_row", "S"),
    Float("min_modulation"), Int("saturation_level", 0, 256), *(Float(n) for n in (
        "modulation_scale", "modulation_out", "background_scale", "steps_f", "pi", "below_two_pi", "two_pi",
        "quarter", "three_quarters")),
    Threads(),
)


def native_available() -> bool:
    """Whether ``decode_sequence`` uses the compiled CPU decoder for 8-bit scans: built at
    install time (``setup.py``; optional) and not switched off (``set_native_decode(False)``
    or the environment variable ``SHINYSCAN_NATIVE_DECODE=0``)."""
    return _KERNEL.available()


def set_native_decode(enabled: bool) -> bool:
    """Switch the compiled CPU decoder on or off (for comparisons); returns the previous setting."""
    return _KERNEL.set_enabled(enabled)


def _native_applies(inputs: dict, options: dict) -> bool:
    """The compiled decoder covers plain N-step + Gray decoding of uint8 CPU images with the
    threshold taken from the frames, the inverse images or white/black; anything else
    (float or 16-bit images, GPU, another background sequence) takes the torch path."""
    if options["mode"] not in _NATIVE_MODES or inputs["bg_frames"] is not None:
        return False
    needed = [inputs["ps"], inputs["gray"]] + [inputs[k] for k in ("comp", "inverse", "white", "black")]
    return (_KERNEL.accepts(*needed, dtype=torch.uint8) and inputs["ps"].shape[-3] <= _MAX_STEPS
            and inputs["gray"].shape[-3] <= _MAX_BITS)


def _native_decode(inputs: dict, options: dict, period: float) -> DecodeResult:
    """``_decode_block``'s result from the fused C kernel (``_decode_kernel.c``), same layout."""
    ps = inputs["ps"]
    lead, (steps, h, w) = ps.shape[:-3], ps.shape[-3:]
    bits = inputs["gray"].shape[-3]
    mode = options["mode"]
    flat = lambda t, planes: None if t is None else t.reshape(-1, planes, h, w).contiguous()  # noqa: E731
    offset = float(options["offset"])
    rows = _difference_rows(steps, offset)
    weights = _step_weights64(steps, offset)
    level = _integer_level(options["level"], ps)
    empty = lambda dt: torch.empty((*lead, h, w), dtype=dt)  # noqa: E731
    result = DecodeResult(
        phase=empty(torch.float32), wrapped=empty(torch.float32), order=empty(ORDER_DTYPE),
        modulation=empty(torch.float32), background=empty(torch.float32), saturated=empty(torch.bool),
        valid=empty(torch.bool), period=float(period),
    )
    (ci, cj), (sk, sl) = rows if rows is not None else ((0, 0), (0, 0))
    _DECODE_U8(
        ps=flat(ps, steps), gray=flat(inputs["gray"], bits),
        inverse=flat(inputs["inverse"], bits) if mode == "inverse" else None,
        white=flat(inputs["white"], 1) if mode == "white_black" else None,
        black=flat(inputs["black"], 1) if mode == "white_black" else None, comp=flat(inputs["comp"], 1),
        **{f: getattr(result, f).view(-1, h, w) for f in ("phase", "wrapped", "order", "modulation", "background",
                                                          "saturated", "valid")},
        mode=_NATIVE_MODES[mode], difference=int(rows is not None), ci=ci, cj=cj, sk=sk, sl=sl,
        cos_row=weights[1].tolist(), sin_row=weights[2].tolist(),
        min_modulation=options["min_modulation"] * 255.0 / options["full_scale"], saturation_level=min(max(level, 0), 256),
        modulation_scale=2.0 / steps, modulation_out=1.0 / 255.0, background_scale=1.0 / (steps * 255.0),
        steps_f=float(steps), pi=math.pi, below_two_pi=_below_two_pi(torch.float32), two_pi=TWO_PI,
        quarter=0.5 * math.pi, three_quarters=1.5 * math.pi,
    )
    return result


def _gray_reliability(result: DecodeResult, inputs: dict, mode: str, limit: float, repair: bool) -> DecodeResult:
    """Mark pixels with a weak Gray bit unreliable; drop them or repair their order (``order_repair``)."""
    from .order_repair import gray_contrast, repair_order

    gray, inverse, comp = inputs["gray"], inputs["inverse"], inputs["comp"]
    planes = to_intensity(gray)
    if mode == "inverse":
        reference = to_intensity(inverse)
    elif mode == "white_black":
        reference = gray_threshold(mode, white=to_intensity(inputs["white"]), black=to_intensity(inputs["black"]))
    else:
        frames = inputs["bg_frames"] if inputs["bg_frames"] is not None else inputs["ps"]
        reference = to_intensity(frames).mean(dim=-3, keepdim=True)
    contrast = gray_contrast(planes, reference)  # a (B, 1, H, W) threshold broadcasts over the bits
    if comp is not None:
        comp_reference = _complementary_reference(mode, reference, planes, reference if mode == "inverse" else None)
        contrast = torch.minimum(contrast, gray_contrast(to_intensity(comp), comp_reference))
    reliable = contrast >= limit
    if repair:
        phase = repair_order(result.phase, result.wrapped, reliable & result.valid)
        valid = torch.isfinite(phase)
        order = torch.round((phase.nan_to_num(0.0) - result.wrapped) / TWO_PI).to(result.order.dtype)
        result.order = torch.where(valid & ~reliable, order, result.order)
    else:
        valid = result.valid & reliable
        phase = result.phase.masked_fill(~valid, float("nan"))
    result.phase, result.valid = phase, valid
    return result


_BLOCK_PIXELS = 1 << 19  # ~2 MB per float32 map: a block's working set stays in cache
_MAP_FIELDS = ("phase", "wrapped", "order", "modulation", "background", "saturated", "valid")


def _decode_block(
    ps: Tensor,
    gray: Tensor,
    inverse: Tensor | None,
    comp: Tensor | None,
    white: Tensor | None,
    black: Tensor | None,
    bg_frames: Tensor | None,
    *,
    offset: float,
    mode: str,
    min_modulation: float,
    full_scale: float,
    level: float,
    period: float,
    saturation_aware: bool = False,
    out: DecodeResult | None = None,
) -> DecodeResult:
    """The decoder proper, on whole maps or on a row block writing into ``out``'s views."""
    o = (lambda name: None) if out is None else (lambda name: getattr(out, name))  # noqa: E731
    steps = ps.shape[-3]
    raw_scale = raw_full_scale(ps)
    n_used = None
    if saturation_aware:
        fit, terms = _saturation_aware(ps, level, offset)
        wrapped, mod, bg, n_used = fit  # raw units
        bg = bg / raw_scale if raw_scale != 1.0 else bg
    else:
        terms = _raw_terms(ps, offset)
        wrapped = _wrapped_from_terms(terms, out=o("wrapped"))
        mod = _modulation_from_terms(terms, steps, out=o("modulation"))  # raw units until thresholded
        bg = torch.mul(terms.total, 1.0 / (steps * raw_scale), out=o("background"))
    saturated = saturation_mask(ps, level, out=o("saturated"))

    # Gray code. The background threshold is exact in integer units: floor(total / N).
    if mode == "background":
        bg_frames = ps if bg_frames is None else bg_frames
        total = terms.total if bg_frames is ps else bg_frames.sum(dim=-3, dtype=_work_dtype(bg_frames))
        bg_raw = total / bg_frames.shape[-3]
        if not gray.is_floating_point() and gray.dtype == bg_frames.dtype:
            reference = bg_raw.to(gray.dtype).unsqueeze(-3)  # the cast truncates; A >= 0
        else:
            reference = gray_threshold("background", background=bg_raw / raw_full_scale(bg_frames))
    else:
        reference = gray_threshold(mode, inverse=inverse, white=white, black=black)
    bits = gray_bits(gray, reference)
    if comp is not None:
        comp_bit = _complementary_bit(comp, mode, reference, gray, inverse)
        half_order = _gray_to_binary(_pack_gray([*bits.unbind(-3), comp_bit]), bits.shape[-3] + 1)
        regions = None if saturation_aware else _phase_regions(wrapped, ps, offset)
        order = _corrected_order(wrapped, half_order, regions)
    else:
        order = _gray_to_binary(_pack_gray(bits), bits.shape[-3])
    phase = torch.add(wrapped, order.to(wrapped.dtype), alpha=TWO_PI, out=o("phase"))
    order = order.to(ORDER_DTYPE) if out is None else out.order.copy_(order)

    # Threshold in the frames' own units: for integer frames B = 1.5 grey levels is then an
    # exact tie (sqrt(9) / 2), not a rounding accident.
    valid = torch.ge(mod, min_modulation * raw_scale / full_scale, out=o("valid"))
    if ps.is_floating_point():
        valid &= torch.isfinite(mod)
    valid &= (n_used >= 3) if saturation_aware else saturated.logical_not()
    if raw_scale != 1.0:
        mod = mod / raw_scale if _tracks_grad(mod) else mod.mul_(1.0 / raw_scale)
    phase.masked_fill_(valid.logical_not(), float("nan"))
    return DecodeResult(
        phase=phase, wrapped=wrapped, order=order, modulation=mod, background=bg,
        saturated=saturated, valid=valid, period=float(period), n_used=n_used,
    )
