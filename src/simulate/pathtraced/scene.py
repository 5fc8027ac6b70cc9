"""The twin's scenes as Mitsuba scenes: height-field meshes, metals, the rig's camera and projector.

:func:`export_meshes` turns a scene's texel maps (``scenes.build_maps``) into
triangle meshes in the camera frame (mm): one vertex per texel at its height
above the background plane, two triangles per texel quad, each triangle given
to the object its corners touch (part ``k`` for object ``k``, part 0 the
plane), vertex normals from the slope maps (so machining-mark relief shades as
on the fast twin) and texture coordinates on the grid. :func:`scene_dict`
dresses the parts:

- shiny twin: objects are ``roughconductor`` (Mitsuba's conductor data, see
  ``config.METALS``) with GGX alpha per texel from the fast twin's roughness
  map, or a brushed finish (anisotropic alpha along the object's own x axis),
  blended with a little Lambertian scatter (the twin's per-object albedo);
- matte twin: the same geometry, objects ``diffuse`` with the coating albedo;
- both: the background plane ``diffuse`` with the twin's background albedo map.

The camera is the rig's pinhole (OpenCV axes: world = camera frame, x right,
y down, z forward) rendered over a margin wide enough to warp it to the rig's
lens distortion afterwards; the projector is Mitsuba's ``projector`` emitter at
the rig's pose and field of view, scaled so a white Lambertian facing it at the
working distance has radiance 1 (the fast twin's shading unit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from src.structured_light.geometry import Rig

from ..scenes import CHANNELS, SceneMaps, ScenePlan, grid_coordinates
from .config import METALS, PathTracedConfig

__all__ = ["CAMERA_LOOK_AT", "MeshPart", "ObjectFinish", "draw_finishes", "export_meshes", "projector_frame",
           "scene_dict"]

_CH = {name: i for i, name in enumerate(CHANNELS)}


@dataclass
class MeshPart:
    """One triangle mesh: ``vertices (V, 3)`` camera-frame mm, ``faces (F, 3)``, ``normals (V, 3)``,
    ``uv (V, 2)`` grid texture coordinates, ``label`` 0 = plane, k = object k."""

    label: int
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray


@dataclass
class ObjectFinish:
    """The path-traced material of one object: metal, brushing, Lambertian share."""

    metal: str
    anisotropy: float  # alpha_u / alpha_v; 1 = isotropic
    diffuse: float  # Lambertian weight under the lobe


def export_meshes(plan: ScenePlan, maps: SceneMaps) -> list[MeshPart]:
    """Triangle meshes of the plane (part 0) and each object present (see module docstring)."""
    G = plan.grid_size
    X, Y = grid_coordinates(plan)
    m = maps.maps.double()
    local = torch.stack([X.double(), Y.double(), m[_CH["height"]]], -1).reshape(-1, 3)
    basis, origin = plan.plane_basis.double(), plan.plane_origin.double()
    points = (origin + local @ basis.T).numpy()
    n_local = torch.stack([-m[_CH["slope_x"]], -m[_CH["slope_y"]], torch.ones_like(m[0])], -1).reshape(-1, 3)
    normals = (torch.nn.functional.normalize(n_local, dim=-1) @ basis.T).numpy()
    rows, cols = np.mgrid[0:G, 0:G]
    uv = np.stack([(cols + 0.5) / G, (rows + 0.5) / G], -1).reshape(-1, 2)
    index = np.arange(G * G).reshape(G, G)
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]
    # a -> b runs along +x, b -> c along +y: (b - a) x (c - a) = e1 x e2 = n, towards the camera
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    ids = maps.ids.round().long().numpy().reshape(-1)
    owner = ids[faces].max(axis=1)
    parts = []
    for label in np.unique(owner):
        sub = faces[owner == label]
        used, inverse = np.unique(sub, return_inverse=True)
        parts.append(MeshPart(int(label), points[used].astype(np.float32), inverse.reshape(-1, 3).astype(np.uint32),
                              normals[used].astype(np.float32), uv[used].astype(np.float32)))
    return parts


def draw_finishes(plan: ScenePlan, config: PathTracedConfig, generator: np.random.Generator) -> list[ObjectFinish]:
    """One :class:`ObjectFinish` per object of ``plan``, drawn from ``generator``."""
    weights = np.asarray(config.metal_weights, dtype=np.float64)
    out = []
    for obj in plan.objects:
        metal = config.metals[int(generator.choice(len(weights), p=weights / weights.sum()))]
        brushed = generator.random() < config.anisotropic_probability
        ratio = float(generator.uniform(*config.anisotropy)) if brushed else 1.0
        out.append(ObjectFinish(metal, ratio, min(1.0, float(obj.material["albedo"]) * config.diffuse_scale)))
    return out


def _bitmap(mi, values: np.ndarray) -> dict:
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(values, dtype=np.float32)[..., None]),
            "raw": True, "filter_type": "bilinear", "wrap_mode": "clamp"}


def _conductor_constants(mi, metal: str) -> tuple[float, float]:
    """``(eta, k)`` of ``metal`` in the camera's band (the green channel of Mitsuba's RGB data)."""
    spec = METALS[metal]
    if not isinstance(spec, str):
        return spec
    params = mi.traverse(mi.load_dict({"type": "conductor", "material": spec}))
    return float(params["eta.value"][1]), float(params["k.value"][1])


def _shiny_bsdf(mi, obj, finish: ObjectFinish, maps: SceneMaps, config: PathTracedConfig, label: int) -> dict:
    eta, k = _conductor_constants(mi, finish.metal)
    rough = maps.maps[_CH["roughness"]].double().numpy()
    mine = maps.ids.round().long().numpy() == label
    base = float(obj.material["roughness"]) * config.roughness_scale
    if finish.anisotropy > 1.0:
        s = math.sqrt(finish.anisotropy)
        conductor = {"type": "roughconductor", "distribution": "ggx", "eta": eta, "k": k,
                     "alpha_u": base**2 * s, "alpha_v": base**2 / s}
    else:  # per-texel roughness; texels off the object keep its own value (bilinear lookups at its rim)
        alpha = (np.where(mine, rough, float(obj.material["roughness"])) * config.roughness_scale) ** 2
        conductor = {"type": "roughconductor", "distribution": "ggx", "eta": eta, "k": k,
                     "alpha": _bitmap(mi, np.clip(alpha, 1e-4, 1.0))}
    if finish.diffuse <= 0:
        return conductor
    return {"type": "blendbsdf", "weight": finish.diffuse, "a": conductor,
            "b": {"type": "diffuse", "reflectance": 1.0}}


def _mesh(mi, name: str, part: MeshPart, bsdf: dict, yaw: float | None = None):
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh(name, len(part.vertices), len(part.faces), has_vertex_normals=True, has_vertex_texcoords=True,
                   props=props)
    params = mi.traverse(mesh)
    uv = part.uv
    if yaw is not None:  # texture axes along the object's own x, y: a brushed finish follows the part
        c, s = math.cos(yaw), math.sin(yaw)
        uv = np.stack([c * uv[:, 0] + s * uv[:, 1], -s * uv[:, 0] + c * uv[:, 1]], -1).astype(np.float32)
    array, index = _buffer_types(mi)
    params["vertex_positions"] = array(part.vertices.ravel())
    params["vertex_normals"] = array(part.normals.ravel())
    params["vertex_texcoords"] = array(uv.ravel())
    params["faces"] = index(part.faces.ravel())
    params.update()
    return mesh


def _buffer_types(mi):
    import drjit as dr

    if mi.variant().startswith("scalar"):
        return dr.scalar.ArrayXf, dr.scalar.ArrayXu
    return mi.Float, mi.UInt32


# Mitsuba ``look_at`` of the camera: world = camera frame with OpenCV axes (image y down)
CAMERA_LOOK_AT = {"origin": [0.0, 0.0, 0.0], "target": [0.0, 0.0, 1.0], "up": [0.0, -1.0, 0.0]}


def projector_frame(rig: Rig) -> dict:
    """Mitsuba ``look_at`` arguments of the projector: its centre, along its +z, image y down."""
    R = rig.R.double()
    centre = -(R.T @ rig.T.double())
    return {"origin": centre.tolist(), "target": (centre + R[2]).tolist(), "up": (-R[1]).tolist()}


def scene_dict(mi, plan: ScenePlan, maps: SceneMaps, parts: list[MeshPart], finishes: list[ObjectFinish] | None,
               config: PathTracedConfig, film: tuple[int, int], fov_x_deg: float, spp: int) -> dict:
    """A Mitsuba scene dict of one twin (``finishes`` None: the matte twin) without its emitters.

    ``film``: ``(W, H)`` of the pinhole render; ``fov_x_deg`` its horizontal field of view.
    """
    T = mi.ScalarTransform4f
    out = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": config.max_depth},
        "sensor": {"type": "perspective", "fov": fov_x_deg, "fov_axis": "x",
                   "to_world": T().look_at(**CAMERA_LOOK_AT),
                   "film": {"type": "hdrfilm", "width": film[0], "height": film[1], "pixel_format": "rgb",
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "multijitter", "sample_count": spp}},
    }
    coating = maps.maps[_CH["coating"]].double().numpy()
    for part in parts:
        if part.label == 0:
            background = np.clip(maps.maps[_CH["background"]].numpy() * config.background_scale, 0.0, 1.0)
            bsdf = {"type": "diffuse", "reflectance": _bitmap(mi, background)}
            out["plane"] = _mesh(mi, "plane", part, bsdf)
            continue
        obj = plan.objects[part.label - 1]
        if finishes is None:  # texels off the object keep its coating (bilinear lookups at its rim)
            mine = maps.ids.round().long().numpy() == part.label
            albedo = np.where(mine, coating, float(obj.material["coating"]))
            bsdf = {"type": "diffuse", "reflectance": _bitmap(mi, np.clip(albedo, 0.0, 1.0))}
            out[f"object{part.label}"] = _mesh(mi, f"object{part.label}", part, bsdf)
        else:
            finish = finishes[part.label - 1]
            bsdf = _shiny_bsdf(mi, obj, finish, maps, config, part.label)
            yaw = obj.yaw if finish.anisotropy > 1.0 else None
            out[f"object{part.label}"] = _mesh(mi, f"object{part.label}", part, bsdf, yaw)
    return out
