"""What the projector puts on each surface point: every pattern of every sequence, blurred.

The Gray-code and complementary values come from
``src.structured_light.patterns`` (so the twin and the decoder share one
convention); the phase-shift frames are an equivalent faster form, tested
against ``patterns.phase_shift_intensity``. Blur is applied analytically in
projector coordinates: a Gaussian of ``sigma`` projector pixels multiplies a
sinusoid's modulation by ``exp(-2 pi^2 sigma^2 / period^2)`` and turns a
stripe edge at distance ``d`` into ``0.5 + (v - 0.5) erf(d / (sqrt(2) sigma))``.
``sigma`` per camera pixel combines the projector's defocus with the camera
pixel's footprint mapped into projector pixels (``footprint * |grad x_p|``),
so fringes wash out where the surface is so steep that a period spans a pixel.

Frame layout of one twin (``FrameLayout``): ``ps{N}`` for each step count,
then ``gray`` (bits), ``gray_inverse`` (bits), ``complementary``, ``white``,
``black``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from src.structured_light.patterns import complementary_intensity, gray_code_intensity

__all__ = ["FrameLayout", "blur_contrast", "blur_sigma", "frame_descriptors", "fringe_phasor", "pattern_stack",
           "phase_shift_stack", "stripe_edge_distance"]


@dataclass(frozen=True)
class FrameLayout:
    """Names and frame counts of one twin's captures, in buffer order."""

    steps: tuple[int, ...]
    bits: int

    @property
    def entries(self) -> list[tuple[str, int]]:
        return [(f"ps{n}", n) for n in self.steps] + [
            ("gray", self.bits), ("gray_inverse", self.bits), ("complementary", 1), ("white", 1), ("black", 1)]

    @property
    def frames(self) -> int:
        return sum(n for _, n in self.entries)

    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for name, n in self.entries:
            out[name] = slice(start, start + n)
            start += n
        return out


def _grad_magnitude(x: Tensor) -> Tensor:
    """Per-pixel ``|grad x|`` with the smaller one-sided difference per axis (``(B, H, W)``).

    The smaller of the forward and backward difference ignores depth edges,
    where the projector coordinate jumps between two surfaces.
    """
    inf = torch.tensor(float("inf"), device=x.device, dtype=x.dtype)

    def one_axis(dim: int) -> Tensor:
        diff = torch.diff(x, dim=dim).abs().nan_to_num(nan=float("inf"))
        pad_shape = list(diff.shape)
        pad_shape[dim] = 1
        pad = inf.expand(pad_shape)
        forward = torch.cat([diff, pad], dim=dim)
        backward = torch.cat([pad, diff], dim=dim)
        g = torch.minimum(forward, backward)
        return torch.where(torch.isfinite(g), g, torch.zeros_like(g))

    gu, gv = one_axis(-1), one_axis(-2)
    return torch.sqrt(gu * gu + gv * gv)


def blur_sigma(x_proj: Tensor, defocus: float, footprint: float) -> Tensor:
    """Blur ``sigma (B, H, W)`` in projector pixels at each camera pixel (see module docstring)."""
    g = _grad_magnitude(x_proj)
    return torch.sqrt(defocus**2 + (footprint * g) ** 2)


def stripe_edge_distance(x: Tensor, half_width: float) -> Tensor:
    """Distance from ``x`` to the nearest edge of stripes of width ``2 * half_width`` edged at odd multiples of ``half_width``."""
    r = torch.remainder(x / half_width - 1.0, 2.0)
    return torch.minimum(r, 2.0 - r) * half_width


def _soften(sharp: Tensor, distance: Tensor, sigma: Tensor) -> Tensor:
    return 0.5 + (sharp - 0.5) * torch.erf(distance / (math.sqrt(2.0) * sigma.clamp(min=1e-6)))


def phase_shift_stack(x: Tensor, contrast: Tensor, steps: tuple[int, ...], period: float, offset: float = 0.0) -> Tensor:
    """All phase-shift frames of all step counts at once, ``(B, sum(steps), H, W)``.

    Equal to ``patterns.phase_shift_intensity`` per sequence with the
    modulation scaled by ``contrast (B, H, W)`` (tests check it), but built
    from one cosine and one sine per pixel by the angle-addition formula: the
    per-frame cosines were the costliest part of the pattern stage.
    """
    c, s = fringe_phasor(x, contrast, period, offset)
    cos_d, sin_d = _shift_terms(steps, x.dtype)
    cos_d, sin_d = cos_d.to(x.device).view(-1, 1, 1), sin_d.to(x.device).view(-1, 1, 1)
    return torch.addcmul(torch.addcmul(torch.full_like(cos_d, 0.5), c.unsqueeze(-3), cos_d), s.unsqueeze(-3), -sin_d)


