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
from src.utils.kernels import KERNELS, Buffer, Dim, Float, Floats, Stride, Threads

__all__ = ["KERNEL", "native_available", "set_native_shading", "shade_native"]

# The optional compiled shading stage (setup.py, ``_shading_kernel.c``); ``render.TwinRenderer.shade`` is the reference.
# ``KERNEL.accepts(...)`` says whether it applies.
KERNEL = KERNELS.register("shading", f"{__package__}._shading_kernel", "SHINYSCAN_NATIVE_SHADING")
_f32 = lambda name, *shape, **kw: Buffer(name, torch.float32, shape, **kw)  # noqa: E731
_SHADE = KERNEL.function(
    "shade", _f32("points", "B", "N", 3), _f32("normals", "B", "N", 3), _f32("plane_xy", "B", "N", 2),
    Buffer("ids", torch.int64, ("B", "N")), Buffer("shadowed", torch.bool, ("B", "N")),
    _f32("materials", "B", 6, "G", "G", dense_from=1), Stride("materials", 0),
    _f32("scale", "B"), _f32("shift", "B", 2),
    _f32("bg_specular", "B"), _f32("bg_roughness", "B"), _f32("ambient", "B"),
    *(_f32(n, "B", "N") for n in ("shiny", "shiny_ambient", "diffuse", "diffuse_ambient", "projector_x")),
    Dim("B"), Dim("N"), Dim("G"), Floats("light", 3), Float("working_distance"), Floats("lens", 10), Floats("R", 9),
    Floats("T", 3), Float("width"), Float("height"), Threads())


def native_available() -> bool:
    """Whether CPU renders shade in the compiled kernel: built and not switched off."""
    return KERNEL.available()


def set_native_shading(enabled: bool) -> bool:
    """Switch the compiled shading stage on or off; returns the previous setting."""
    return KERNEL.set_enabled(enabled)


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
    G = materials.shape[-1]
    if materials.ndim == 4 and materials.stride()[1:] != (G * G, G, 1):
        materials = materials.contiguous()
    B, N = ids.shape[:2]
    outs = {n: torch.empty(B, N, dtype=torch.float32)
            for n in ("shiny", "shiny_ambient", "diffuse", "diffuse_ambient", "projector_x")}
    proj = rig.projector
    (fx, skew, cx), (_, fy, cy), _ = proj.K.tolist()
    pw, ph = proj.size
    _SHADE(points=points.contiguous(), normals=normals.contiguous(), plane_xy=plane_xy.contiguous(),
           ids=ids.to(torch.int64).contiguous(), shadowed=shadowed.to(torch.bool).contiguous(), materials=materials,
           scale=scale.reshape(-1).contiguous(), shift=shift.reshape(-1, 2).contiguous(),
           bg_specular=bg_specular.reshape(-1).float().contiguous(),
           bg_roughness=bg_roughness.reshape(-1).float().contiguous(), ambient=ambient.reshape(-1).float().contiguous(),
           **outs, light=light.tolist(), working_distance=float(working_distance),
           lens=(fx, fy, skew, cx, cy, *proj.dist.tolist()), R=rig.R.reshape(-1).tolist(), T=rig.T.reshape(-1).tolist(),
           width=float(pw), height=float(ph))
    return tuple(outs.values())
