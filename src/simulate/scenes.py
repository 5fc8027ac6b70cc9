"""Scene planning and the height-map grid the renderer traces.

A scene is a background plane at random distance and tilt in front of the
camera, carrying 1-2 objects at random position, orientation and scale
inside the camera's footprint (the measurement volume). :func:`plan_scene`
draws the plan (plain numbers, CPU generator); :func:`build_maps` turns it
into per-texel maps on a square grid covering the footprint in plane
coordinates ``(x, y)`` with height ``z`` along the plane normal (towards the
camera):

``maps (C, G, G)`` channels, see ``CHANNELS``: height (mm), surface slopes
``dz/dx``, ``dz/dy`` (geometry plus machining-mark relief), the shiny
object's albedo / specular strength / roughness / Fresnel F0, the matte
coating albedo, and the background albedo; ``ids (G, G)``: 0 background,
``k`` the k-th object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from .config import SimConfig
from .draw import Draw
from . import shapes
from .shapes import FAMILIES, surface
from .textures import machining_marks, scratch_map, value_noise

__all__ = ["CHANNELS", "ObjectPlan", "SceneMaps", "ScenePlan", "build_maps", "plan_scene", "plane_basis"]

CHANNELS = ("height", "slope_x", "slope_y", "albedo", "specular", "roughness", "f0", "coating", "background")


@dataclass
class ObjectPlan:
    """One object: family, pose on the plane, shape parameters, material."""

    family: str
    centre: tuple[float, float]
    yaw: float
    params: dict
    material: dict
    mesh: int | None = None  # index of a user mesh (family "mesh")


@dataclass
class ScenePlan:
    """Everything random about one scene except the sensor noise."""

    plane_origin: Tensor  # (3,) float64, camera frame: where the camera axis meets the plane
    plane_basis: Tensor  # (3, 3) float64, columns e1, e2, n (n towards the camera)
    grid_origin: tuple[float, float]  # plane (x, y) of texel (0, 0)
    texel: float  # mm per texel
    grid_size: int
    objects: list[ObjectPlan]
    background: dict
    ambient: float
    family: int  # index in the dataset's family list of the first object
    extras: dict = field(default_factory=dict)


@dataclass
class SceneMaps:
    """Texel maps of one scene (see module docstring); ``hmax`` the highest point (mm)."""

    maps: Tensor
    ids: Tensor
    hmax: float


def plane_basis(tilt: float, azimuth: float) -> Tensor:
    """Columns ``e1, e2, n`` of a plane facing the camera, its normal tilted by ``tilt`` rad.

    ``n`` starts as ``-z`` (towards the camera at the origin) and is tilted
    about the in-image axis at ``azimuth``; ``e1 x e2 = n``.
    """
    n = torch.tensor(
        [math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), -math.cos(tilt)], dtype=torch.float64
    )
    ref = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    e1 = torch.linalg.cross(ref, n)
    e1 = e1 / e1.norm()
    e2 = torch.linalg.cross(n, e1)
    return torch.stack([e1, e2, n], dim=1)


def _footprint(origin: Tensor, basis: Tensor, border_rays: Tensor) -> tuple[float, float, float, float]:
    """Plane-coordinate bounding box of where the image border's rays meet the plane."""
    o = -(basis.T @ origin)  # camera centre in plane coordinates
    d = border_rays.to(torch.float64) @ basis  # (M, 3) directions in plane coordinates
    t = -o[2] / d[:, 2]
    xy = o[:2] + t[:, None] * d[:, :2]
    return float(xy[:, 0].min()), float(xy[:, 0].max()), float(xy[:, 1].min()), float(xy[:, 1].max())


