"""Reflectance: Lambert plus a specular lobe (GGX / Cook-Torrance by default) with Schlick Fresnel.

``shading`` is the radiance the camera sees per unit projector intensity,
normalised so a white Lambertian facing the projector at the working
distance gives 1:

    S = (albedo + pi * specular * D F G / (4 cos_l cos_v)) * cos_l * (d0 / d)^2

with ``D`` the GGX (Trowbridge-Reitz) distribution of ``alpha = roughness^2``,
``G`` Smith's separable shadowing in Schlick's form (``k = alpha / 2``) and
``F`` Schlick's Fresnel from the metal's ``f0``. A smooth metal's lobe is
hundreds of times brighter than its diffuse part: that is what saturates.

Other highlight families (``family_lobe``; ``material.lobes``): Blinn-Phong
(exponent ``2 / alpha^2 - 2``: a highlight without GGX's long tail), Ward's
anisotropic Gaussian lobe and anisotropic GGX ("brushed" metal), both with
``alpha_x, alpha_y = alpha (1 + a), alpha (1 - a)`` along a tangent direction.

Shapes: directions ``(..., 3)`` unit vectors, maps ``(...)``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["family_lobe", "fresnel_schlick", "ggx_distribution", "lobe_terms", "shading", "smith_g1"]


def ggx_distribution(cos_h: Tensor, alpha: Tensor) -> Tensor:
    """GGX normal distribution ``D(h)`` for ``cos_h = n.h``."""
    a2 = alpha * alpha
    denom = cos_h * cos_h * (a2 - 1) + 1
    return a2 / (math.pi * denom * denom)


def smith_g1(cos: Tensor, alpha: Tensor) -> Tensor:
    """Schlick-GGX masking of one direction (``k = alpha / 2``)."""
    k = alpha / 2
    return cos / (cos * (1 - k) + k)


def fresnel_schlick(cos_d: Tensor, f0: Tensor) -> Tensor:
    """Schlick's Fresnel reflectance at ``cos_d = v.h``."""
    return f0 + (1 - f0) * (1 - cos_d).clamp(0.0, 1.0) ** 5


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def lobe_terms(normal: Tensor, to_camera: Tensor, to_light: Tensor, roughness: Tensor, f0: Tensor) -> tuple[Tensor, Tensor]:
    """``(cos_l, lobe)``: the light's cosine and the specular lobe ``pi D F G / (4 cos_l cos_v)``.

    Shared by both twins (the matte twin only drops the lobe's weight on the
    coated objects), so it is evaluated once per scene.
    """
    cos_l = _dot(normal, to_light).clamp(min=0.0)
    cos_v = _dot(normal, to_camera).clamp(min=1e-4)
    half = to_light + to_camera
    half = half / half.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    cos_h = _dot(normal, half).clamp(min=0.0)
    cos_d = _dot(to_camera, half).clamp(min=0.0)
    alpha = (roughness * roughness).clamp(min=1e-4)
    k = alpha / 2
    # G / (4 cos_l cos_v) written without the divisions, which are 0/0 at grazing angles.
    visibility = 1.0 / ((cos_l * (1 - k) + k) * (cos_v * (1 - k) + k))
    lobe = ggx_distribution(cos_h, alpha) * fresnel_schlick(cos_d, f0) * visibility * (math.pi / 4)
    return cos_l, lobe


def family_lobe(family: str, normal: Tensor, to_camera: Tensor, to_light: Tensor, roughness: Tensor, f0: Tensor,
                tangent: Tensor | None = None, anisotropy: float = 0.0) -> tuple[Tensor, Tensor]:
    """``(cos_l, lobe)`` of one highlight family (``"ggx"`` is :func:`lobe_terms`).

    Args:
        family: ``ggx``, ``blinn_phong``, ``ward`` or ``brushed`` (anisotropic GGX).
        normal, to_camera, to_light: unit vectors ``(..., 3)``.
        roughness, f0: material maps ``(...)``.
        tangent: unit vectors ``(..., 3)`` perpendicular to ``normal``, the direction
            of the larger roughness (``ward`` and ``brushed`` need it).
        anisotropy: ``a`` in ``[0, 1)``: ``alpha_x, alpha_y = alpha (1 + a), alpha (1 - a)``.
    """
    if family == "ggx":
        return lobe_terms(normal, to_camera, to_light, roughness, f0)
    cos_l = _dot(normal, to_light).clamp(min=0.0)
    cos_v = _dot(normal, to_camera).clamp(min=1e-4)
    half = to_light + to_camera
    half = half / half.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    cos_h = _dot(normal, half).clamp(min=0.0)
    fresnel = fresnel_schlick(_dot(to_camera, half).clamp(min=0.0), f0)
    alpha = (roughness * roughness).clamp(min=1e-4)
    k = alpha / 2
    visibility = 1.0 / ((cos_l * (1 - k) + k) * (cos_v * (1 - k) + k))
    if family == "blinn_phong":
        n = (2.0 / (alpha * alpha) - 2.0).clamp(min=1.0)
        d = (n + 2) / (2 * math.pi) * cos_h.clamp(min=1e-12) ** n
        return cos_l, d * fresnel * visibility * (math.pi / 4)
    if family not in ("ward", "brushed"):
        raise ValueError(f"family_lobe: unknown highlight family {family!r}; known: ggx, blinn_phong, ward, brushed")
    if tangent is None:
        raise ValueError(f"family_lobe: the {family!r} lobe needs a tangent field")
    bitangent = torch.cross(normal, tangent, dim=-1)
    ax, ay = alpha * (1 + anisotropy), (alpha * (1 - anisotropy)).clamp(min=1e-3)
    x, y = _dot(half, tangent) / ax, _dot(half, bitangent) / ay
    if family == "ward":  # pi x Ward's BRDF; the sqrt(cos_l cos_v) pole clamped at grazing angles
        lobe = torch.exp(-(x * x + y * y) / (cos_h * cos_h).clamp(min=1e-6)) / (
            4 * ax * ay * torch.sqrt((cos_l * cos_v).clamp(min=1e-2)))
        return cos_l, lobe * fresnel
    d = 1.0 / (math.pi * ax * ay * (x * x + y * y + cos_h * cos_h).clamp(min=1e-12) ** 2)
    return cos_l, d * fresnel * visibility * (math.pi / 4)


def shading(normal: Tensor, to_camera: Tensor, to_light: Tensor, falloff: Tensor, albedo: Tensor,
            specular: Tensor, roughness: Tensor, f0: Tensor) -> Tensor:
    """Radiance per unit projector intensity (see module docstring); 0 where the light is behind.

    Args:
        normal, to_camera, to_light: unit vectors ``(..., 3)``.
        falloff: ``(d0 / d)^2`` of the projector distance ``(...)``.
        albedo, specular, roughness, f0: material maps ``(...)``.
    """
    cos_l, lobe = lobe_terms(normal, to_camera, to_light, roughness, f0)
    return (albedo + specular * lobe) * cos_l * falloff
