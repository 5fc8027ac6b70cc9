"""Projected structured-light patterns: N-step phase shift, Gray code, white, black.

Conventions follow ``docs/scan_format.md``:

- phase-shift pattern ``i`` of an ``N``-step sequence at projector coordinate ``x``
  (pixels along the coded axis) is ``0.5 + 0.5 * cos(2*pi*x/period + offset + 2*pi*i/N)``;
- the fringe order is ``k = floor(x / period)`` and Gray bit ``b`` (0 = most
  significant) is bit ``bits-1-b`` of ``k ^ (k >> 1)``; a white stripe is 1;
- the complementary pattern is the least significant bit of the ``(bits+1)``-bit
  Gray code of ``floor(2*x/period)``.

Two flavours of each pattern exist:

- ``*_intensity(x, ...)`` take a projector-coordinate map ``x`` of shape ``(..., H, W)``
  (for instance the projector column seen by every camera pixel) and return the
  pattern value there; this is what a renderer samples. NaN in ``x`` (no projector
  light) gives NaN in the output, so the caller decides what shadow means.
- ``*_pattern(s)(width, height, ...)`` return the projector images themselves; projector
  pixel ``u`` (column for ``axis="x"``, row for ``axis="y"``) sits at ``x = u``
  (pixel centres on integers, OpenCV convention).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from src.utils.numbers import is_int, is_number

__all__ = [
    "check_gray_capacity",
    "phase_shift_intensity",
    "gray_code_intensity",
    "complementary_intensity",
    "phase_shift_patterns",
    "gray_code_patterns",
    "complementary_pattern",
    "white_pattern",
    "black_pattern",
]


def _check_steps(steps: int, name: str = "steps") -> int:
    if not is_int(steps) or steps < 3:
        raise ValueError(f"{name}: an N-step phase shift needs an integer N >= 3, got {steps!r}")
    return steps


def _check_period(period: float) -> float:
    if not (is_number(period) and math.isfinite(period) and period > 0):
        raise ValueError(f"period: expected a finite number of projector pixels > 0, got {period!r}")
    return float(period)


def _check_bits(bits: int) -> int:
    # 30 bits keeps every order inside int32 arithmetic used by the decoder.
    if not (is_int(bits) and 1 <= bits <= 30):
        raise ValueError(f"bits: expected an integer number of Gray-code bits in [1, 30], got {bits!r}")
    return bits


def check_gray_capacity(width: int, period: float, bits: int) -> None:
    """Raise ``ValueError`` unless ``bits`` Gray-code bits label every period across ``width``.

    ``2**bits`` fringe orders cover ``period * 2**bits`` projector pixels, which must be at
    least the coded width (projector pixels along the coded axis).
    """
    _check_period(period)
    _check_bits(bits)
    if not (is_int(width) and width > 0):
        raise ValueError(f"width: expected a positive integer number of projector pixels, got {width!r}")
    if period * 2**bits < width:
        need = max(1, math.ceil(math.log2(width / period)))
        raise ValueError(
            f"gray code: {bits} bits give 2**{bits} = {2**bits} fringe orders of period {period:g} px "
            f"= {period * 2**bits:g} px, fewer than the coded width {width} px; use >= {need} bits "
            f"or a longer period"
        )


def _as_float(x: Tensor, name: str = "x") -> Tensor:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.ndim < 2:
        raise ValueError(f"{name}: expected a projector-coordinate map (..., H, W), got shape {tuple(x.shape)}")
    return x if x.is_floating_point() else x.to(torch.get_default_dtype())


def phase_shift_intensity(x: Tensor, steps: int, period: float, offset: float = 0.0) -> Tensor:
    """Phase-shift pattern values at projector coordinates ``x``.

    Args:
        x: projector coordinate along the coded axis, pixels, ``(..., H, W)``.
        steps: number of phase steps ``N >= 3``.
        period: projector pixels per fringe period.
        offset: pattern phase at ``x = 0``, radians.

    Returns:
        ``(..., N, H, W)`` values in ``[0, 1]`` (NaN where ``x`` is NaN).
    """
    x = _as_float(x)
    _check_steps(steps)
    period = _check_period(period)
    shifts = torch.arange(steps, dtype=x.dtype, device=x.device) * (2 * math.pi / steps) + offset
    phase = x.unsqueeze(-3) * (2 * math.pi / period) + shifts[:, None, None]
    return 0.5 + 0.5 * torch.cos(phase)


def _bit_planes(code: Tensor, n: int) -> Tensor:
    """Bits of integer ``code`` ``(..., H, W)``, most significant first -> ``(..., n, H, W)``."""
    shifts = torch.arange(n - 1, -1, -1, device=code.device, dtype=code.dtype)
    return (code.unsqueeze(-3) >> shifts[:, None, None]) & 1


def _masked(values: Tensor, x: Tensor, dtype: torch.dtype) -> Tensor:
    """Cast 0/1 integer planes to ``dtype`` and put NaN wherever ``x`` is NaN."""
    out = values.to(dtype)
    nan = torch.isnan(x).unsqueeze(-3) if out.ndim > x.ndim else torch.isnan(x)
    return out.masked_fill(nan, float("nan"))


def gray_code_intensity(x: Tensor, bits: int, period: float, inverse: bool = False) -> Tensor:
    """Gray-code pattern values (0/1) at projector coordinates ``x``.

    Args:
        x: projector coordinate along the coded axis, pixels, ``(..., H, W)``; expected in
            ``[0, period * 2**bits)`` (orders outside wrap around modulo ``2**bits``).
        bits: number of Gray-code patterns.
        period: projector pixels per fringe period.
        inverse: return the inverted patterns (``1 - bit``).

    Returns:
        ``(..., bits, H, W)`` float, most significant bit first (NaN where ``x`` is NaN).
    """
    x = _as_float(x)
    _check_bits(bits)
    period = _check_period(period)
    order = torch.floor(torch.nan_to_num(x) / period).to(torch.int64)
    planes = _bit_planes(order ^ (order >> 1), bits)
    if inverse:
        planes = 1 - planes
    return _masked(planes, x, x.dtype)


def complementary_intensity(x: Tensor, bits: int, period: float, inverse: bool = False) -> Tensor:
    """Complementary Gray-code pattern (0/1) at projector coordinates ``x``.

    The least significant bit of the ``(bits+1)``-bit Gray code of ``floor(2*x/period)``:
    a stripe pattern of period ``2*period`` shifted by half a fringe period, which with the
    other bits gives ``k2 = floor((x + period/2) / period)``.

    Returns:
        ``(..., H, W)`` float (NaN where ``x`` is NaN).
    """
    x = _as_float(x)
    _check_bits(bits)
    period = _check_period(period)
    half_order = torch.floor(torch.nan_to_num(x) * (2.0 / period)).to(torch.int64)
    bit = (half_order ^ (half_order >> 1)) & 1
    if inverse:
        bit = 1 - bit
    return _masked(bit, x, x.dtype)


def _projector_coordinates(
    width: int, height: int, axis: str, dtype: torch.dtype, device: torch.device | str | None
) -> Tensor:
    if not all(is_int(v) and v > 0 for v in (width, height)):
        raise ValueError(f"width/height: expected positive integers, got {width!r} x {height!r}")
    if axis == "x":
        return torch.arange(width, dtype=dtype, device=device).expand(height, width)
    if axis == "y":
        return torch.arange(height, dtype=dtype, device=device)[:, None].expand(height, width)
    raise ValueError(f"axis: expected 'x' or 'y', got {axis!r}")


def _coded_width(width: int, height: int, axis: str) -> int:
    return width if axis == "x" else height


def phase_shift_patterns(
    width: int,
    height: int,
    steps: int,
    period: float,
    offset: float = 0.0,
    axis: str = "x",
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Projector images of an N-step phase shift, ``(N, height, width)`` in ``[0, 1]``."""
    x = _projector_coordinates(width, height, axis, torch.float64, device)
    return phase_shift_intensity(x, steps, period, offset).to(dtype)