def plan_scene(d: Draw, config: SimConfig, border_rays: Tensor, grid_size: int, families: tuple[str, ...],
               n_meshes: int = 0, mesh_extent=None) -> ScenePlan:
    """Draw one scene.

    Args:
        d: the sample's draws (CPU generator).
        config: simulator settings.
        border_rays: (M, 3) camera-frame rays of the image border pixels.
        grid_size: texels per side of the height-map grid.
        families: the dataset's family names (``"mesh"`` allowed when ``n_meshes``).
        n_meshes: number of user meshes available.
        mesh_extent: ``callable(index) -> (half_x, half_y)`` of a user mesh at unit scale.
    """
    sc, mc = config.scene, config.material
    distance = d.span(sc.plane_distance)
    basis = plane_basis(math.radians(d.uniform(0.0, sc.plane_tilt_deg)), d.angle())
    origin = torch.tensor([0.0, 0.0, distance], dtype=torch.float64)
    x_lo, x_hi, y_lo, y_hi = _footprint(origin, basis, border_rays)
    side = max(x_hi - x_lo, y_hi - y_lo) * 1.04
    texel = side / (grid_size - 1)
    gx0 = (x_lo + x_hi) / 2 - side / 2
    gy0 = (y_lo + y_hi) / 2 - side / 2

    objects: list[ObjectPlan] = []
    count = d.integer(*sc.objects)
    use_mesh = n_meshes > 0 and d.chance(sc.mesh_fraction)
    for k in range(1 if use_mesh else count):
        if use_mesh:
            family, mesh = "mesh", d.integer(0, n_meshes - 1)
            params = {"size": d.span(sc.mesh_size), "rotation": [d.uniform() for _ in range(3)]}
            half = mesh_extent(mesh, params)
        else:
            names = [f for f in families if f != "mesh"]
            weights = tuple(w for f, w in zip(families, sc.family_weights) if f != "mesh")
            family, mesh = names[d.weighted(weights)], None
            params = FAMILIES[family].draw(d, d.span(sc.object_size), d.span(sc.object_height))
            half = FAMILIES[family].extent(params)
        radius = math.hypot(*half)
        centre = _place(d, (x_lo, x_hi, y_lo, y_hi), radius, [o.centre for o in objects])
        objects.append(ObjectPlan(family, centre, d.angle(), params, _draw_material(d, config, family, texel), mesh))
    background = {
        "albedo": d.span(mc.background_albedo),
        "specular": mc.background_specular,
        "roughness": mc.background_roughness,
    }
    ambient = d.span(config.camera.ambient)
    first = objects[0].family
    return ScenePlan(origin, basis, (gx0, gy0), texel, grid_size, objects, background, ambient,
                     families.index(first) if first in families else len(families))


def _place(d: Draw, box: tuple[float, float, float, float], radius: float, others: list) -> tuple[float, float]:
    """Object centre inside the footprint (mostly in view), away from earlier objects."""
    x_lo, x_hi, y_lo, y_hi = box
    mx = min(0.6 * radius, 0.45 * (x_hi - x_lo))
    my = min(0.6 * radius, 0.45 * (y_hi - y_lo))
    best, best_gap = None, -1.0
    for _ in range(6):
        c = (d.uniform(x_lo + mx, x_hi - mx), d.uniform(y_lo + my, y_hi - my))
        gap = min((math.dist(c, o) for o in others), default=math.inf)
        if gap > best_gap:
            best, best_gap = c, gap
    return best


def _draw_material(d: Draw, config: SimConfig, family: str, texel: float) -> dict:
    m = config.material
    marks = None
    if family in ("machined", "gear") and d.chance(m.marks_probability):
        marks = {"spacing": max(d.uniform(1.0, 4.0), 3.5 * texel), "slope": d.span(m.marks_slope)}
    return {
        "albedo": d.span(m.albedo),
        "roughness": d.span(m.roughness),
        "specular": d.span(m.specular),
        "f0": d.span(m.f0),
        "coating": d.span(m.coating_albedo),
        "scratches": d.integer(*m.scratches),
        "marks": marks,
    }


def grid_coordinates(plan: ScenePlan, device="cpu") -> tuple[Tensor, Tensor]:
    """Plane coordinates ``(X, Y)`` of every texel, ``(G, G)`` each (row = y, column = x)."""
    G = plan.grid_size
    steps = torch.arange(G, device=device, dtype=torch.float32) * plan.texel
    Y, X = torch.meshgrid(steps + plan.grid_origin[1], steps + plan.grid_origin[0], indexing="ij")
    return X, Y


