"""Projector bitmaps and the frames built from their renders (light transport is linear in the pattern).

A pixel's radiance under any projected pattern is one fixed linear map of the
pattern, interreflections included, so a sequence never needs one render per
frame:

- one sinusoid period needs three renders, ``white`` (P = 1) and ``cos``,
  ``sin`` (``0.5 + 0.5 cos/sin(2 pi x / period + offset)``); frame ``i`` of an
  N-step sequence is ``L = 0.5 W + 0.5 (cos(d_i) C - sin(d_i) S)`` with
  ``C = 2 L_cos - W``, ``S = 2 L_sin - W``, ``d_i = 2 pi i / N``, for every N;
- each Gray-code bit and the complementary bit is a render; an inverse bit is
  ``W - L_bit``;
- the projector's black level ``b`` (DLP leakage) makes every frame
  ``b W + (1 - b) L_P``; the black frame is ``b W``.

The camera is monochrome, so the twin renders one band and the three RGB
channels of a render carry three patterns (``packs``): every pattern of a
twin comes from ``ceil((3 + bits + 1) / 3)`` renders (3 for 5 bits), all
with the same sample seed, so each pixel's estimate is one fixed set of
paths and the combinations above are exact for it.

Bitmap pixel ``(row, col)`` is the ideal (undistorted) projector ray through
``(col, row)``; its value is the pattern at the column the real, distorted
projector shows there (``geometry.distort``), blurred by the projector's
defocus (a Gaussian of ``camera.defocus_px`` projector pixels).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from src.structured_light.geometry import PinholeModel, distort
from src.structured_light.patterns import complementary_intensity, gray_code_intensity

from ..config import CameraConfig, SequenceConfig
from ..fringes import FrameLayout
from ..sensor import gaussian_blur

__all__ = ["bitmap_columns", "combine", "pattern_names", "pattern_bitmaps", "packs"]


def pattern_names(bits: int) -> list[str]:
    """The rendered patterns in order: ``white, cos, sin, gray0 .. gray{bits-1}, complementary``."""
    return ["white", "cos", "sin"] + [f"gray{b}" for b in range(bits)] + ["complementary"]


def packs(bits: int) -> list[list[str]]:
    """Patterns grouped three per render (the last group padded with ``""``: a dark channel)."""
    names = pattern_names(bits)
    names += [""] * (-len(names) % 3)
    return [names[i:i + 3] for i in range(0, len(names), 3)]


def bitmap_columns(projector: PinholeModel) -> Tensor:
    """Projector column ``x (H, W)`` shown at each ideal bitmap pixel (float64)."""
    w, h = projector.size
    K = projector.K.double()
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    ideal = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], -1)
    return distort(projector, ideal)[..., 0]


def pattern_bitmaps(projector: PinholeModel, sequence: SequenceConfig, camera: CameraConfig) -> dict[str, Tensor]:
    """``{name: (H, W) float32}`` projector bitmaps of :func:`pattern_names`, defocus-blurred."""
    x = bitmap_columns(projector)
    theta = x * (2 * math.pi / sequence.period) + sequence.offset
    planes = [torch.ones_like(x), 0.5 + 0.5 * torch.cos(theta), 0.5 + 0.5 * torch.sin(theta)]
    planes += list(gray_code_intensity(x, sequence.bits, sequence.period).unbind(0))
    planes.append(complementary_intensity(x, sequence.bits, sequence.period))
    stack = torch.stack(planes).float().nan_to_num_(0.0)
    stack = gaussian_blur(stack[None], camera.defocus_px)[0] if camera.defocus_px > 0 else stack
    return dict(zip(pattern_names(sequence.bits), stack.clamp_(0.0, 1.0).unbind(0)))


def combine(renders: dict[str, Tensor], layout: FrameLayout, sequence: SequenceConfig,
            camera: CameraConfig) -> dict[str, Tensor]:
    """Radiance of every frame of ``layout``, ``{name: (n, H, W)}``, from the pattern renders ``(H, W)``.

    ``renders``: radiance under each of :func:`pattern_names` (no ambient light).
    """
    b = camera.projector_black
    W = renders["white"]
    C, S = 2 * renders["cos"] - W, 2 * renders["sin"] - W

    def lit(pattern: Tensor) -> Tensor:
        return b * W + (1 - b) * pattern

    out = {}
    for steps in layout.steps:
        d = torch.arange(steps, dtype=W.dtype) * (2 * math.pi / steps)
        frames = 0.5 * W + 0.5 * (torch.cos(d)[:, None, None] * C - torch.sin(d)[:, None, None] * S)
        out[f"ps{steps}"] = lit(frames)
    gray = torch.stack([renders[f"gray{k}"] for k in range(layout.bits)])
    out["gray"] = lit(gray)
    out["gray_inverse"] = lit(W - gray)
    out["complementary"] = lit(renders["complementary"][None])
    out["white"] = W[None].clone()
    out["black"] = b * W[None]
    return out
