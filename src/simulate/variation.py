"""Per-scene draws of the widened twin: camera spans, projected period, highlight family, effects.

A config whose camera knobs are ``[low, high]`` spans, whose
``sequence.period_scale`` or ``material.lobes`` is more than one value, or
whose ``camera.glare / bloom / interreflection`` can be above 0 is *varied*:
each scene draws its own values here, from a stream of its own (seeded by
the sample seed and scene index), so the scene plan's draws, and a fixed
config's bytes, stay as they are.

The projected period enters as a scale of the projector coordinate: a
pattern of period ``P0 * s`` at column ``x`` is the pattern of period ``P0``
at ``x / s``, so the renderer divides the projector coordinate (and the blur
in projector pixels) by ``s`` and keeps one pattern set, one Gray code and
one phase unit: ``truth/phase = 2 pi x / (P0 s)``, decoded with period ``P0``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass

import torch

from .config import SPAN_KEYS, CameraConfig, SimConfig
from .draw import Draw
from .effects import Effects

__all__ = ["SceneVariation", "draw_variation", "fixed_camera", "is_varied"]

_LOG_SPANS = ("exposure", "gain")  # multiplicative knobs: drawn log-uniform


@dataclass(frozen=True)
class SceneVariation:
    """What one scene of a varied config draws."""

    camera: CameraConfig  # every span resolved to this scene's value
    period_scale: float  # projected period / sequence.period
    lobe: str  # highlight family (reflectance.family_lobe)
    anisotropy: float
    tangent_angle: float  # radians: direction of the larger roughness, in the camera's x-y plane
    effects: Effects


def fixed_camera(camera: CameraConfig) -> CameraConfig | None:
    """``camera`` with every ``[v, v]`` span as the value ``v``; None if a span is a real range."""
    values = {}
    for name in SPAN_KEYS:
        v = getattr(camera, name)
        if isinstance(v, tuple):
            if v[0] != v[1]:
                return None
            values[name] = v[0]
    return dataclasses.replace(camera, **values)


def is_varied(config: SimConfig) -> bool:
    """Whether scenes of ``config`` draw a :class:`SceneVariation` (see the module docstring)."""
    c, m, q = config.camera, config.material, config.sequence
    return (fixed_camera(c) is None or q.period_scale != (1.0, 1.0) or m.lobes != ("ggx",) or max(c.glare[1], c.bloom[1], c.interreflection[1]) > 0)


def _seed(seed: int, scene: int) -> int:
    digest = hashlib.blake2b(f"{seed}:{scene}:variation".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & ((1 << 63) - 1)


def _log_span(d: Draw, pair: tuple[float, float]) -> float:
    lo, hi = pair
    return lo if lo == hi else math.exp(d.uniform(math.log(lo), math.log(hi)))


def draw_variation(config: SimConfig, seed: int, scene: int, size: tuple[int, int]) -> SceneVariation:
    """The variation of global scene ``scene`` under ``seed`` at image ``size (H, W)`` (fixed draw order)."""
    d = Draw(torch.Generator().manual_seed(_seed(seed, scene)))
    c, m = config.camera, config.material
    values = {}
    for name in SPAN_KEYS:  # every span draws, fixed or not: one knob's range never moves another's value
        v = getattr(c, name)
        pair = v if isinstance(v, tuple) else (v, v)
        values[name] = _log_span(d, pair) if name in _LOG_SPANS else d.span(pair)
    camera = dataclasses.replace(c, **values)
    period_scale = _log_span(d, config.sequence.period_scale)
    lobe = m.lobes[d.weighted(m.lobe_weights)]
    anisotropy, angle = d.span(m.anisotropy), d.angle()
    side = max(size)
    shift_angle = d.angle()
    shift = d.span(c.interreflection_shift) * side
    effects = Effects(
        interreflection=d.span(c.interreflection), interreflection_sigma=d.span(c.interreflection_px),
        interreflection_shift=(int(round(shift * math.sin(shift_angle))), int(round(shift * math.cos(shift_angle)))),
        glare=d.span(c.glare), glare_sigma=d.span(c.glare_radius) * side,
        bloom=d.span(c.bloom), bloom_sigma=d.span(c.bloom_px))
    return SceneVariation(camera, period_scale, lobe, anisotropy, angle, effects)