def build_maps(plan: ScenePlan, d: Draw, config: SimConfig, device="cpu", mesh_objects: bool = False) -> SceneMaps:
    """Rasterise the plan's objects and materials onto the grid (see module docstring).

    ``mesh_objects``: the objects are user meshes (traced elsewhere): only
    their materials are painted, over their footprint, and the height stays 0.
    """
    G = plan.grid_size
    X, Y = grid_coordinates(plan, device)
    maps = torch.zeros(len(CHANNELS), G, G, device=device)
    ids = torch.zeros(G, G, device=device)
    native = shapes.KERNEL.accepts(maps)  # one compiled pass per object paints it (else the torch ops below)
    if not native:  # the compiled pass keeps the machining-mark bumps in the slope channels
        bump_x = torch.zeros(G, G, device=device)
        bump_y = torch.zeros(G, G, device=device)
    bg = plan.background
    maps[CHANNELS.index("background")] = bg["albedo"] * (1 + 0.15 * value_noise(d, (G, G), (4, 9), device)[0])
    var = config.material.variation
    for k, obj in enumerate(plan.objects, start=1):
        rows, cols = _window(plan, obj)
        if rows.stop <= rows.start or cols.stop <= cols.start:
            continue
        wx, wy = X[rows, cols] - obj.centre[0], Y[rows, cols] - obj.centre[1]
        c, s = math.cos(obj.yaw), math.sin(obj.yaw)
        xl, yl = c * wx + s * wy, -s * wx + c * wy
        if mesh_objects:
            height, field = torch.full_like(xl, 1e-3), None  # paint the whole window
        else:
            height, field = surface(obj.family, xl, yl, obj.params)
        shape = tuple(height.shape)
        m = obj.material
        scratches = scratch_map(d, shape, m["scratches"], device)
        tex = value_noise(d, shape, device=device, channels=4)
        if native:
            _paint_native(maps, ids, rows, cols, height, field, tex, scratches, m, var, plan.texel, k, not mesh_objects)
            continue
        win = maps[:, rows, cols]
        own = (height > win[0]) & (height > 0)
        albedo = m["albedo"] * (1 + var * tex[0]) * (1 + 0.8 * scratches)
        rough = (m["roughness"] * (1 + var * tex[1]) * (1 + 1.5 * scratches)).clamp(0.03, 1.0)
        spec = m["specular"] * (1 + 0.5 * var * tex[2]) * (1 - 0.3 * scratches)
        coating = m["coating"] * (1 + 0.03 * tex[3])
        values = {"albedo": albedo.clamp(0, 1), "specular": spec.clamp(min=0), "roughness": rough,
                  "f0": torch.full_like(height, m["f0"]), "coating": coating.clamp(0, 1)}
        if not mesh_objects:
            win[0] = torch.where(own, height, win[0])
        for name, value in values.items():
            ch = CHANNELS.index(name)
            win[ch] = torch.where(own, value, win[ch])
        ids[rows, cols] = torch.where(own, torch.full_like(height, float(k)), ids[rows, cols])
        if m["marks"] is not None and field is not None:
            sx, sy = machining_marks(field, m["marks"]["spacing"], m["marks"]["slope"], plan.texel)
            bump_x[rows, cols] = torch.where(own, sx, bump_x[rows, cols])
            bump_y[rows, cols] = torch.where(own, sy, bump_y[rows, cols])
    if native:
        shapes.SLOPES(maps=maps, texel=plan.texel)
    else:
        gy, gx = torch.gradient(maps[0], spacing=plan.texel)
        maps[1] = gx + bump_x
        maps[2] = gy + bump_y
    return SceneMaps(maps, ids, float(maps[0].max()))


def _paint_native(maps: Tensor, ids: Tensor, rows: slice, cols: slice, height: Tensor,
                  field: Tensor | None, tex: Tensor, scratches: Tensor, material: dict, variation: float, texel: float,
                  k: int, paint_height: bool) -> None:
    """The torch painting of :func:`build_maps` for one object, in one compiled pass over its window."""
    marks = material["marks"] if field is not None else None
    height, tex, scratches = height.contiguous(), tex.contiguous(), scratches.contiguous()
    field = field.contiguous() if marks is not None else None
    shapes.PAINT(maps=maps, ids=ids, r0=rows.start, c0=cols.start, height=height, field=field, tex=tex,
                 scratches=scratches, albedo=material["albedo"], roughness=material["roughness"],
                 specular=material["specular"], f0=material["f0"], coating=material["coating"], variation=variation,
                 marks_spacing=marks["spacing"] if marks else 1.0, marks_slope=marks["slope"] if marks else 0.0,
                 texel=texel, id=float(k), paint_height=int(paint_height))


def _window(plan: ScenePlan, obj: ObjectPlan) -> tuple[slice, slice]:
    """Texel rows/columns covering the object's bounding circle."""
    if obj.family == "mesh":
        radius = obj.params["radius"]
    else:
        radius = math.hypot(*FAMILIES[obj.family].extent(obj.params)) * 1.05 + 2 * plan.texel
    G = plan.grid_size
    c0 = (obj.centre[0] - plan.grid_origin[0]) / plan.texel
    r0 = (obj.centre[1] - plan.grid_origin[1]) / plan.texel
    span = radius / plan.texel
    cols = slice(max(0, int(math.floor(c0 - span))), min(G, int(math.ceil(c0 + span)) + 1))
    rows = slice(max(0, int(math.floor(r0 - span))), min(G, int(math.ceil(r0 + span)) + 1))
    return rows, cols
