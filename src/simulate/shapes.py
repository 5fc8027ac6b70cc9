"""Procedural object families as height fields over the background plane.

Each family stands for one of the paper's object classes and is a 2.5-D
solid: ``height(x, y) >= 0`` in millimetres above the plane in the object's
own frame (x along its length, centred), 0 outside it. Anything under the top
surface is solid down to the plane, so silhouettes are walls; the camera and
projector look from 20-35 deg off the plane normal, where undercuts would be
hidden anyway.

- ``blade``: aero-engine blade lying on the plane: a cambered NACA-style
  airfoil swept along the span with linear twist, taper and bow, and a
  serrated root block.
- ``gear``: a bicycle cassette (stacked toothed discs, small ones on top,
  splined bore) or a spur gear (teeth, hub boss, bore with keyway, pocketed
  web, lightening holes).
- ``machined``: a block (steps, pockets, holes, counterbores, chamfers), a
  flange disc (bolt circle, bore, boss) or a stepped shaft lying on its side.
- ``freeform``: statue-like superquadric lobes with random bumps.

A family has ``draw(d, size, height) -> params`` (plain floats from
:class:`Draw`), ``extent(params) -> (half_x, half_y)`` and
``surface(x, y, params) -> (height, marks)`` where ``marks`` is the scalar
field whose level lines the machining marks follow (None: no marks).

:func:`surface` evaluates a family on the CPU in the compiled kernel
(``_shapes_kernel.c``: one pass over the window instead of a torch op per
feature), the torch code elsewhere and as the reference; heights agree to float
rounding (``tests/test_simulate_shapes_kernel.py``). Off with
``set_native_shapes(False)`` or ``SHINYSCAN_NATIVE_SHAPES=0``.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import torch
from torch import Tensor

from src.utils.kernels import KERNELS, Buffer, Dim, Float, Int

from .draw import Draw

__all__ = ["FAMILIES", "Family", "KERNEL", "PAINT", "SCRATCHES", "SLOPES", "UPSAMPLE", "native_available",
           "set_native_shapes", "surface"]

# The optional compiled passes (setup.py, ``_shapes_kernel.c``): the families' surfaces here, and for
# ``scenes.build_maps`` and ``textures`` the painting, slopes, scratches and noise upsampling; the torch code is the
# reference. ``KERNEL.accepts(...)`` says whether a pass applies.
KERNEL = KERNELS.register("shapes", f"{__package__}._shapes_kernel", "SHINYSCAN_NATIVE_SHAPES")
_MAP_CHANNELS = 9  # scenes.CHANNELS, the layout the kernel writes
_f32 = lambda name, *shape, **kw: Buffer(name, torch.float32, shape, **kw)  # noqa: E731
_SURFACE = KERNEL.function(
    "surface", Int("kind", 0, 6), Buffer("params", torch.float64, ("P",)), Dim("P"), _f32("x", "N"), _f32("y", "N"),
    Dim("N"), _f32("height", "N"), _f32("field", "N"))
PAINT = KERNEL.function(  # one object's window of the scene maps
    "paint", _f32("maps", _MAP_CHANNELS, "G", "G"), _f32("ids", "G", "G"), Dim("G"), Int("r0", 0), Int("c0", 0),
    Dim("h"), Dim("w"), _f32("height", "h", "w"), _f32("field", "h", "w", optional=True), _f32("tex", 4, "h", "w"),
    _f32("scratches", "h", "w"), *(Float(n) for n in ("albedo", "roughness", "specular", "f0", "coating", "variation",
                                                      "marks_spacing", "marks_slope", "texel", "id")),
    Int("paint_height", 0, 1))
UPSAMPLE = KERNEL.function(  # textures.value_noise's full-size pass
    "upsample", _f32("lattice", 1, "C", "LH", "LW"), Dim("C"), Dim("LH"), Dim("LW"), _f32("out", "C", "H", "W"),
    Dim("H"), Dim("W"), Float("gain"), Float("lo"), Float("hi"))
SCRATCHES = KERNEL.function(  # textures.scratch_map
    "scratches", _f32("out", "H", "W"), Dim("H"), Dim("W"), _f32("ends", "K", 4), Dim("K"))
SLOPES = KERNEL.function(  # the height gradient added to the bumps in the slope channels
    "slopes", _f32("maps", _MAP_CHANNELS, "G", "G"), Dim("G"), Float("texel"))


class Family(NamedTuple):
    """One object family: parameter draw, half extents, height-field surface."""

    draw: Callable[[Draw, float, float], dict]
    extent: Callable[[dict], tuple[float, float]]
    surface: Callable[[Tensor, Tensor, dict], tuple[Tensor, Tensor | None]]


def _smoothstep(edge0: float, edge1: float, x: Tensor) -> Tensor:
    t = ((x - edge0) / (edge1 - edge0)).clamp(0.0, 1.0)
    return t * t * (3 - 2 * t)


def _chamfer(depth_inside: Tensor, width: float) -> Tensor:
    """0 at the outline rising linearly to 1 at ``width`` inside (a 45-deg chamfer profile)."""
    if width <= 0:
        return (depth_inside > 0).to(depth_inside.dtype)
    return (depth_inside / width).clamp(0.0, 1.0)


def _rounded_box(x: Tensor, y: Tensor, half_x: float, half_y: float, radius: float) -> Tensor:
    """Signed distance to a rounded rectangle (negative inside), mm."""
    radius = min(radius, half_x, half_y)
    qx = x.abs() - half_x + radius
    qy = y.abs() - half_y + radius
    outside = torch.sqrt(qx.clamp(min=0) ** 2 + qy.clamp(min=0) ** 2)
    return outside + torch.minimum(torch.maximum(qx, qy), torch.zeros_like(qx)) - radius


def _tooth_profile(phi: Tensor, teeth: int, phase: float) -> Tensor:
    """1 on a tooth, 0 in a gap, smooth flanks; ``phi`` polar angle."""
    f = torch.frac((phi / (2 * math.pi)) * teeth + phase + 10.0)
    q = (f - 0.5).abs() * 2  # 0 at the tooth centre, 1 mid-gap
    return 1 - _smoothstep(0.35, 0.8, q)


# ----------------------------------------------------------------------------- blade


def _blade_draw(d: Draw, size: float, height: float) -> dict:
    span = size * d.uniform(0.72, 0.85)
    chord = size * d.uniform(0.24, 0.38)
    return {
        "span": span,
        "chord": chord,
        "taper": d.uniform(0.55, 0.95),
        "twist0": math.radians(d.uniform(-12, 12)),
        "twist": math.radians(d.uniform(15, 50)) * d.sign(),
        "camber": d.uniform(0.04, 0.11) * d.sign(),
        "thickness": d.uniform(0.06, 0.13),
        "bow": d.uniform(-0.12, 0.12) * chord,
        "root_length": size - span,
        "root_width": chord * d.uniform(1.05, 1.3),
        "root_height": d.uniform(0.55, 0.9),
        "serration": d.uniform(0.0, 0.08) * chord,
        "max_height": height,
    }


def _blade_extent(p: dict) -> tuple[float, float]:
    return (p["span"] + p["root_length"]) / 2, max(p["chord"], p["root_width"]) / 2 + abs(p["bow"])


def _blade_section(s: Tensor, p: dict) -> tuple[Tensor, Tensor, Tensor]:
    chord = p["chord"] * (1 - (1 - p["taper"]) * s)
    twist = p["twist0"] + p["twist"] * s
    offset = p["bow"] * (2 * s - 1) ** 2
    return chord, twist, offset


def _naca(u: Tensor) -> Tensor:
    u = u.clamp(0.0, 1.0)
    return 5 * (0.2969 * u.sqrt() - 0.126 * u - 0.3516 * u**2 + 0.2843 * u**3 - 0.1036 * u**4)


def _blade_camber_z(u: Tensor, chord: Tensor, camber: float) -> tuple[Tensor, Tensor]:
    return 4 * camber * chord * u * (1 - u), 4 * camber * chord * (1 - 2 * u)


def _blade_surface(x: Tensor, y: Tensor, p: dict) -> tuple[Tensor, None]:
    span, root = p["span"], p["root_length"]
    x0 = -(span + root) / 2 + root  # airfoil from x0 (root side) to x0 + span
    s = ((x - x0) / span).clamp(0.0, 1.0)
    chord, twist, offset = _blade_section(s, p)
    cos_t, sin_t = torch.cos(twist), torch.sin(twist)
    # Solve Y(u) = y for the chord coordinate u by Newton: Y is monotonic for
    # twist < 60 deg and camber < 12 %, so a few steps converge everywhere.
    u = ((y - offset) / (chord * cos_t) + 0.5).clamp(-0.2, 1.2)
    for _ in range(5):
        zc, dzc = _blade_camber_z(u, chord, p["camber"])
        Y = chord * (u - 0.5) * cos_t - zc * sin_t + offset
        dY = chord * cos_t - dzc * sin_t
        u = (u - (Y - y) / dY).clamp(-0.2, 1.2)
    inside = (u >= 0) & (u <= 1) & (x >= x0) & (x <= x0 + span)
    zc, dzc = _blade_camber_z(u, chord, p["camber"])
    Z = chord * (u - 0.5) * sin_t + zc * cos_t
    slope = (chord * sin_t + dzc * cos_t) / (chord * cos_t - dzc * sin_t)
    half = 0.5 * p["thickness"] * chord * _naca(u) * torch.sqrt(1 + slope**2)  # vertical half-thickness
    top, bottom = Z + half, Z - half
    # The blade rests on its lowest point; the drop below the section is solid.
    base = torch.where(inside, bottom, torch.full_like(bottom, math.inf)).amin() if inside.any() else top.new_tensor(0.0)
    h_blade = torch.where(inside, top - base, torch.zeros_like(top))
    peak = h_blade.amax().clamp(min=1e-6)
    scale = min(1.0, p["max_height"] / float(peak))  # squash very tall blades into the volume
    h_blade = h_blade * scale
    # Root block with fir-tree-like serrated flanks and a chamfered top.
    root_x0 = -(span + root) / 2
    centre_y = p["bow"]
    half_w = p["root_width"] / 2 + p["serration"] * torch.sin(2 * math.pi * (x - root_x0) / max(root / 3, 1e-3))
    depth_x = torch.minimum(x - root_x0, x0 + 0.02 * span - x)
    depth = torch.minimum(depth_x, half_w - (y - centre_y).abs())
    h_root = p["root_height"] * float(peak) * scale * _chamfer(depth, 0.04 * p["chord"])
    return torch.maximum(h_blade, h_root.clamp(min=0)), None


# ----------------------------------------------------------------------------- gear / cassette


def _gear_draw(d: Draw, size: float, height: float) -> dict:
    radius = size / 2
    if d.chance(0.55):
        discs = d.integer(4, 9)
        teeth_max = d.integer(28, 42)
        step = d.integer(2, 4)
        teeth = [max(11, teeth_max - k * step) for k in range(discs)]
        stack = min(height, radius * 0.8)
        pitch = stack / discs
        return {
            "kind": "cassette",
            "radius": radius,
            "teeth": teeth,
            "phases": [d.uniform() for _ in range(discs)],
            "depth": 0.42 * 2 * math.pi * radius / teeth_max,
            "disc": pitch * d.uniform(0.4, 0.65),
            "pitch": pitch,
            "bore": radius * teeth[-1] / teeth_max * d.uniform(0.45, 0.7),
            "splines": d.integer(8, 14),
        }
    teeth = d.integer(18, 60)
    thick = height * d.uniform(0.35, 0.8)
    hub = radius * d.uniform(0.25, 0.42)
    return {
        "kind": "spur",
        "radius": radius,
        "teeth": [teeth],
        "phases": [d.uniform()],
        "depth": 0.45 * 2 * math.pi * radius / teeth,
        "thick": thick,
        "hub": hub,
        "hub_height": thick * d.uniform(1.0, 1.35),
        "bore": hub * d.uniform(0.35, 0.65),
        "keyway": d.chance(0.6),
        "web": d.uniform(0.35, 0.7) if d.chance(0.5) else 1.0,
        "holes": d.integer(4, 7) if d.chance(0.5) else 0,
        "hole_phase": d.angle(),
        "bevel": d.uniform(0.0, 0.25),
    }


def _gear_extent(p: dict) -> tuple[float, float]:
    return p["radius"], p["radius"]


def _gear_surface(x: Tensor, y: Tensor, p: dict) -> tuple[Tensor, Tensor]:
    r = torch.sqrt(x * x + y * y)
    phi = torch.atan2(y, x)
    h = torch.zeros_like(r)
    teeth0 = p["teeth"][0]
    if p["kind"] == "cassette":
        for k, (n, ph) in enumerate(zip(p["teeth"], p["phases"])):
            rk = p["radius"] * n / teeth0
            outline = rk - p["depth"] * (1 - _tooth_profile(phi, n, ph))
            inside = outline - r
            top = (k + 1) * p["pitch"] - (p["pitch"] - p["disc"])
            bevel = 1 - 0.35 * (1 - _chamfer(inside, 0.5 * p["disc"]))
            h = torch.where(inside > 0, torch.maximum(h, top * bevel), h)
        bore = p["bore"] * (1 + 0.06 * torch.sign(torch.sin(p["splines"] * phi)))
        h = torch.where(r < bore, torch.zeros_like(h), h)
        return h, r
    outline = p["radius"] - p["depth"] * (1 - _tooth_profile(phi, teeth0, p["phases"][0]))
    inside = outline - r
    edge = 1 - p["bevel"] * (1 - _chamfer(inside, 0.6 * p["depth"]))
    h = torch.where(inside > 0, p["thick"] * edge, h)
    web_lo, web_hi = p["hub"] * 1.15, (p["radius"] - p["depth"]) * 0.85
    if p["web"] < 1.0 and web_hi > web_lo:
        h = torch.where((r > web_lo) & (r < web_hi), h * p["web"], h)
    if p["holes"]:
        rc = (web_lo + web_hi) / 2
        rh = min((web_hi - web_lo) * 0.35, rc * math.pi / p["holes"] * 0.6)
        for j in range(p["holes"]):
            a = p["hole_phase"] + 2 * math.pi * j / p["holes"]
            dist = torch.sqrt((x - rc * math.cos(a)) ** 2 + (y - rc * math.sin(a)) ** 2)
            h = torch.where(dist < rh, torch.zeros_like(h), h)
    h = torch.where(r < p["hub"], torch.full_like(h, p["hub_height"]) * (1 - 0.15 * (1 - _chamfer(p["hub"] - r, 0.08 * p["hub"]))), h)
    hole = r < p["bore"]
    if p["keyway"]:
        hole = hole | ((y.abs() < 0.25 * p["bore"]) & (x > 0) & (x < p["bore"] * 1.3))
    h = torch.where(hole, torch.zeros_like(h), h)
    return h, r


# ----------------------------------------------------------------------------- machined


def _machined_draw(d: Draw, size: float, height: float) -> dict:
    kind = ("block", "disc", "shaft")[d.weighted((0.45, 0.3, 0.25))]
    half = size / 2
    if kind == "shaft":
        segments = d.integer(1, 4)
        r_max = min(height / 2, half * 0.35)
        radii = [r_max * d.uniform(0.55, 1.0) for _ in range(segments)]
        cuts = sorted(d.uniform(-0.8, 0.8) * half for _ in range(segments - 1))
        return {"kind": kind, "half": half, "radii": radii, "cuts": cuts, "chamfer": d.uniform(0.02, 0.1) * r_max}
    if kind == "disc":
        bolts = d.integer(3, 8) if d.chance(0.8) else 0
        return {
            "kind": kind, "half": half, "height": height * d.uniform(0.25, 0.6),
            "chamfer": d.uniform(0.0, 0.06) * half,
            "bore": half * d.uniform(0.15, 0.35), "counterbore": d.uniform(1.2, 1.6) if d.chance(0.5) else 0.0,
            "boss": d.uniform(1.3, 1.8) if d.chance(0.5) else 0.0, "boss_radius": half * d.uniform(0.45, 0.6),
            "bolts": bolts, "bolt_radius": half * d.uniform(0.72, 0.85), "bolt_size": half * d.uniform(0.05, 0.1),
            "bolt_phase": d.angle(),
        }
    half_y = half * d.uniform(0.35, 0.9)
    h = height * d.uniform(0.4, 0.9)
    holes = []
    for _ in range(d.integer(0, 5)):
        holes.append({
            "x": d.uniform(-0.7, 0.7) * half, "y": d.uniform(-0.6, 0.6) * half_y,
            "r": min(half, half_y) * d.uniform(0.08, 0.25), "kind": d.integer(0, 2), "depth": d.uniform(0.3, 0.7),
        })
    return {
        "kind": kind, "half": half, "half_y": half_y, "height": h,
        "corner": d.uniform(0.0, 0.3) * half_y, "chamfer": d.uniform(0.0, 0.1) * half_y,
        "step": d.uniform(-0.2, 0.5) * half if d.chance(0.5) else None, "step_height": d.uniform(0.4, 0.8),
        "pocket": (d.uniform(-0.4, 0.4) * half, d.uniform(-0.3, 0.3) * half_y, d.uniform(0.15, 0.35) * half,
                   d.uniform(0.15, 0.4) * half_y, d.uniform(0.3, 0.7)) if d.chance(0.4) else None,
        "holes": holes,
        "marks": ("parallel", "arcs")[d.integer(0, 1)], "marks_angle": d.angle(),
        "arc_centre": (d.uniform(-1, 1) * half, d.sign() * d.uniform(1.2, 2.0) * half),
    }


def _machined_extent(p: dict) -> tuple[float, float]:
    if p["kind"] == "shaft":
        return p["half"], max(p["radii"])
    if p["kind"] == "disc":
        return p["half"], p["half"]
    return p["half"], p["half_y"]


def _machined_surface(x: Tensor, y: Tensor, p: dict) -> tuple[Tensor, Tensor]:
    if p["kind"] == "shaft":
        h = torch.zeros_like(x)
        edges = [-p["half"], *p["cuts"], p["half"]]
        for r, lo, hi in zip(p["radii"], edges[:-1], edges[1:]):
            # A cylinder lying on the plane, chamfered at both ends of the segment.
            depth = torch.minimum(x - lo, hi - x)
            rr = r - p["chamfer"] * (1 - _chamfer(depth, p["chamfer"]))
            seg = torch.where((depth > 0) & (y.abs() < rr), rr + torch.sqrt((rr**2 - y**2).clamp(min=0)), torch.zeros_like(x))
            h = torch.maximum(h, seg)
        return h, x
    if p["kind"] == "disc":
        r = torch.sqrt(x * x + y * y)
        h = p["height"] * _chamfer(p["half"] - r, p["chamfer"]) * (r < p["half"])
        if p["boss"]:
            boss = (r < p["boss_radius"]).to(h.dtype) * p["height"] * p["boss"] * _chamfer(p["boss_radius"] - r, p["chamfer"] + 0.5)
            h = torch.maximum(h, boss)
        for j in range(p["bolts"]):
            a = p["bolt_phase"] + 2 * math.pi * j / p["bolts"]
            dist = torch.sqrt((x - p["bolt_radius"] * math.cos(a)) ** 2 + (y - p["bolt_radius"] * math.sin(a)) ** 2)
            h = torch.where(dist < p["bolt_size"], torch.zeros_like(h), h)
        if p["counterbore"]:
            h = torch.where(r < p["bore"] * p["counterbore"], h.clamp(max=p["height"] * 0.6), h)
        h = torch.where(r < p["bore"], torch.zeros_like(h), h)
        return h, r
    sd = _rounded_box(x, y, p["half"], p["half_y"], p["corner"])
    h = p["height"] * (1 - 0.5 * (1 - _chamfer(-sd, p["chamfer"]))) * (sd < 0)
    if p["step"] is not None:
        h = torch.where(x > p["step"], h.clamp(max=p["height"] * p["step_height"]), h)
    if p["pocket"] is not None:
        px, py, hx, hy, depth = p["pocket"]
        pocket = _rounded_box(x - px, y - py, hx, hy, 0.3 * min(hx, hy)) < 0
        h = torch.where(pocket, h.clamp(max=p["height"] * (1 - depth)), h)
    for hole in p["holes"]:
        dist = torch.sqrt((x - hole["x"]) ** 2 + (y - hole["y"]) ** 2)
        rim = 1 - 0.6 * (1 - _chamfer(dist - hole["r"], 0.15 * hole["r"]))  # chamfered rim
        h = torch.where(dist < hole["r"] * 1.15, h * rim, h)
        if hole["kind"] == 0:  # through hole
            h = torch.where(dist < hole["r"], torch.zeros_like(h), h)
        elif hole["kind"] == 1:  # blind hole
            h = torch.where(dist < hole["r"], h * (1 - hole["depth"]), h)
        else:  # counterbore over a through hole
            h = torch.where(dist < hole["r"] * 1.6, h.clamp(max=p["height"] * (1 - 0.5 * hole["depth"])), h)
            h = torch.where(dist < hole["r"] * 0.6, torch.zeros_like(h), h)
    if p["marks"] == "parallel":
        a = p["marks_angle"]
        return h, x * math.cos(a) + y * math.sin(a)
    cx, cy = p["arc_centre"]
    return h, torch.sqrt((x - cx) ** 2 + (y - cy) ** 2)


# ----------------------------------------------------------------------------- freeform


def _freeform_draw(d: Draw, size: float, height: float) -> dict:
    half = size / 2
    lobes = [{
        "x": 0.0, "y": 0.0, "a": half, "b": half * d.uniform(0.45, 1.0), "h": height * d.uniform(0.6, 1.0),
        "p": d.uniform(1.6, 4.0), "q": d.uniform(1.3, 3.0), "angle": 0.0,
    }]
    for _ in range(d.integer(0, 2)):
        a = half * d.uniform(0.25, 0.5)
        lobes.append({
            "x": d.uniform(-0.5, 0.5) * half, "y": d.uniform(-0.4, 0.4) * lobes[0]["b"], "a": a,
            "b": a * d.uniform(0.5, 1.0), "h": height * d.uniform(0.4, 1.0), "p": d.uniform(1.6, 3.0),
            "q": d.uniform(1.3, 2.5), "angle": d.angle(),
        })
    bumps = [(d.uniform(-0.8, 0.8) * half, d.uniform(-0.8, 0.8) * lobes[0]["b"], d.uniform(0.06, 0.2) * size,
              d.uniform(-0.25, 0.25) * height) for _ in range(d.integer(4, 14))]
    return {"half": half, "lobes": lobes, "bumps": bumps}


def _freeform_extent(p: dict) -> tuple[float, float]:
    reach = max(max(abs(l["x"]) + l["a"], abs(l["y"]) + l["a"]) for l in p["lobes"])
    return reach, reach


def _superquadric(x: Tensor, y: Tensor, lobe: dict) -> Tensor:
    c, s = math.cos(lobe["angle"]), math.sin(lobe["angle"])
    u = ((x - lobe["x"]) * c + (y - lobe["y"]) * s) / lobe["a"]
    v = (-(x - lobe["x"]) * s + (y - lobe["y"]) * c) / lobe["b"]
    rho = (u.abs().clamp(min=1e-9) ** lobe["p"] + v.abs().clamp(min=1e-9) ** lobe["p"]) ** (1 / lobe["p"])
    return lobe["h"] * (1 - rho.clamp(max=1.0) ** lobe["q"]).clamp(min=0) ** (1 / lobe["q"])


def _freeform_surface(x: Tensor, y: Tensor, p: dict) -> tuple[Tensor, None]:
    h = torch.zeros_like(x)
    for lobe in p["lobes"]:
        h = torch.maximum(h, _superquadric(x, y, lobe))
    inside = h > 0
    relief = torch.zeros_like(x)
    for bx, by, sigma, amp in p["bumps"]:
        relief = relief + amp * torch.exp(-((x - bx) ** 2 + (y - by) ** 2) / (2 * sigma**2))
    # Bumps fade out towards the silhouette so the object still meets the plane.
    weight = _smoothstep(0.0, 0.25 * max(l["h"] for l in p["lobes"]), h)
    return torch.where(inside, (h + relief * weight).clamp(min=0), h), None


FAMILIES: dict[str, Family] = {
    "blade": Family(_blade_draw, _blade_extent, _blade_surface),
    "gear": Family(_gear_draw, _gear_extent, _gear_surface),
    "machined": Family(_machined_draw, _machined_extent, _machined_surface),
    "freeform": Family(_freeform_draw, _freeform_extent, _freeform_surface),
}


# ----------------------------------------------------------------------------- compiled CPU pass


def native_available() -> bool:
    """Whether CPU renders evaluate the families in the compiled kernel: built and not switched off."""
    return KERNEL.available()


def set_native_shapes(enabled: bool) -> bool:
    """Switch the compiled family surfaces (and the texture and painting passes of
    ``scenes.build_maps``) on or off; returns the previous setting."""
    return KERNEL.set_enabled(enabled)


# Kernel family codes (``_shapes_kernel.c``) and the flat parameter layout each one reads.
_BLADE, _CASSETTE, _SPUR, _SHAFT, _DISC, _BLOCK, _FREEFORM = range(7)
_BLADE_KEYS = ("span", "chord", "taper", "twist0", "twist", "camber", "thickness", "bow", "root_length", "root_width",
               "root_height", "serration", "max_height")


_MAX_FEATURES, _MAX_LOBES = 64, 16  # the kernel's fixed tables (_shapes_kernel.c)


def _fits_the_kernel(family: str, p: dict) -> bool:
    """Whether the object's feature counts fit the kernel's tables (else the torch code evaluates it)."""
    if family == "gear":  # tooth discs; a spur gear's lightening holes
        return len(p["teeth"]) <= _MAX_FEATURES and p.get("holes", 0) <= _MAX_FEATURES
    if family == "machined" and p["kind"] == "disc":  # bolt holes (a block's holes and a shaft's segments: no table)
        return p["bolts"] <= _MAX_FEATURES
    if family == "freeform":
        return len(p["lobes"]) <= _MAX_LOBES
    return True


def _pack(family: str, p: dict) -> tuple[int, list[float]]:
    """``(kernel family code, flat parameters)`` of one object."""
    if family == "blade":
        return _BLADE, [p[k] for k in _BLADE_KEYS]
    if family == "gear" and p["kind"] == "cassette":
        discs = [v for n, ph in zip(p["teeth"], p["phases"]) for v in (n, ph)]
        return _CASSETTE, [p["radius"], p["depth"], p["disc"], p["pitch"], p["bore"], p["splines"], len(p["teeth"]), *discs]
    if family == "gear":
        return _SPUR, [p["radius"], p["depth"], p["teeth"][0], p["phases"][0], p["thick"], p["hub"], p["hub_height"],
                       p["bore"], float(p["keyway"]), p["holes"], p["web"], p["hole_phase"], p["bevel"]]
    if family == "machined" and p["kind"] == "shaft":
        edges = [-p["half"], *p["cuts"], p["half"]]
        segments = [v for r, lo, hi in zip(p["radii"], edges[:-1], edges[1:]) for v in (r, lo, hi)]
        return _SHAFT, [p["half"], p["chamfer"], len(p["radii"]), *segments]
    if family == "machined" and p["kind"] == "disc":
        return _DISC, [p["half"], p["height"], p["chamfer"], p["bore"], p["counterbore"], p["boss"], p["boss_radius"],
                       p["bolts"], p["bolt_radius"], p["bolt_size"], p["bolt_phase"]]
    if family == "machined":
        step = p["step"] is not None
        pocket = p["pocket"] if p["pocket"] is not None else (0.0,) * 5
        holes = [v for h in p["holes"] for v in (h["x"], h["y"], h["r"], h["kind"], h["depth"])]
        return _BLOCK, [p["half"], p["half_y"], p["height"], p["corner"], p["chamfer"], float(step),
                        p["step"] if step else 0.0, p["step_height"], float(p["pocket"] is not None), *pocket,
                        float(p["marks"] == "arcs"), p["marks_angle"], *p["arc_centre"], len(p["holes"]), *holes]
    if family == "freeform":
        lobes = [v for lobe in p["lobes"] for v in (lobe["x"], lobe["y"], lobe["a"], lobe["b"], lobe["h"], lobe["p"],
                                                      lobe["q"], lobe["angle"])]
        bumps = [v for bump in p["bumps"] for v in bump]
        return _FREEFORM, [len(p["lobes"]), len(p["bumps"]), max(lobe["h"] for lobe in p["lobes"]), *lobes, *bumps]
    raise ValueError(f"shapes: no compiled surface for family {family!r}")


def surface(family: str, x: Tensor, y: Tensor, params: dict) -> tuple[Tensor, Tensor | None]:
    """``FAMILIES[family].surface(x, y, params)``: heights ``(h, w)`` at object coordinates ``x, y``
    ``(h, w)`` and the machining-mark field (None: the family has none); the compiled pass on the CPU."""
    if not KERNEL.accepts(x, y) or family not in FAMILIES or not _fits_the_kernel(family, params):
        return FAMILIES[family].surface(x, y, params)
    code, flat = _pack(family, params)
    xc, yc = x.contiguous(), y.contiguous()
    height, field = torch.empty_like(xc), torch.empty_like(xc)
    _SURFACE(kind=code, params=torch.tensor(flat, dtype=torch.float64), x=xc.view(-1), y=yc.view(-1),
             height=height.view(-1), field=field.view(-1))
    return height, (None if code in (_BLADE, _FREEFORM) else field)
