"""A plain numpy implementation of the image-formation stage, for checking and timing.

``form_images_numpy`` computes what ``TwinRenderer.form_images`` computes
(every pattern of both twins and the bracket from the shading maps), written
the direct way: one cosine per phase-shift frame, integer Gray codes, numpy
noise. Without noise it matches the torch stage to the grey level (tests);
``benchmarks/simulate.py`` times both in the same run.
"""

from __future__ import annotations

import math

import numpy as np

from .config import SimConfig
from .fringes import FrameLayout

__all__ = ["form_images_numpy"]


def _erf(x: np.ndarray) -> np.ndarray:
    """Abramowitz & Stegun 7.1.26 (|error| < 1.5e-7), vectorised."""
    sign = np.sign(x)
    x = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * x)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))))
    return sign * (1.0 - poly * np.exp(-x * x))


def _edge_distance(x: np.ndarray, half: float) -> np.ndarray:
    r = np.mod(x / half - 1.0, 2.0)
    return np.minimum(r, 2.0 - r) * half


def _grad(x: np.ndarray) -> np.ndarray:
    def axis(a: int) -> np.ndarray:
        d = np.abs(np.diff(x, axis=a))
        d = np.where(np.isnan(d), np.inf, d)
        pad_shape = list(d.shape)
        pad_shape[a] = 1
        pad = np.full(pad_shape, np.inf, dtype=d.dtype)
        g = np.minimum(np.concatenate([d, pad], axis=a), np.concatenate([pad, d], axis=a))
        return np.where(np.isfinite(g), g, 0.0)

    gu, gv = axis(-1), axis(-2)
    return np.sqrt(gu * gu + gv * gv)


def _patterns(x: np.ndarray, sigma: np.ndarray, layout: FrameLayout, period: float, offset: float) -> list:
    frames = []
    contrast = np.exp(-2 * math.pi**2 * (sigma / period) ** 2)
    for n in layout.steps:
        for i in range(n):
            frames.append(0.5 + 0.5 * contrast * np.cos(2 * math.pi * x / period + offset + 2 * math.pi * i / n))
    order = np.floor(x / period).astype(np.int64)
    gray_code = order ^ (order >> 1)
    gray = []
    for b in range(layout.bits):
        bit = ((gray_code >> (layout.bits - 1 - b)) & 1).astype(np.float64)
        d = _edge_distance(x, period * 2 ** (layout.bits - 1 - b))
        gray.append(0.5 + (bit - 0.5) * _erf(d / (math.sqrt(2) * np.maximum(sigma, 1e-6))))
    half = np.floor(2 * x / period).astype(np.int64)
    comp = ((half ^ (half >> 1)) & 1).astype(np.float64)
    comp = 0.5 + (comp - 0.5) * _erf(_edge_distance(x, period / 2) / (math.sqrt(2) * np.maximum(sigma, 1e-6)))
    return frames + gray + [1 - g for g in gray] + [comp, np.ones_like(x), np.zeros_like(x)]


def form_images_numpy(shading: dict[str, np.ndarray], config: SimConfig,
                      rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
    """The captures as ``{key: float32 array}`` from numpy shading maps ``(B, H, W)``.

    Keys as the torch stage: ``shiny/<seq>``, ``diffuse/<seq>`` ``(B, n, H, W)``,
    ``bracket/<seq>`` ``(B, E, n, H, W)``.

    Args:
        shading: ``shiny``, ``shiny_ambient``, ``diffuse``, ``diffuse_ambient``, ``projector_x`` (NaN unlit).
        config: simulator settings.
        rng: numpy generator for the sensor noise (None: noise-free).
    """
    cam, seq = config.camera, config.sequence
    layout = FrameLayout(tuple(seq.steps), seq.bits)
    slices = layout.slices()
    out: dict[str, list] = {}
    for b in range(shading["shiny"].shape[0]):
        xn = shading["projector_x"][b].astype(np.float64)
        sigma = np.sqrt(cam.defocus_px**2 + (cam.pixel_footprint * _grad(xn)) ** 2)
        x = np.nan_to_num(xn, nan=0.0)
        patterns = np.stack(_patterns(x, sigma, layout, seq.period, seq.offset))
        if cam.gamma != 1.0:
            patterns = np.clip(patterns, 0.0, None) ** cam.gamma
        emitted = cam.projector_black + (1 - cam.projector_black) * patterns
        k = cam.sensitivity * cam.gain * cam.exposure

        def capture(twin: str, scale: float, frames: slice) -> np.ndarray:
            signal = scale * (shading[twin][b][None] * emitted[frames] + shading[f"{twin}_ambient"][b][None])
            signal = signal + cam.black_level
            if rng is not None:
                sd = np.sqrt((cam.gain * cam.read_noise) ** 2 + cam.gain * cam.shot_noise * signal)
                signal = signal + sd * rng.standard_normal(signal.shape)
            return (np.clip(np.round(signal), 0, 255) / 255.0).astype(np.float32)

        for twin in ("shiny", "diffuse"):
            for name, sl in slices.items():
                out.setdefault(f"{twin}/{name}", []).append(capture(twin, k, sl))
        for name in seq.bracket_sequences:
            out.setdefault(f"bracket/{name}", []).append(
                np.stack([capture("shiny", k * t, slices[name]) for t in cam.bracket]))
    return {key: np.stack(v) for key, v in out.items()}
