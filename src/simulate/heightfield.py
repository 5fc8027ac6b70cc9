"""Batched ray casting of height fields: camera hits and projector shadows.

Rays are traced in plane coordinates (``z`` = height above the background
plane). A camera ray crosses the slab ``0 <= z <= hmax`` between entering at
``z = hmax`` and meeting the plane at ``z = 0``; it is sampled uniformly
(``steps`` samples), the first sample below the surface brackets the hit,
and regula falsi refines it. Shadow rays run from each hit towards the
projector centre until they leave the slab; any sample below the surface
means the projector cannot see the point. Heights are read by bilinear
``grid_sample`` (outside the grid: 0, the bare plane).

Culling (CPU): a ray whose path through the slab stays outside every
object's bounding box meets the bare plane (camera ray) or nothing (shadow
ray), so only the others are marched; on a GPU marching everything at once
is faster than compacting.

On the CPU (float32) both run in a compiled kernel (``_heightfield_kernel.c``,
optional, built at install): the same samples, brackets and culling, one ray at
a time, stopping at the first hit; the torch code below is the reference and
the GPU path (``native_available``, ``set_native_rays``). The same switch
covers the kernel's small passes: ``rotate`` (rays into plane coordinates),
``object_boxes`` and ``surface_native`` (hit points, normals and object ids of
``TwinRenderer.geometry``).

Shapes: maps ``(B, C, G, G)``; rays ``(B, N, 3)``; per-scene values ``(B,)``;
object boxes ``(B, M, 4)`` as ``x_lo, x_hi, y_lo, y_hi`` (NaN rows unused).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from src.utils.kernels import KERNELS, Buffer, Const, Dim, Float, Int, Size, Stride, Threads

__all__ = ["GridFrame", "native_available", "object_boxes", "sample_maps", "segment_hits_boxes", "set_native_rays",
           "rotate", "shadow", "surface_native", "trace"]

# The optional compiled ray caster (setup.py, ``_heightfield_kernel.c``); the torch functions below are the reference.
_KERNEL = KERNELS.register("heightfield", f"{__package__}._heightfield_kernel", "SHINYSCAN_NATIVE_RAYS")
_f32 = lambda name, *shape, **kw: Buffer(name, torch.float32, shape, **kw)  # noqa: E731
_SCENE = (_f32("height", "B", 1, "G", "G", dense_from=1), Stride("height", 0), _f32("scale", "B"),
          _f32("shift", "B", 2), _f32("hmax", "B"), _f32("boxes", "B", "M", 4, optional=True))
_TRACE = _KERNEL.function(
    "trace", *_SCENE, _f32("origin", "B", 3), _f32("dirs", "B", "N", 3), Const(0), _f32("t", "B", "N"),
    Dim("B"), Dim("N"), Dim("G"), Size("boxes", 1), Int("steps", 1), Int("refine", 0), Threads())
_SHADOW = _KERNEL.function(
    "shadow", *_SCENE, _f32("points", "B", "N", 3), _f32("light", "B", 3), _f32("texel", "B"),
    Buffer("out", torch.bool, ("B", "N")), Dim("B"), Dim("N"), Dim("G"), Size("boxes", 1), Int("steps", 1), Const(0),
    Threads())
_ROTATE_EACH = _KERNEL.function(  # one vector set per item
    "rotate", _f32("out", "B", "N", 3), _f32("vectors", "B", "N", 3), _f32("matrices", "B", 3, 3), Dim("B"), Dim("N"),
    Stride("vectors", 0))
_ROTATE_SHARED = _KERNEL.function(  # one vector set for every item
    "rotate", _f32("out", "B", "N", 3), _f32("vectors", "N", 3), _f32("matrices", "B", 3, 3), Dim("B"), Dim("N"),
    Const(0))
_ID_EXTENTS = _KERNEL.function(
    "id_extents", _f32("out", "B", "K", 4), _f32("ids", "B", "G", "G", dense_from=1), Dim("B"), Dim("G"), Dim("K"),
    Stride("ids", 0))
_SURFACE = _KERNEL.function(
    "surface", _f32("t", "B", "N"), _f32("origin", "B", 3), _f32("dirs", "B", "N", 3),
    _f32("slopes", "B", 2, "G", "G", dense_from=1), Stride("slopes", 0), _f32("ids", "B", "G", "G", dense_from=1),
    Stride("ids", 0), _f32("scale", "B"), _f32("shift", "B", 2), _f32("basis", "B", 3, 3), _f32("plane_origin", "B", 3),
    *(_f32(n, "B", "N", 3) for n in ("hit", "points", "normals")), Buffer("ids_out", torch.int64, ("B", "N")),
    Dim("B"), Dim("N"), Dim("G"), Float("foreground_height"), Threads())


def native_available() -> bool:
    """Whether CPU float32 ray casting runs in the compiled kernel (``_heightfield_kernel.c``):
    each ray marches only until its first hit. Off with ``set_native_rays(False)`` or
    ``SHINYSCAN_NATIVE_RAYS=0``."""
    return _KERNEL.available()


def set_native_rays(enabled: bool) -> bool:
    """Switch the compiled ray caster on or off; returns the previous setting."""
    return _KERNEL.set_enabled(enabled)


def _scene_terms(height: Tensor, frame: "GridFrame", hmax: Tensor, boxes: Tensor | None) -> dict[str, Tensor | None]:
    """Per-scene arguments of both ray kernels (their layout is checked by the signature)."""
    return {"height": height, "scale": frame.scale.reshape(-1).contiguous(), "shift": frame.shift.contiguous(),
            "hmax": hmax.contiguous(), "boxes": None if boxes is None else boxes.contiguous()}


class GridFrame:
    """Where each scene's grid lies on its plane: ``origin (B, 2)`` of texel (0, 0), ``texel (B,)`` mm."""

    def __init__(self, origin: Tensor, texel: Tensor, size: int) -> None:
        self.origin, self.texel, self.size = origin, texel, size
        # grid_sample coordinate = plane coordinate * scale + shift (align_corners=True)
        self.scale = (2.0 / (texel * (size - 1)))[:, None]  # (B, 1)
        self.shift = -origin * self.scale - 1.0  # (B, 2)

    def row(self, b: int) -> "GridFrame":
        """The frame of scene ``b`` alone (batch of one)."""
        return GridFrame(self.origin[b:b + 1], self.texel[b:b + 1], self.size)

    def normalise(self, xy: Tensor) -> Tensor:
        """Plane points ``(B, ..., 2)`` -> ``grid_sample`` coordinates ``(B, ..., 2)``."""
        shape = (xy.shape[0],) + (1,) * (xy.ndim - 2) + (2,)
        return torch.addcmul(self.shift.view(shape), xy, self.scale.view(shape[:-1] + (1,)))

    def direction(self, dxy: Tensor) -> Tensor:
        """Plane direction ``(B, ..., 2)`` -> grid-coordinate direction."""
        return dxy * self.scale.view((dxy.shape[0],) + (1,) * (dxy.ndim - 1))


