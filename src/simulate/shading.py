"""The compiled CPU shading stage (``_shading_kernel.c``): materials, GGX lobe and projector coordinate per pixel.

``TwinRenderer.shade`` is the reference (and the GPU path): some fifty
full-size torch ops per scene. On the CPU the same model runs in one pass over
the pixels; maps agree with the torch stage to float rounding (torch's ``pow``
is a library call, the kernel multiplies), tested in
``tests/test_simulate_shading_kernel.py``. Off with ``set_native_shading(False)``
or ``SHINYSCAN_NATIVE_SHADING=0``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from src.structured_light.geometry import Rig
from src.structured_light.native import NativeSwitch

__all__ = ["native_available", "native_applies", "set_native_shading", "shade_native"]

try:  # optional (setup.py); built by `pip install -e .` where a C compiler exists
    from . import _shading_kernel
except ImportError:  # pragma: no cover
    _shading_kernel = None
_switch = NativeSwitch(_shading_kernel, "SHINYSCAN_NATIVE_SHADING")


def native_available() -> bool:
    """Whether CPU renders shade in the compiled kernel: built and not switched off."""
    return _switch.available()


def set_native_shading(enabled: bool) -> bool:
    """Switch the compiled shading stage on or off; returns the previous setting."""
    return _switch.set(enabled)


def native_applies(*tensors: Tensor) -> bool:
    """The kernel takes float32 CPU tensors that need no gradient, with at least one pixel."""
    return _switch.takes(*tensors)


def shade_native(points: Tensor, normals: Tensor, plane_xy: Tensor, ids: Tensor, shadowed: Tensor, materials: Tensor,
                 scale: Tensor, shift: Tensor, bg_specular: Tensor, bg_roughness: Tensor, ambient: Tensor,
                 light: Tensor, working_distance: float, rig: Rig) -> tuple[Tensor, ...]:
    """``(shiny, shiny_ambient, diffuse, diffuse_ambient, projector_x)``, each ``(B, N)``.

    Args:
        points, normals: ``(B, N, 3)`` camera frame hits and unit normals.
        plane_xy: ``(B, N, 2)`` plane coordinates of the hits (material lookup).
        ids: ``(B, N)`` long, 0 the background plane; shadowed: ``(B, N)`` bool.
        materials: ``(B, 6, G, G)`` material channels (``scenes.CHANNELS[3:]``), any item stride.
        scale, shift: the grid frame, ``(B, 1)`` and ``(B, 2)`` (``heightfield.GridFrame``).
        bg_specular, bg_roughness, ambient: ``(B,)`` per scene.
        light: ``(3,)`` projector centre, camera frame; working_distance: mm (falloff 1 there).
        rig: the projector model and the camera-to-projector ``R``, ``T``.
    """
    B, N = ids.shape
    G = materials.shape[-1]
    if points.shape != (B, N, 3) or normals.shape != (B, N, 3) or plane_xy.shape != (B, N, 2) \
            or shadowed.shape != (B, N) or materials.shape[1:] != (6, G, G):
        raise ValueError(f"shade_native: points {tuple(points.shape)}, normals {tuple(normals.shape)}, plane_xy "
                         f"{tuple(plane_xy.shape)}, ids {tuple(ids.shape)}, shadowed {tuple(shadowed.shape)}, "
                         f"materials {tuple(materials.shape)} do not fit (B, N, 3), (B, N, 2), (B, N), (B, 6, G, G)")
    if materials.stride()[1:] != (G * G, G, 1):
        materials = materials.contiguous()
    keep = [t.contiguous() for t in (points, normals, plane_xy)] + [
        ids.to(torch.int64).contiguous(), shadowed.to(torch.bool).contiguous(), scale.reshape(-1).contiguous(),
        shift.reshape(-1, 2).contiguous(), bg_specular.reshape(-1).float().contiguous(),
        bg_roughness.reshape(-1).float().contiguous(), ambient.reshape(-1).float().contiguous()]
    outs = [torch.empty(B, N, dtype=torch.float32) for _ in range(5)]
    proj = rig.projector
    (fx, skew, cx), (_, fy, cy), _ = proj.K.tolist()
    lens = (fx, fy, skew, cx, cy, *proj.dist.tolist())
    pw, ph = proj.size
    _shading_kernel.shade(
        *(t.data_ptr() for t in keep[:5]), materials.data_ptr(), materials.stride(0), *(t.data_ptr() for t in keep[5:]),
        *(t.data_ptr() for t in outs), B, N, G, tuple(float(v) for v in light.tolist()), float(working_distance),
        tuple(float(v) for v in lens), tuple(rig.R.reshape(-1).tolist()), tuple(rig.T.reshape(-1).tolist()),
        float(pw), float(ph), torch.get_num_threads())
    return tuple(outs)
