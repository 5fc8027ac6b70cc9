"""Camera image formation: exposure, gain, projector response, noise, 8-bit quantisation, clipping.

Per frame ``f`` and pixel (grey levels of the 8-bit camera)::

    E_f   = black + (1 - black) * P_f ** gamma               projector output (black: DLP leakage)
    I_f   = k_f * (S * E_f + ambient) + black_level          k_f = sensitivity * gain * exposure_f
    noisy = I_f + sqrt((gain * read)^2 + gain * shot * I_f) * z,   z ~ N(0, 1)
    out   = clip(round(noisy), 0, 255) / 255

``S`` is the shading (radiance per unit projector intensity, 0 in shadow),
``ambient`` the ambient radiance. Saturation is the clip at 255; dark,
low-albedo regions fall into the read-noise floor and the quantisation step.
The whole frame buffer of a sample is written in place with one normal draw
(the sample's own generator), which is what keeps this stage at a few
passes over memory.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from src.utils.kernels import KERNELS, Buffer, Dim, Float, Floats, Int, IsDtype, Stride, Threads

from .config import CameraConfig

__all__ = ["emission", "exposure_terms", "expose_into", "finish", "form_frames_native", "patterns_native",
           "gaussian_blur", "PatternPixels", "pattern_pixels",
           "native_available", "set_native_sensor", "split_black"]

FULL_SCALE = 255.0

# The optional compiled image-formation stage (setup.py, ``_sensor_kernel.c``); the torch functions below are the
# reference.
_KERNEL = KERNELS.register("sensor", f"{__package__}._sensor_kernel", "SHINYSCAN_NATIVE_SENSOR")
_FORM_FRAMES = _KERNEL.function(
    "form_frames",
    Buffer("out", (torch.float32, torch.uint8), ("B", "F", "H", "W"), dense_from=1),
    Buffer("s", torch.float32, ("B", 1, "H", "W")), Buffer("a", torch.float32, ("B", 1, "H", "W")),
    Buffer("emitted", torch.float32, ("B", "F", "H", "W"), dense_from=1),
    Dim("B"), Dim("F"), Dim("H", "W"), Stride("out", 0), Stride("emitted", 0),
    Floats("seeds", integer=True), Int("noise", 0, 1), Float("shot_root"), Float("shot_offset"), Float("read"),
    Threads(), IsDtype("out", torch.uint8),
)
_PATTERNS = _KERNEL.function(
    "patterns",
    Buffer("out", torch.float32, ("B", "F", "H", "W")),
    *(Buffer(n, torch.float32, ("B", "H", "W")) for n in ("x", "inv_blur", "c", "s")),
    Buffer("gray_code", torch.int32, ("B", "H", "W")),
    Dim("B"), Dim("F"), Dim("H", "W"), Floats("descriptors", "F", per=4), Float("period"), Float("gamma"), Threads(),
)


def native_available() -> bool:
    """Whether CPU renders form their images in the compiled kernel (``_sensor_kernel.c``):
    built at install time and not switched off (``set_native_sensor(False)`` or
    ``SHINYSCAN_NATIVE_SENSOR=0``). Its noise comes from its own generator, so a sample's
    bytes differ between the two stages (each is deterministic)."""
    return _KERNEL.available()


def set_native_sensor(enabled: bool) -> bool:
    """Switch the compiled image-formation stage on or off; returns the previous setting."""
    return _KERNEL.set_enabled(enabled)


def form_frames_native(out: Tensor, s: Tensor, a: Tensor, emitted: Tensor, seeds: list[int] | None,
                       gain: float, camera: CameraConfig) -> None:
    """``expose_into`` + ``finish`` in one pass (the compiled kernel), noise drawn per frame
    from ``seeds`` (one per item: the capture group's seed; None = noise-free).

    Shapes: ``out`` and ``emitted`` ``(B, F, H, W)`` CPU views with contiguous frames (any
    item stride), ``s`` and ``a`` ``(B, 1, H, W)``; all float32 except ``out``, which may be
    uint8 (the grey level itself instead of level / 255).
    """
    shot, read = gain * camera.shot_noise, gain * camera.read_noise
    noise = seeds is not None
    args = dict(out=out, s=s.contiguous(), a=a.contiguous(), emitted=emitted, seeds=seeds if noise else (),
                noise=int(noise), shot_root=math.sqrt(shot) if shot > 0 else 0.0,
                shot_offset=read * read / shot if shot > 0 else 0.0, read=read)
    if out.numel() == 0:  # nothing to write (and no buffer to pass)
        _FORM_FRAMES.check(**args)
        return
    _FORM_FRAMES(**args)


def patterns_native(pixels: "PatternPixels", descriptors: list[float], period: float, camera: CameraConfig) -> Tensor:
    """``emission(fringes.pattern_stack(...))`` of the frames ``descriptors`` describes, ``(B, F, H, W)``.

    ``pixels``: the batch's per-pixel pattern terms (:func:`pattern_pixels`); ``descriptors``:
    ``fringes.frame_descriptors`` of the captures, 4 floats per frame. The values agree with
    ``pattern_stack`` to float rounding (the kernel's erf is a polynomial, absolute error
    < 1.5e-7), so images formed from them match the torch stage's bytes except where a value
    lies within rounding of a quantisation step (tests).
    """
    B, H, W = pixels.x.shape
    if len(descriptors) % 4:
        raise ValueError(f"patterns_native: descriptors hold 4 floats per frame, got {len(descriptors)}")
    out = torch.empty(B, len(descriptors) // 4, H, W)
    args = dict(out=out, **pixels._asdict(), descriptors=descriptors, period=float(period), gamma=float(camera.gamma))
    if out.numel() == 0:  # nothing to write (and no buffer to pass)
        _PATTERNS.check(**args)
    else:
        _PATTERNS(**args)
    return out


class PatternPixels(NamedTuple):
    """Per-pixel terms from which the compiled stage computes every pattern, ``(B, H, W)`` each."""

    x: Tensor  # projector column (finite)
    inv_blur: Tensor  # 1 / (sqrt(2) max(sigma, 1e-6)), sigma the blur in projector pixels
    c: Tensor  # fringes.fringe_phasor
    s: Tensor
    gray_code: Tensor  # int32 Gray code of the fringe order floor(x / period)


def pattern_pixels(x: Tensor, sigma: Tensor, phasor: tuple[Tensor, Tensor], period: float) -> PatternPixels:
    """The :class:`PatternPixels` of projector columns ``x`` (finite), blur ``sigma`` and the fringe phasor."""
    order = torch.floor(x / period).to(torch.int32)
    inv_blur = torch.reciprocal(sigma.clamp(min=1e-6).mul_(math.sqrt(2.0)))
    return PatternPixels(x.contiguous(), inv_blur, phasor[0].contiguous(), phasor[1].contiguous(),
                         (order ^ (order >> 1)).contiguous())


def emission(patterns: Tensor, camera: CameraConfig) -> Tensor:
    """The pattern-dependent part of the projector output, ``P ** gamma`` (any shape).

    The projector's black level ``b`` enters through :func:`split_black`:
    ``S * (b + (1 - b) P^gamma) = S (1 - b) P^gamma + S b``.
    """
    return patterns if camera.gamma == 1.0 else patterns.clamp(min=0.0) ** camera.gamma


def split_black(shading: Tensor, ambient: Tensor, camera: CameraConfig) -> tuple[Tensor, Tensor]:
    """``(shading', ambient')`` with the projector black level moved into the pattern-free term."""
    b = camera.projector_black
    return shading * (1.0 - b), ambient + shading * b


def exposure_terms(shading: Tensor, ambient: Tensor, scale: float, camera: CameraConfig) -> tuple[Tensor, Tensor]:
    """``(s, a)`` ``(B, 1, H, W)`` with ``I_f = s * E_f + a`` grey levels at ``scale`` levels per unit radiance."""
    return (shading * scale).unsqueeze(1), (ambient * scale + camera.black_level).unsqueeze(1)


def expose_into(out: Tensor, s: Tensor, a: Tensor, emitted: Tensor) -> None:
    """Write the noise-free signal ``s * E + a`` of frames ``emitted (B, F, H, W)`` into ``out``."""
    torch.addcmul(a, s, emitted, out=out)


def gaussian_blur(frames: Tensor, sigma: float) -> Tensor:
    """Separable Gaussian blur of ``(B, F, H, W)`` frames (reflect padding); identity for sigma 0."""
    if sigma <= 0:
        return frames
    radius = max(1, int(math.ceil(3 * sigma)))
    t = torch.arange(-radius, radius + 1, device=frames.device, dtype=frames.dtype)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = k / k.sum()
    B, Fr, H, W = frames.shape
    x = frames.reshape(B * Fr, 1, H, W)
    x = F.conv2d(F.pad(x, (radius, radius, 0, 0), mode="reflect"), k.view(1, 1, 1, -1))
    x = F.conv2d(F.pad(x, (0, 0, radius, radius), mode="reflect"), k.view(1, 1, -1, 1))
    return x.reshape(B, Fr, H, W)


def finish(signal: Tensor, noise: Tensor | None, gain: float, camera: CameraConfig,
           scratch: Tensor | None = None) -> Tensor:
    """Noise, quantisation and clipping, in place: ``signal (B, F, H, W)`` grey levels -> [0, 1].

    Args:
        signal: noise-free grey levels (overwritten and returned).
        noise: standard normal draws of the same shape, or None for a noise-free capture.
        gain: the camera gain (scales read and shot noise).
        camera: the read / shot noise settings.
        scratch: optional buffer of the signal's shape for the noise deviation
            (reusing one saves the page faults of a fresh 20 MB tensor per sample).
    """
    if noise is not None:
        shot, read = gain * camera.shot_noise, gain * camera.read_noise
        if shot > 0:
            # sigma = sqrt(read^2 + shot * I) = sqrt(shot) * sqrt(I + read^2 / shot)
            sigma = signal + read * read / shot if scratch is None else torch.add(signal, read * read / shot, out=scratch)
            signal.addcmul_(sigma.sqrt_(), noise, value=math.sqrt(shot))
        else:
            signal.add_(noise, alpha=read)
    # divide (not multiply by 1/255): the same float32 as uint8 / 255 everywhere else
    return signal.round_().clamp_(0.0, FULL_SCALE).div_(FULL_SCALE)
