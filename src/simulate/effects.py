"""Image-space light paths the direct model leaves out: interreflection, veiling glare, blooming.

The twin shades each pixel with the projector ray that reaches it directly
(``render.py``). Real captures of shiny parts also show:

- **interreflection**: a specular surface throws the pattern it receives onto
  nearby surfaces, which then show the *source's* fringe phase. Approximated by
  a blurred, shifted copy of the shiny objects' projector-lit radiance added to
  the frame (one bounce, no geometry): ``I += r * shift(blur(S_obj E, s_r), d)``;
- **veiling glare**: lens flare and scatter spread a share ``g`` of all light
  into a broad haze: ``I = (1 - g) I + g blur(I, s_g)``;
- **blooming**: charge above full scale spills into neighbouring pixels, so
  clipped highlights grow a bright rim: ``I += b * blur(max(I - 255, 0), s_b)``.

All act on the noise-free signal in grey levels, ``(B, F, H, W)`` frames,
before noise and quantisation, and are linear in the pattern (blooming is
piecewise linear), as the optics are. Strengths and sizes are drawn per scene
(``variation.py``); the compiled image stage does not implement them, so a
scene that uses them is formed by the torch stage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["Effects", "blooming", "interreflection", "smooth", "veiling_glare"]

FULL_SCALE = 255.0


def smooth(frames: Tensor, sigma: float, pooled: bool = True) -> Tensor:
    """Separable Gaussian blur of ``(B, F, H, W)`` frames, any ``sigma`` >= 0 (pixels).

    Edges are renormalised (the blur of a constant is that constant). A sigma
    above 1.5 pixels is applied on a pooled copy (each level halves the image)
    and upsampled bilinearly: these blurs only model smooth light (a bounce, a
    haze, spilled charge), and pooling keeps one as wide as the image cheap.
    ``pooled=False``: the exact blur at full resolution (a lens blur).
    """
    if sigma <= 0:
        return frames
    B, Fr, H, W = frames.shape
    x = frames.reshape(B * Fr, 1, H, W)
    levels = 0
    while pooled and sigma / 2 ** levels > 1.5 and min(H, W) // 2 ** (levels + 1) >= 8:
        levels += 1
    if levels:
        x = F.avg_pool2d(x, 2 ** levels, ceil_mode=True)
    s = sigma / 2 ** levels
    h, w = x.shape[-2:]
    ry, rx = min(h - 1, max(1, int(math.ceil(3 * s)))), min(w - 1, max(1, int(math.ceil(3 * s))))
    ky = torch.exp(-0.5 * (torch.arange(-ry, ry + 1, device=x.device, dtype=x.dtype) / s) ** 2).view(1, 1, -1, 1)
    kx = torch.exp(-0.5 * (torch.arange(-rx, rx + 1, device=x.device, dtype=x.dtype) / s) ** 2).view(1, 1, 1, -1)

    def blur(t: Tensor) -> Tensor:  # frames as channels of one depthwise convolution (the fastest CPU form)
        c = t.shape[1]
        t = F.conv2d(t, kx.expand(c, 1, 1, -1), padding=(0, rx), groups=c)
        return F.conv2d(t, ky.expand(c, 1, -1, 1), padding=(ry, 0), groups=c)

    x = blur(x.reshape(1, B * Fr, h, w)) / blur(torch.ones(1, 1, h, w, device=x.device, dtype=x.dtype))
    if levels:
        x = F.interpolate(x, size=(H, W), mode="bilinear", align_corners=False)
    return x.reshape(B, Fr, H, W)


def _shifted(frames: Tensor, dy: int, dx: int) -> Tensor:
    """``frames`` moved by ``(dy, dx)`` pixels, zeros where nothing moves in."""
    H, W = frames.shape[-2:]
    out = torch.zeros_like(frames)
    if abs(dy) >= H or abs(dx) >= W:
        return out
    ys, yd = (slice(0, H - dy), slice(dy, H)) if dy >= 0 else (slice(-dy, H), slice(0, H + dy))
    xs, xd = (slice(0, W - dx), slice(dx, W)) if dx >= 0 else (slice(-dx, W), slice(0, W + dx))
    out[..., yd, xd] = frames[..., ys, xs]
    return out


def interreflection(frames: Tensor, source: Tensor, strength: float, sigma: float, shift: tuple[int, int]) -> Tensor:
    """``frames + strength * shift(blur(source, sigma), shift)``; ``source`` the radiance that bounces, same shape."""
    if strength <= 0:
        return frames
    return frames + strength * _shifted(smooth(source, sigma), *shift)


def veiling_glare(frames: Tensor, strength: float, sigma: float) -> Tensor:
    """``(1 - strength) * frames + strength * blur(frames, sigma)``: light kept, spread into a haze."""
    if strength <= 0:
        return frames
    return torch.lerp(frames, smooth(frames, sigma), strength)


def blooming(frames: Tensor, strength: float, sigma: float, full_scale: float = FULL_SCALE) -> Tensor:
    """``frames + strength * blur(max(frames - full_scale, 0), sigma)``: over-full pixels spill charge."""
    if strength <= 0 or not bool((frames > full_scale).any()):
        return frames
    return frames + strength * smooth((frames - full_scale).clamp(min=0.0), sigma)


@dataclass(frozen=True)
class Effects:
    """One scene's image-space effects, sizes in camera pixels (strength 0: off)."""

    interreflection: float = 0.0
    interreflection_sigma: float = 4.0
    interreflection_shift: tuple[int, int] = (0, 0)  # (dy, dx) pixels
    glare: float = 0.0
    glare_sigma: float = 16.0
    bloom: float = 0.0
    bloom_sigma: float = 2.0

    @property
    def active(self) -> bool:
        return self.interreflection > 0 or self.glare > 0 or self.bloom > 0

    def optics(self, frames: Tensor, source: Tensor | None) -> Tensor:
        """Interreflection (when ``source`` is given: the shiny twin) then glare, on grey-level frames."""
        if source is not None:
            frames = interreflection(frames, source, self.interreflection, self.interreflection_sigma,
                                     self.interreflection_shift)
        return veiling_glare(frames, self.glare, self.glare_sigma)

    def sensor(self, frames: Tensor) -> Tensor:
        """Blooming of the exposed (noise-free) frames."""
        return blooming(frames, self.bloom, self.bloom_sigma)
