"""Settings of the digital twin: rig, scenes, materials, camera, sequences.

Every knob that moves the realism numbers lives here, with the paper-bench
default; ``SimConfig.from_dict`` builds one from a plain (Hydra) mapping and
refuses unknown keys and out-of-range values with the key's dotted name, so a
typo in ``conf/generate.yaml`` is an error, never a silently ignored setting.

Units: millimetres, radians where named ``*_rad`` and degrees where named
``*_deg``; intensities in grey levels of an 8-bit camera (0..255) unless said.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from src.utils.numbers import is_int, is_number

__all__ = [
    "CameraConfig",
    "ConfigError",
    "LOBES",
    "MaterialConfig",
    "RigConfig",
    "SPAN_KEYS",
    "SceneConfig",
    "SequenceConfig",
    "SimConfig",
]


class ConfigError(ValueError):
    """A simulator setting with the wrong name, type or range; the message names the key."""


Range = tuple[float, float]
Span = float | tuple[float, float]  # a fixed value, or [low, high] drawn per scene (src/simulate/variation.py)

LOBES = ("ggx", "blinn_phong", "ward", "brushed")  # highlight families (src/simulate/reflectance.py)
SPAN_KEYS = ("exposure", "gain", "gamma", "read_noise", "shot_noise", "defocus_px", "camera_blur_px")  # camera spans


@dataclass(frozen=True)
class RigConfig:
    """Camera + projector bench, like the paper's (Hikvision MV-CA020-10UM, 12 mm lens, DLP3010).

    The camera is described at its native sensor size; the training size is a
    centred crop to the output aspect followed by a resize (see ``rig.py``).
    The projector sits ``baseline_mm`` to the camera's +x side, turned so the
    optical axes cross at ``working_distance_mm``.
    """

    sensor_size: tuple[int, int] = (1624, 1240)  # (w, h) pixels
    pixel_pitch_mm: float = 0.0045  # 4.5 um pixels
    focal_mm: float = 12.0
    camera_dist: tuple[float, ...] = (-0.08, 0.10, 0.0, 0.0, 0.0)  # k1 k2 p1 p2 k3 (OpenCV)
    projector_size: tuple[int, int] = (1280, 720)  # (w, h) pixels
    projector_focal_px: float = 1400.0  # throw ratio 1.1: the 16:9 field covers the camera's
    projector_dist: tuple[float, ...] = (0.02, 0.0, 0.0, 0.0, 0.0)
    baseline_mm: float = 160.0
    working_distance_mm: float = 420.0


@dataclass(frozen=True)
class SceneConfig:
    """Procedural scenes: which object families, where, how large, how finely sampled."""

    families: tuple[str, ...] = ("blade", "gear", "machined", "freeform")
    family_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    objects: tuple[int, int] = (1, 2)  # objects per scene, inclusive range
    plane_distance: Range = (400.0, 460.0)  # camera -> background plane along the axis, mm
    plane_tilt_deg: float = 12.0  # largest tilt of the background plane
    object_size: Range = (70.0, 140.0)  # longest horizontal extent, mm
    object_height: Range = (12.0, 50.0)  # tallest point above the plane, mm
    volume_near: float = 300.0  # measurement volume along the camera axis, mm
    volume_far: float = 520.0
    texels_per_pixel: float = 1.5  # height-map resolution relative to the image
    march_steps: int = 28  # uniform steps through the height slab per camera ray
    refine_steps: int = 5  # regula-falsi refinements of each hit
    shadow_steps: int = 16  # steps of each projector shadow ray
    mesh_fraction: float = 1.0  # share of objects drawn from user meshes when meshes are given
    mesh_size: Range = (70.0, 140.0)  # user meshes are scaled to this extent (mesh_scale=fit)


@dataclass(frozen=True)
class MaterialConfig:
    """Reflectance of the shiny twin, its matte-coated twin and the background.

    Shiny objects: Lambertian ``albedo`` (paint / oxide under the metal lobe)
    plus a GGX lobe of perceptual ``roughness`` (alpha = roughness**2), metal
    Fresnel ``f0`` and strength ``specular``; each varies per object (ranges)
    and across the surface (``variation``, scratches, machining marks).
    """

    albedo: Range = (0.01, 0.10)
    roughness: Range = (0.15, 0.60)
    specular: Range = (0.6, 1.5)
    f0: Range = (0.55, 0.97)  # steel .56, aluminium .91, silver .97
    variation: float = 0.35  # relative amplitude of the spatial texture of albedo/roughness
    scratches: tuple[int, int] = (0, 24)  # scratches per object
    marks_probability: float = 0.8  # machining marks on machined parts and gears
    marks_slope: Range = (0.01, 0.06)  # slope amplitude of the marks' normal perturbation
    coating_albedo: Range = (0.60, 0.75)  # matte coating of the diffuse twin (no clipping at sensitivity 300)
    background_albedo: Range = (0.15, 0.45)
    background_specular: float = 0.05
    background_roughness: float = 0.7
    lobes: tuple[str, ...] = ("ggx",)  # highlight families drawn per scene (LOBES); non-GGX shades in torch
    lobe_weights: tuple[float, ...] = (1.0,)
    anisotropy: Range = (0.5, 0.9)  # ward / brushed: alpha_x, alpha_y = alpha (1 +- a), drawn per scene


@dataclass(frozen=True)
class CameraConfig:
    """Image formation: I = clip(round(gain*exposure*sensitivity*(S*E(P) + ambient) + noise)).

    ``sensitivity`` is the grey level of a white Lambertian facing the
    projector at the working distance at exposure 1, gain 1, projector full on.
    Noise variance (grey levels squared) is ``(gain*read_noise)**2 +
    gain*shot_noise*I``. ``bracket`` lists the shiny twin's other exposure
    times (relative to ``exposure``). The ``SPAN_KEYS`` take a value or a
    ``(low, high)`` span drawn per scene; ``glare``, ``bloom`` and
    ``interreflection`` switch on the image-space stages of ``effects.py``.
    """

    exposure: Span = 1.0
    gain: Span = 1.0
    sensitivity: float = 300.0
    gamma: Span = 1.0  # residual projector gamma after compensation
    projector_black: float = 0.004  # DLP leakage at pattern value 0
    ambient: Range = (0.005, 0.03)  # ambient irradiance relative to the projector's full white
    read_noise: Span = 0.6
    shot_noise: Span = 0.03  # grey levels per detected grey level (1 / electrons per level)
    black_level: float = 0.0
    defocus_px: Span = 0.8  # projector defocus, Gaussian sigma in projector pixels
    pixel_footprint: float = 0.3  # camera pixel integration as a Gaussian sigma in pixels
    camera_blur_px: Span = 0.0  # optional camera lens blur, image-space Gaussian sigma
    bracket: tuple[float, ...] = (0.1, 4.0)
    dark_level: float = 10.0  # NPR: brightest frame below this is underexposed
    # Image-space light paths the direct model lacks (src/simulate/effects.py), drawn per scene; 0 = off.
    glare: Range = (0.0, 0.0)  # share of the light spread into a veiling haze
    glare_radius: Range = (0.05, 0.2)  # haze Gaussian sigma as a share of the image's longer side
    bloom: Range = (0.0, 0.0)  # share of the charge above full scale that spills into neighbours
    bloom_px: Range = (1.0, 3.0)  # spill Gaussian sigma, camera pixels
    interreflection: Range = (0.0, 0.0)  # strength of one specular bounce onto nearby surfaces
    interreflection_px: Range = (2.0, 8.0)  # blur of the bounce, camera pixels
    interreflection_shift: Range = (0.02, 0.08)  # offset of the bounce, share of the image's longer side


@dataclass(frozen=True)
class SequenceConfig:
    """Which sequences are rendered (all at one period)."""

    steps: tuple[int, ...] = (3, 4, 12)
    period: float = 40.0  # projector pixels; 2**bits * period must cover the projector width
    period_scale: Range = (1.0, 1.0)  # projected period = period x this, drawn log-uniform per scene
    bits: int = 5
    offset: float = 0.0
    min_modulation: float = 1.5  # grey levels, paper's B threshold (NPR and realism)
    npr_sequence: str = "ps4"  # the shiny capture whose non-phase regions `npr` marks
    bracket_sequences: tuple[str, ...] = ("ps4", "gray")


@dataclass(frozen=True)
class SimConfig:
    """All simulator settings; ``SimConfig.from_dict({...})`` validates a nested mapping."""

    rig: RigConfig = field(default_factory=RigConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "SimConfig":
        """Build from a nested mapping (missing keys keep defaults); raises ``ConfigError``."""
        config = _build(cls, dict(data or {}), "simulator")
        config.validate()
        return config

    def replace(self, **sections: Mapping[str, Any]) -> "SimConfig":
        """A copy with some fields of some sections changed: ``cfg.replace(camera={"exposure": 2})``."""
        merged = self.to_dict()
        for name, values in sections.items():
            if name not in merged:
                raise ConfigError(f"simulator.{name}: unknown section; known: {sorted(merged)}")
            merged[name].update(values)
        return SimConfig.from_dict(merged)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (tuples as lists), e.g. for a manifest."""
        return {
            f.name: {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(getattr(self, f.name)).items()}
            for f in dataclasses.fields(self)
        }

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first out-of-range setting."""
        c, s, m, q, r = self.camera, self.scene, self.material, self.sequence, self.rig
        _span("simulator.camera.exposure", c.exposure, _positive,
              "exposure time must be > 0 (relative units, 1 = the paper-bench default)")
        _span("simulator.camera.gain", c.gain, _positive)
        _positive("simulator.camera.sensitivity", c.sensitivity)
        _span("simulator.camera.gamma", c.gamma, _positive)
        for i, t in enumerate(c.bracket):
            _positive(f"simulator.camera.bracket[{i}]", t, "bracket exposure times must be > 0")
        for name in ("read_noise", "shot_noise", "defocus_px", "camera_blur_px"):
            _span(f"simulator.camera.{name}", getattr(c, name), _non_negative)
        for name in ("black_level", "pixel_footprint"):
            _non_negative(f"simulator.camera.{name}", getattr(c, name))
        _unit("simulator.camera.projector_black", c.projector_black)
        _range("simulator.camera.ambient", c.ambient, 0.0, 10.0)
        for name, (lo, hi) in _EFFECT_BOUNDS.items():
            _range(f"simulator.camera.{name}", getattr(c, name), lo, hi)
        for name in ("albedo", "coating_albedo", "background_albedo", "f0"):
            _range(f"simulator.material.{name}", getattr(m, name), 0.0, 1.0)
        _range("simulator.material.roughness", m.roughness, 0.02, 1.0)
        _range("simulator.material.specular", m.specular, 0.0, 10.0)
        _range("simulator.material.marks_slope", m.marks_slope, 0.0, 1.0)
        _unit("simulator.material.variation", m.variation)
        _unit("simulator.material.marks_probability", m.marks_probability)
        _int_range("simulator.material.scratches", m.scratches, 0)
        if not 0.02 <= m.background_roughness <= 1.0:
            raise ConfigError(f"simulator.material.background_roughness: expected in [0.02, 1], got {m.background_roughness}")
        _non_negative("simulator.material.background_specular", m.background_specular)
        unknown = [name for name in m.lobes if name not in LOBES]
        if unknown or not m.lobes:
            raise ConfigError(f"simulator.material.lobes: unknown {unknown or 'empty list'}; known: {list(LOBES)}")
        if len(m.lobe_weights) != len(m.lobes) or any(w < 0 for w in m.lobe_weights) or sum(m.lobe_weights) <= 0:
            raise ConfigError(
                f"simulator.material.lobe_weights: need {len(m.lobes)} non-negative weights with a positive sum "
                f"(one per lobe {list(m.lobes)}), got {list(m.lobe_weights)}")
        _range("simulator.material.anisotropy", m.anisotropy, 0.0, 0.95)
        from .shapes import FAMILIES  # the family registry lives with the shapes

        unknown = [f for f in s.families if f not in FAMILIES and f != "mesh"]
        if unknown or not s.families:
            raise ConfigError(f"simulator.scene.families: unknown {unknown or 'empty list'}; known: {sorted(FAMILIES)}")
        if len(s.family_weights) != len(s.families) or any(w < 0 for w in s.family_weights) or sum(s.family_weights) <= 0:
            raise ConfigError(
                f"simulator.scene.family_weights: need {len(s.families)} non-negative weights with a positive sum "
                f"(one per family {list(s.families)}), got {list(s.family_weights)}"
            )
        _int_range("simulator.scene.objects", s.objects, 1)
        _range("simulator.scene.plane_distance", s.plane_distance, 1e-3, math.inf)
        _range("simulator.scene.object_size", s.object_size, 1.0, math.inf)
        _range("simulator.scene.mesh_size", s.mesh_size, 1.0, math.inf)
        _range("simulator.scene.object_height", s.object_height, 0.5, math.inf)
        if not 0 <= s.plane_tilt_deg < 60:
            raise ConfigError(f"simulator.scene.plane_tilt_deg: expected in [0, 60), got {s.plane_tilt_deg}")
        if not 0 < s.volume_near < s.volume_far:
            raise ConfigError(
                f"simulator.scene.volume_near/volume_far: need 0 < near < far, got {s.volume_near}, {s.volume_far}")
        if s.plane_distance[1] > s.volume_far or s.plane_distance[0] - s.object_height[1] < s.volume_near:
            raise ConfigError(
                f"simulator.scene.plane_distance {list(s.plane_distance)} with object_height up to "
                f"{s.object_height[1]} mm leaves the measurement volume [{s.volume_near}, {s.volume_far}] mm")
        _unit("simulator.scene.mesh_fraction", s.mesh_fraction)
        for name in ("march_steps", "refine_steps", "shadow_steps"):
            if int(getattr(s, name)) < 1:
                raise ConfigError(f"simulator.scene.{name}: expected an integer >= 1, got {getattr(s, name)}")
        _positive("simulator.scene.texels_per_pixel", s.texels_per_pixel)
        if not q.steps or any(int(n) < 3 for n in q.steps) or len(set(q.steps)) != len(q.steps):
            raise ConfigError(f"simulator.sequence.steps: expected distinct step counts >= 3, got {list(q.steps)}")
        _positive("simulator.sequence.period", q.period)
        _range("simulator.sequence.period_scale", q.period_scale, 0.05, 20.0)
        shortest = q.period * q.period_scale[0]  # the Gray code must number every period of the finest pattern
        if shortest * 2**q.bits < r.projector_size[0]:
            raise ConfigError(
                f"simulator.sequence.bits: {q.bits} bits x period {shortest:g} (period x period_scale low) = "
                f"{shortest * 2**q.bits:g} projector pixels < projector width {r.projector_size[0]}")
        names = {f"ps{n}" for n in q.steps}
        if q.npr_sequence not in names:
            raise ConfigError(f"simulator.sequence.npr_sequence: {q.npr_sequence!r} is not rendered; one of {sorted(names)}")
        bad = [b for b in q.bracket_sequences if b not in names | {"gray", "gray_inverse", "complementary", "white", "black"}]
        if bad:
            raise ConfigError(f"simulator.sequence.bracket_sequences: unknown {bad}")
        for name in ("pixel_pitch_mm", "focal_mm", "projector_focal_px", "baseline_mm", "working_distance_mm"):
            _positive(f"simulator.rig.{name}", getattr(r, name))
        for name in ("camera_dist", "projector_dist"):
            if len(getattr(r, name)) != 5:
                raise ConfigError(f"simulator.rig.{name}: expected 5 OpenCV coefficients k1 k2 p1 p2 k3")


# ----------------------------------------------------------------------------- helpers


def build_dataclass(cls, data: dict, where: str):
    """``cls`` (a config dataclass) from ``data`` with every key and type checked; errors name ``where.key``."""
    return _build(cls, data, where)


def _build(cls, data: dict, where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(fields)}")
    values = {}
    for name, value in data.items():
        f = fields[name]
        key = f"{where}.{name}"
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{key}: expected a mapping, got {type(value).__name__}")
            values[name] = _build(type(default), dict(value), key)
        else:
            values[name] = _coerce(key, value, default)
    return cls(**values)


def _is_list(value: Any) -> bool:
    """A list, tuple or other sequence (Hydra hands over ``ListConfig``), not a string."""
    return isinstance(value, Sequence) and not isinstance(value, (str, bytes))


def _coerce(key: str, value: Any, default: Any) -> Any:
    if key.split(".")[-1] in _SPANS and _is_list(value):  # a fixed value or [low, high]
        if len(value) != 2:
            raise ConfigError(f"{key}: expected a number or [low, high], got {list(value)}")
        return tuple(_coerce(f"{key}[{i}]", v, 0.0) for i, v in enumerate(value))
    if isinstance(default, tuple):
        if not _is_list(value):
            raise ConfigError(f"{key}: expected a list like {list(default)}, got {value!r}")
        if default and len(default) == 2 and isinstance(default[0], (int, float)) and len(value) != 2 and key.split(".")[-1] in _PAIRS:
            raise ConfigError(f"{key}: expected [low, high], got {list(value)}")
        item = type(default[0]) if default else float
        return tuple(_coerce(f"{key}[{i}]", v, item()) for i, v in enumerate(value))
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if isinstance(default, int):
        if not is_int(value):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if not (is_number(value) and math.isfinite(value)):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


_EFFECT_BOUNDS = {"glare": (0.0, 0.5), "glare_radius": (0.005, 1.0), "bloom": (0.0, 1.0), "bloom_px": (0.3, 20.0),
                  "interreflection": (0.0, 1.0), "interreflection_px": (0.5, 50.0),
                  "interreflection_shift": (0.0, 0.5)}
_SPANS = set(SPAN_KEYS)
_PAIRS = {"albedo", "roughness", "specular", "f0", "coating_albedo", "background_albedo", "ambient", "objects",
          "plane_distance", "object_size", "object_height", "mesh_size", "scratches", "marks_slope", "sensor_size",
          "projector_size", "anisotropy", "period_scale", *_EFFECT_BOUNDS}




def _span(key: str, value: Span, check, *why: str) -> None:
    """``check`` a fixed value, or both ends of a ``[low, high]`` span (and low <= high)."""
    if isinstance(value, tuple):
        for end, v in zip(("[0]", "[1]"), value):
            check(key + end, v, *why)
        if value[0] > value[1]:
            raise ConfigError(f"{key}: expected [low, high] with low <= high, got {list(value)}")
    else:
        check(key, value, *why)


def _positive(key: str, value: float, why: str = "must be > 0") -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{key}: {why}, got {value}")


def _non_negative(key: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{key}: must be >= 0, got {value}")


def _unit(key: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ConfigError(f"{key}: expected in [0, 1], got {value}")


def _range(key: str, pair: tuple, lo: float, hi: float) -> None:
    a, b = pair
    if not (lo <= a <= b <= hi):
        raise ConfigError(f"{key}: expected [low, high] with {lo} <= low <= high <= {hi}, got {list(pair)}")


def _int_range(key: str, pair: tuple, lo: int) -> None:
    a, b = pair
    if not (is_int(a) and is_int(b) and lo <= a <= b):
        raise ConfigError(f"{key}: expected integers [low, high] with {lo} <= low <= high, got {list(pair)}")
