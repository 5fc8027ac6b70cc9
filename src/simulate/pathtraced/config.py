"""Settings of the path-traced twin: samples, bounces, metals, roughness, anisotropy.

``PathTracedConfig.from_dict`` refuses unknown keys and out-of-range values
with the key's dotted name (``pathtraced.<key>``), like ``SimConfig``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from ..config import ConfigError, build_dataclass

__all__ = ["METALS", "PathTracedConfig"]

# Optical constants (eta, k) of the camera's band. The camera is monochrome, so the
# twin renders one band: the green channel of Mitsuba's RGB conductor data (~550 nm),
# which the renderer reads from Mitsuba's own tables by name; "steel" is iron at 550 nm
# (n 2.9, k 3.1; normal-incidence reflectance 0.53), which Mitsuba does not tabulate.
METALS = {"Al": "Al", "Cr": "Cr", "Cu": "Cu", "Au": "Au", "steel": (2.9, 3.1)}


@dataclass(frozen=True)
class PathTracedConfig:
    """How the path-traced twin renders (docs/pathtraced.md).

    spp: camera samples per pixel of each pattern render.
    ambient_spp: samples per pixel of the ambient-light render (a few percent of the signal).
    max_depth: path vertices of the ``path`` integrator (4: up to three bounces, so light
        reaches the camera after metal -> metal or metal -> plane interreflections).
    variant: Mitsuba variant, ``auto`` (``llvm_ad_rgb`` where libLLVM loads, else
        ``scalar_rgb``), or a variant name.
    metals: conductor names (``METALS``) and their draw weights.
    roughness_scale: GGX alpha = (twin perceptual roughness * roughness_scale)^2, per texel
        (the fast twin's roughness map, scratches and texture included).
    diffuse_scale: the share of Lambertian scatter mixed under the metal lobe is the twin's
        per-object albedo times this.
    background_scale: the background plane's Lambertian albedo is the twin's background
        albedo map times this (clipped to 1). A dark fixture plate (below 1) is what
        metrology rigs use under shiny parts: the plane is what the parts mirror.
    anisotropic_probability: share of objects with a brushed (anisotropic) finish.
    anisotropy: ``[low, high]`` range of alpha_u / alpha_v of a brushed finish.
    seed_salt: mixed into the scene seed for the path-traced draws (metal, brushing).
    """

    spp: int = 16
    ambient_spp: int = 4
    max_depth: int = 4
    variant: str = "auto"
    metals: tuple[str, ...] = ("Al", "Cr", "Cu", "Au", "steel")
    metal_weights: tuple[float, ...] = (0.3, 0.2, 0.1, 0.1, 0.3)
    roughness_scale: float = 1.25
    diffuse_scale: float = 1.6
    background_scale: float = 0.25
    anisotropic_probability: float = 0.3
    anisotropy: tuple[float, float] = (2.0, 6.0)
    seed_salt: int = 17

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "PathTracedConfig":
        # the same key and type checks as the fast twin's SimConfig (``src.simulate.config``)
        config = build_dataclass(cls, dict(data or {}), "pathtraced")
        config.validate()
        return config

    def validate(self) -> None:
        for key in ("spp", "ambient_spp"):
            if getattr(self, key) < 1:
                raise ConfigError(f"pathtraced.{key}: expected >= 1 samples per pixel, got {getattr(self, key)}")
        if self.max_depth < 2:
            raise ConfigError(f"pathtraced.max_depth: expected >= 2 (2 = direct light only), got {self.max_depth}")
        unknown = [m for m in self.metals if m not in METALS]
        if unknown or not self.metals:
            raise ConfigError(f"pathtraced.metals: expected names from {sorted(METALS)}, got {list(self.metals)}")
        if len(self.metal_weights) != len(self.metals) or any(w < 0 for w in self.metal_weights) \
                or sum(self.metal_weights) <= 0:
            raise ConfigError(f"pathtraced.metal_weights: expected {len(self.metals)} weights >= 0 (one per metal, "
                              f"not all 0), got {list(self.metal_weights)}")
        for key in ("roughness_scale", "diffuse_scale", "background_scale"):
            if not getattr(self, key) >= 0:
                raise ConfigError(f"pathtraced.{key}: must be >= 0, got {getattr(self, key)}")
        if not 0.0 <= self.anisotropic_probability <= 1.0:
            raise ConfigError(f"pathtraced.anisotropic_probability: expected in [0, 1], got "
                              f"{self.anisotropic_probability}")
        if len(self.anisotropy) != 2 or not 1.0 <= self.anisotropy[0] <= self.anisotropy[1]:
            raise ConfigError(f"pathtraced.anisotropy: expected [low, high] with 1 <= low <= high, got "
                              f"{list(self.anisotropy)}")
