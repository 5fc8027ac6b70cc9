"""Gray code: thresholds, bits, fringe orders and the complementary-image correction.

Fringe order ``k = floor(x / period)`` from the Gray code (most significant bit first); with
the complementary image, ``k2 = floor((x + period/2) / period)`` corrects the period edges.
Absolute phase ``Phi = phi + 2*pi*k`` (docs/scan_format.md).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .decode_options import THRESHOLD_MODES
from .intensity import _check_tensor, raw_full_scale, to_intensity
from .phase_shift import TWO_PI, _difference_rows

__all__ = ["absolute_phase", "complementary_order", "fringe_order", "gray_bits", "gray_threshold"]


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