def _ray_grid(start: Tensor, delta: Tensor, k: Tensor) -> Tensor:
    """Grid coordinates ``start + k * delta``: ``(B, N, 2)`` x ``(K,)`` -> ``(B, N, K, 2)``.

    Written per coordinate into one buffer: the fused broadcast is several
    times slower on the CPU.
    """
    B, N, _ = start.shape
    out = torch.empty(B, N, k.numel(), 2, device=start.device, dtype=start.dtype)
    for c in range(2):
        torch.addcmul(start[..., c:c + 1], delta[..., c:c + 1], k, out=out[..., c])
    return out


def _heights(height: Tensor, grid: Tensor) -> Tensor:
    """Bilinear height at grid coordinates ``(B, N, K, 2)`` -> ``(B, N, K)`` (0 outside the grid)."""
    return F.grid_sample(height, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[:, 0]


def sample_maps(maps: Tensor, frame: GridFrame, xy: Tensor, mode: str = "bilinear") -> Tensor:
    """All channels at plane points ``xy (B, N, 2)`` -> ``(B, C, N)`` (border values outside)."""
    grid = frame.normalise(xy)[:, :, None, :]
    return F.grid_sample(maps, grid, mode=mode, padding_mode="border", align_corners=True)[..., 0]


def object_boxes(ids: Tensor, frame: GridFrame, count: int) -> Tensor:
    """Plane-coordinate bounding boxes ``(B, count, 4)`` of objects ``1..count`` in id maps ``(B, G, G)``.

    One texel of margin; objects that cover no texel get NaN boxes (never hit).
    """
    B, G, _ = ids.shape
    if _KERNEL.accepts(ids) and count > 0 and ids.stride()[1:] == (G, 1):
        extents = torch.empty(B, count, 4)  # rows lo hi, columns lo hi; G, -G, G, -G where absent
        _ID_EXTENTS(out=extents, ids=ids)
        r_lo, r_hi, c_lo, c_hi = (extents[..., i] for i in range(4))
        t, o = frame.texel[:, None], frame.origin[:, None, :]
        box = torch.stack([o[..., 0] + (c_lo - 1) * t, o[..., 0] + (c_hi + 1) * t,
                           o[..., 1] + (r_lo - 1) * t, o[..., 1] + (r_hi + 1) * t], -1)
        return torch.where((r_hi >= 0)[..., None], box, torch.full_like(box, float("nan")))
    out = torch.full((B, max(count, 1), 4), float("nan"), device=ids.device)
    for k in range(1, count + 1):
        own = ids == k
        rows, cols = own.any(dim=2), own.any(dim=1)  # (B, G)
        ar = torch.arange(G, device=ids.device, dtype=torch.float32)
        big = torch.tensor(float(G), device=ids.device)
        r_lo = torch.where(rows, ar, big).amin(1) - 1
        r_hi = torch.where(rows, ar, -big).amax(1) + 1
        c_lo = torch.where(cols, ar, big).amin(1) - 1
        c_hi = torch.where(cols, ar, -big).amax(1) + 1
        t, o = frame.texel, frame.origin
        box = torch.stack([o[:, 0] + c_lo * t, o[:, 0] + c_hi * t, o[:, 1] + r_lo * t, o[:, 1] + r_hi * t], -1)
        out[:, k - 1] = torch.where(rows.any(1)[:, None], box, torch.full_like(box, float("nan")))
    return out


def segment_hits_boxes(a: Tensor, b: Tensor, boxes: Tensor) -> Tensor:
    """True where the bounding box of segment ``a -> b`` (plane xy, ``(B, N, 2)``) meets a box ``(B, M, 4)``."""
    lo = torch.minimum(a, b)
    hi = torch.maximum(a, b)
    hit = torch.zeros(a.shape[:2], dtype=torch.bool, device=a.device)
    for m in range(boxes.shape[1]):
        box = boxes[:, m, None, :]  # (B, 1, 4); NaN compares False
        hit |= (hi[..., 0] >= box[..., 0]) & (lo[..., 0] <= box[..., 1]) & (hi[..., 1] >= box[..., 2]) & (
            lo[..., 1] <= box[..., 3])
    return hit


def _compact(fn, active: Tensor | None, fill: Tensor, *per_ray: Tensor, **per_scene) -> Tensor:
    """Run ``fn`` on the active rays of each scene only; inactive rays keep ``fill``."""
    if active is None:
        return fn(*per_ray, **per_scene)
    out = fill.clone()
    for b in range(active.shape[0]):
        idx = active[b].nonzero().squeeze(1)
        if idx.numel() == 0:
            continue
        rows = [r[b:b + 1, idx] for r in per_ray]
        scene = {k: v.row(b) if isinstance(v, GridFrame) else v[b:b + 1] if isinstance(v, Tensor) else v
                 for k, v in per_scene.items()}
        out[b, idx] = fn(*rows, **scene)[0]
    return out


def trace(height: Tensor, frame: GridFrame, origin: Tensor, dirs: Tensor, hmax: Tensor,
          steps: int = 28, refine: int = 5, boxes: Tensor | None = None) -> Tensor:
    """Ray parameter ``t (B, N)`` of the first surface hit of rays ``origin + t * dirs``.

    Args:
        height: (B, 1, G, G) height maps, mm.
        frame: the grids' placement.
        origin: (B, 3) ray origin (the camera centre), plane coordinates, above the slab.
        dirs: (B, N, 3) ray directions, plane coordinates, pointing down (``dirs_z < 0``).
        hmax: (B,) slab top (above the highest texel).
        steps: uniform samples across the slab; refine: regula-falsi iterations.
        boxes: (B, M, 4) object boxes to cull against (None: march every ray).
    """
    if _KERNEL.accepts(height, origin, dirs, hmax, boxes):
        t = torch.empty(dirs.shape[:2], dtype=torch.float32)
        _TRACE(**_scene_terms(height, frame, hmax, boxes), origin=origin.contiguous(), dirs=dirs.contiguous(), t=t,
               steps=steps, refine=refine)
        return t
    oz = origin[:, 2:3]
    t_top = (hmax[:, None] - oz) / dirs[..., 2]
    t_plane = -oz / dirs[..., 2]
    active = None
    if boxes is not None:
        o = origin[:, None, :2]
        active = segment_hits_boxes(o + t_top[..., None] * dirs[..., :2], o + t_plane[..., None] * dirs[..., :2], boxes)
    return _compact(_trace_dense, active, t_plane, dirs, t_top, t_plane, height=height, frame=frame, origin=origin,
                    hmax=hmax, steps=steps, refine=refine)


def _trace_dense(dirs, t_top, t_plane, *, height, frame, origin, hmax, steps, refine):
    oz = origin[:, 2:3]
    dz = dirs[..., 2]
    g0 = frame.normalise(origin[:, None, :2])  # (B, 1, 2)
    gd = frame.direction(dirs[..., :2])  # (B, N, 2)
    k = torch.linspace(0.0, 1.0, steps + 1, device=dirs.device, dtype=dirs.dtype)
    start = torch.addcmul(g0, t_top[..., None], gd)  # (B, N, 2)
    delta = (t_plane - t_top)[..., None] * gd
    grid = _ray_grid(start, delta, k)  # (B, N, K+1, 2)
    # The sample heights run linearly from hmax to 0 for every ray of a scene.
    z = hmax[:, None, None] * (1.0 - k)
    f = z - _heights(height, grid)
    f[..., -1] = f[..., -1].clamp(max=0.0)  # the plane itself always stops the ray
    first = torch.argmax((f <= 0).to(torch.uint8), dim=-1).clamp(min=1)[..., None]
    kk = k.expand_as(f)
    k_a, k_b = kk.gather(-1, first - 1)[..., 0], kk.gather(-1, first)[..., 0]
    f_a, f_b = f.gather(-1, first - 1)[..., 0], f.gather(-1, first)[..., 0]
    t_a = t_top + (t_plane - t_top) * k_a
    t_b = t_top + (t_plane - t_top) * k_b
    for _ in range(refine):
        t_m = t_a + (t_b - t_a) * (f_a / (f_a - f_b).clamp(min=1e-12))
        grid_m = torch.addcmul(g0, t_m[..., None], gd)[:, :, None, :]
        f_m = oz + t_m * dz - _heights(height, grid_m)[..., 0]
        above = f_m > 0
        t_a, f_a = torch.where(above, t_m, t_a), torch.where(above, f_m, f_a)
        t_b, f_b = torch.where(above, t_b, t_m), torch.where(above, f_b, f_m)
    return t_a + (t_b - t_a) * (f_a / (f_a - f_b).clamp(min=1e-12))


def rotate(matrices: Tensor, vectors: Tensor) -> Tensor | None:
    """``matrices (B, 3, 3) @ vectors`` per item, ``vectors (B, N, 3)`` or ``(N, 3)`` shared by every item,
    in the compiled kernel (``render._mat_vec``'s sum order), or None where it does not apply."""
    if not _KERNEL.accepts(matrices, vectors) or vectors.shape[-1] != 3:
        return None
    B, N = matrices.shape[0], vectors.shape[-2]
    if vectors.ndim == 3 and vectors.shape[0] != B:
        return None
    out = torch.empty(B, N, 3)
    (_ROTATE_EACH if vectors.ndim == 3 else _ROTATE_SHARED)(out=out, vectors=vectors.contiguous(),
                                                            matrices=matrices.contiguous())
    return out


def surface_native(t: Tensor, origin: Tensor, dirs: Tensor, slopes: Tensor, ids: Tensor, frame: GridFrame, basis: Tensor,
                   plane_origin: Tensor, foreground_height: float) -> tuple[Tensor, Tensor, Tensor, Tensor] | None:
    """``(hit, points, normals, ids)`` of camera rays that met the height field at ``t``, or None where
    the compiled kernel does not apply (the caller then runs the torch reference, ``TwinRenderer.geometry``).

    Shapes: ``t (B, N)``; ``origin (B, 3)``, ``dirs (B, N, 3)`` plane coordinates; ``slopes (B, 2, G, G)``;
    ``ids (B, G, G)`` float object ids; ``basis (B, 3, 3)`` plane axes as columns and ``plane_origin (B, 3)``
    in the camera frame. Returns ``hit (B, N, 3)`` plane coordinates, ``points`` and unit ``normals``
    ``(B, N, 3)`` in the camera frame, ``ids (B, N)`` long (0 below ``foreground_height``): bilinear
    slopes and nearest ids as ``sample_maps`` (border padding), to float rounding.
    """
    if not _KERNEL.accepts(slopes, t, origin, dirs, ids, basis, plane_origin):
        return None
    B, N = t.shape
    hit, points, normals = (torch.empty(B, N, 3) for _ in range(3))
    ids_out = torch.empty(B, N, dtype=torch.int64)
    _SURFACE(t=t.contiguous(), origin=origin.contiguous(), dirs=dirs.contiguous(), slopes=slopes, ids=ids,
             scale=frame.scale.reshape(-1).contiguous(), shift=frame.shift.contiguous(), basis=basis.contiguous(),
             plane_origin=plane_origin.contiguous(), hit=hit, points=points, normals=normals, ids_out=ids_out,
             foreground_height=float(foreground_height))
    return hit, points, normals, ids_out


def shadow(height: Tensor, frame: GridFrame, points: Tensor, light: Tensor, hmax: Tensor,
           steps: int = 16, boxes: Tensor | None = None) -> Tensor:
    """True where the segment from ``points (B, N, 3)`` to ``light (B, 3)`` passes under the surface.

    Samples start 1.5 texels (horizontally) away from the point, so a surface
    facing the light does not shadow itself through interpolation error.
    ``boxes`` as in :func:`trace`.
    """
    if _KERNEL.accepts(height, points, light, hmax, boxes, frame.texel):
        out = torch.empty(points.shape[:2], dtype=torch.bool)
        _SHADOW(**_scene_terms(height, frame, hmax, boxes), points=points.contiguous(), light=light.contiguous(),
                texel=frame.texel.contiguous(), out=out, steps=steps)
        return out
    L = light[:, None, :] - points
    s_top = (((hmax[:, None] + 1e-3) - points[..., 2]) / L[..., 2].clamp(min=1e-9)).clamp(min=0)
    active = None
    if boxes is not None:
        active = segment_hits_boxes(points[..., :2], points[..., :2] + s_top[..., None] * L[..., :2], boxes)
    fill = torch.zeros(points.shape[:2], dtype=torch.bool, device=points.device)
    return _compact(_shadow_dense, active, fill, points, L, s_top, height=height, frame=frame, steps=steps)


def _shadow_dense(points, L, s_top, *, height, frame, steps):
    lxy = torch.sqrt(L[..., 0] ** 2 + L[..., 1] ** 2).clamp(min=1e-9)
    s_start = torch.minimum(1.5 * frame.texel[:, None] / lxy, s_top)
    k = torch.linspace(0.0, 1.0, steps, device=points.device, dtype=points.dtype)
    gp = frame.normalise(points[..., :2])
    gl = frame.direction(L[..., :2])
    start = torch.addcmul(gp, s_start[..., None], gl)
    delta = (s_top - s_start)[..., None] * gl
    grid = _ray_grid(start, delta, k)
    z0 = points[..., 2] + s_start * L[..., 2]
    dz = (s_top - s_start) * L[..., 2]
    z = torch.addcmul(z0[..., None], dz[..., None], k)
    bias = 0.25 * frame.texel[:, None, None]
    under = (z + bias) < _heights(height, grid)
    return under.any(dim=-1) & (s_top > 0)