def gray_code_patterns(
    width: int,
    height: int,
    bits: int,
    period: float,
    axis: str = "x",
    inverse: bool = False,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Projector images of the Gray code, ``(bits, height, width)`` 0/1, MSB first.

    Raises ``ValueError`` when ``period * 2**bits`` is shorter than the coded axis.
    """
    check_gray_capacity(_coded_width(width, height, axis), period, bits)
    x = _projector_coordinates(width, height, axis, torch.float64, device)
    return gray_code_intensity(x, bits, period, inverse).to(dtype)


def complementary_pattern(
    width: int,
    height: int,
    bits: int,
    period: float,
    axis: str = "x",
    inverse: bool = False,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Projector image of the complementary Gray-code bit, ``(height, width)`` 0/1."""
    check_gray_capacity(_coded_width(width, height, axis), period, bits)
    x = _projector_coordinates(width, height, axis, torch.float64, device)
    return complementary_intensity(x, bits, period, inverse).to(dtype)


def white_pattern(
    width: int, height: int, *, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
) -> Tensor:
    """Projector fully on, ``(height, width)`` ones."""
    _projector_coordinates(width, height, "x", dtype, device)
    return torch.ones(height, width, dtype=dtype, device=device)


def black_pattern(
    width: int, height: int, *, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
) -> Tensor:
    """Projector off, ``(height, width)`` zeros."""
    _projector_coordinates(width, height, "x", dtype, device)
    return torch.zeros(height, width, dtype=dtype, device=device)