def fringe_phasor(x: Tensor, contrast: Tensor, period: float, offset: float = 0.0) -> tuple[Tensor, Tensor]:
    """``(c, s) = contrast / 2 * (cos, sin)(2 pi x / period + offset)``, ``(B, H, W)`` each: a phase-shift
    frame of shift ``delta`` is ``0.5 + c cos(delta) - s sin(delta)``."""
    ratio = x / period
    theta = (ratio - torch.floor(ratio)) * (2 * math.pi) + offset  # reduce the argument first: float32
    return 0.5 * contrast * torch.cos(theta), 0.5 * contrast * torch.sin(theta)


def blur_contrast(sigma: Tensor, period: float) -> Tensor:
    """How much of a sinusoid of ``period`` survives a Gaussian blur of ``sigma`` projector pixels."""
    return torch.exp(-2 * math.pi**2 * (sigma / period) ** 2)


def _shift_terms(steps: tuple[int, ...], dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """``(cos delta, sin delta)`` of every frame of every step count, in ``dtype``."""
    delta = torch.cat([torch.arange(n, dtype=torch.float64) * (2 * math.pi / n) for n in steps])
    return torch.cos(delta).to(dtype), torch.sin(delta).to(dtype)


# Frame descriptors of the compiled pattern stage (sensor.patterns_native), 4 floats a frame.
PHASE_SHIFT, GRAY, COMPLEMENTARY, CONSTANT = 0.0, 1.0, 2.0, 3.0


def frame_descriptors(layout: FrameLayout, name: str, period: float) -> list[float]:
    """What ``pattern_stack`` computes for each frame of capture ``name``, as the compiled stage reads it.

    ``ps{N}``: ``(0, cos delta, -sin delta, 0)`` (float32 constants, as here);
    ``gray``/``gray_inverse`` bit ``b``: ``(1, shift, half width, inverse)``;
    ``complementary``: ``(2, 0, 0, 0)``; ``white``/``black``: ``(3, value, 0, 0)``.
    """
    if name not in {n for n, _ in layout.entries}:
        raise ValueError(f"frame_descriptors: unknown capture {name!r}; expected one of {[n for n, _ in layout.entries]}")
    if name.startswith("ps"):
        cos_d, sin_d = _shift_terms((int(name[2:]),), torch.float32)
        return [v for c, s in zip(cos_d.tolist(), sin_d.tolist()) for v in (PHASE_SHIFT, c, -s, 0.0)]
    if name in ("gray", "gray_inverse"):
        inverse = 1.0 if name == "gray_inverse" else 0.0
        return [v for b in range(layout.bits) for v in (GRAY, float(layout.bits - 1 - b),
                                                          period * 2 ** (layout.bits - 1 - b), inverse)]
    if name == "complementary":
        return [COMPLEMENTARY, 0.0, 0.0, 0.0]
    return [CONSTANT, 1.0 if name == "white" else 0.0, 0.0, 0.0]  # white, black


def pattern_stack(x: Tensor, sigma: Tensor, layout: FrameLayout, period: float, offset: float = 0.0,
                  names: set[str] | None = None) -> dict[str, Tensor]:
    """Projected values at projector coordinates ``x (B, H, W)``: ``{name: (B, n, H, W)}`` in [0, 1].

    ``names``: the captures wanted (None: every entry of ``layout``). ``x``
    must be finite (put any value where the projector does not reach; the
    shading is zero there). ``sigma``: blur in projector pixels ``(B, H, W)``.
    """
    names = {name for name, _ in layout.entries} if names is None else set(names)
    out: dict[str, Tensor] = {}
    steps = tuple(n for n in layout.steps if f"ps{n}" in names)
    if steps:
        ps = phase_shift_stack(x, blur_contrast(sigma, period), steps, period, offset)
        start = 0
        for n in steps:
            out[f"ps{n}"] = ps[:, start:start + n]
            start += n
    if names & {"gray", "gray_inverse"}:
        gray = gray_code_intensity(x, layout.bits, period)
        # Bit b (most significant first) flips at odd multiples of period * 2**(bits-1-b).
        dist = torch.stack([stripe_edge_distance(x, period * 2 ** (layout.bits - 1 - b)) for b in range(layout.bits)], -3)
        soft = _soften(gray, dist, sigma.unsqueeze(-3))
        out["gray"], out["gray_inverse"] = soft, 1 - soft
    if "complementary" in names:
        comp = complementary_intensity(x, layout.bits, period).unsqueeze(-3)
        out["complementary"] = _soften(comp, stripe_edge_distance(x, period / 2).unsqueeze(-3), sigma.unsqueeze(-3))
    if "white" in names:
        out["white"] = torch.ones_like(x).unsqueeze(-3)
    if "black" in names:
        out["black"] = torch.zeros_like(x).unsqueeze(-3)
    return out
