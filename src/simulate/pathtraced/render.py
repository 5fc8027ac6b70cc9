"""The path-traced twin: the fast twin's scenes rendered by Mitsuba 3, every capture of both twins.

``PathTracedRenderer.render(seed, scene)`` takes the scene the fast twin
draws for ``(seed, scene)`` (same plan, same texel maps: ``TwinRenderer.plan``
and ``scenes.build_maps``), exports it as meshes (``scene.py``) and renders per
twin (shiny metal, matte coating):

1. the pattern renders (``patterns.packs``: three patterns per RGB render, all
   with one sample seed) with multi-bounce transport (``path`` integrator,
   ``max_depth`` vertices: interreflections between parts and with the plane);
2. one ambient render (a uniform ``constant`` environment of the scene's
   ambient level, no projector);
3. every frame of every sequence as a combination of those (``patterns.combine``);
   the exposure bracket scales the same radiance, so it costs no render.

The camera renders the rig's pinhole over a margin and each image is warped to
the rig's lens distortion (bilinear; warping is linear, so it is done on the
renders before they are combined). The sensor model is the fast twin's
(``sensor.finish``): ``I = k (L + A) + black_level``, noise, 8-bit quantisation,
clipping, with ``k = sensitivity * gain * exposure``. Truth is cast through the
same Mitsuba scene along the exact (distorted) ray of every pixel centre:
depth along the camera axis, object mask, and the absolute phase of the
projector column lit there (NaN where the projector cannot see the point:
outside its frustum, facing away, or in a cast shadow).
"""

from __future__ import annotations

import functools
import hashlib
import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from src.structured_light.decode import phase_usable
from src.structured_light.geometry import Rig, camera_rays, project

from ..config import SimConfig
from ..render import TwinRenderer
from ..scenes import build_maps
from ..seeding import sample_seed
from ..sensor import finish
from . import backend
from .config import PathTracedConfig
from .patterns import combine, packs, pattern_bitmaps
from .scene import CAMERA_LOOK_AT, draw_finishes, export_meshes, projector_frame, scene_dict

__all__ = ["PathTracedRenderer", "PinholeWarp"]


class PinholeWarp:
    """The pinhole render that covers a distorted camera, and the warp from it to the camera's images.

    ``film``: ``(W, H)`` of the pinhole render (the rig's ``fx`` and principal point,
    plus a margin); ``grid``: ``(1, H, W, 2)`` sampling grid of ``F.grid_sample``.
    """

    def __init__(self, rig: Rig) -> None:
        W, H = rig.camera.size
        K = rig.camera.K.double()
        rays = camera_rays(rig.camera)  # (H, W, 3), z = 1: the ideal ray of each distorted pixel centre
        if not torch.isfinite(rays).all():
            raise ValueError("camera.dist: the lens model cannot be inverted over the whole image; the path-traced "
                             "twin needs a ray for every pixel")
        u = K[0, 0] * rays[..., 0] + K[0, 2]
        v = K[1, 1] * rays[..., 1] + K[1, 2]
        mx = int(math.ceil(max(0.0, float(-u.min()), float(u.max() - (W - 1))))) + 2
        my = int(math.ceil(max(0.0, float(-v.min()), float(v.max() - (H - 1))))) + 2
        if abs(float(K[0, 0] - K[1, 1])) > 1e-9 * float(K[0, 0]) or abs(float(K[0, 2]) - (W - 1) / 2) > 1e-9 \
                or abs(float(K[1, 2]) - (H - 1) / 2) > 1e-9:
            raise ValueError(f"camera.K: the path-traced twin needs square pixels and a centred principal point, "
                             f"got {K.tolist()}")
        self.film = (W + 2 * mx, H + 2 * my)
        self.fov_x_deg = math.degrees(2 * math.atan(self.film[0] / 2 / float(K[0, 0])))
        gx = 2 * (u + mx) / (self.film[0] - 1) - 1
        gy = 2 * (v + my) / (self.film[1] - 1) - 1
        self.grid = torch.stack([gx, gy], -1).float()[None]
        self.rays = rays / rays.norm(dim=-1, keepdim=True)

    def __call__(self, images: Tensor) -> Tensor:
        """``(C, H_film, W_film)`` pinhole images -> ``(C, H, W)`` camera images."""
        return F.grid_sample(images[None], self.grid, mode="bilinear", padding_mode="border", align_corners=True)[0]


@functools.lru_cache(maxsize=8)
def _white_radiance(variant: str, size: tuple[int, int], fov_x_deg: float, distance: float) -> float:
    """Radiance of a white Lambertian facing the projector at ``distance`` under ``scale = 1``."""
    mi = backend.load(variant)
    T = mi.ScalarTransform4f
    look = CAMERA_LOOK_AT  # the projector at the camera's place: only the distance matters
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 2},
        "sensor": {"type": "perspective", "fov": 1.0, "to_world": T().look_at(**look),
                   "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "plane": {"type": "rectangle", "to_world": T().translate([0.0, 0.0, distance]).rotate([1, 0, 0], 180).scale(
            distance), "bsdf": {"type": "diffuse", "reflectance": 1.0}},
        "projector": {"type": "projector", "fov": fov_x_deg, "to_world": T().look_at(**look),
                      "irradiance": {"type": "bitmap", "raw": True,
                                     "bitmap": mi.Bitmap(np.ones((size[1], size[0], 3), np.float32))}},
    })
    return float(np.array(mi.render(scene))[..., 1].mean())


def _seed32(*parts) -> int:
    digest = hashlib.blake2b(":".join(str(p) for p in parts).encode(), digest_size=4).digest()
    return int.from_bytes(digest, "little") & 0x7FFFFFFF


class PathTracedRenderer:
    """Renders the fast twin's scenes of one configuration with Mitsuba 3 (see module docstring).

    Args:
        config: the simulator settings (rig, scenes, camera, sequences).
        pathtraced: the path tracer's settings.
        size: ``(H, W)`` of the camera images.
    """

    def __init__(self, config: SimConfig, pathtraced: PathTracedConfig, size: tuple[int, int] = (256, 256)) -> None:
        if config.camera.gamma != 1.0:
            raise ValueError(f"camera.gamma: the path-traced twin builds frames from linear combinations of renders, "
                             f"which needs gamma 1 (got {config.camera.gamma})")
        if config.camera.camera_blur_px > 0:
            raise ValueError("camera.camera_blur_px: not modelled by the path-traced twin (its lens is a pinhole); "
                             "set it to 0")
        self.mi = backend.load(pathtraced.variant)
        self.config, self.pathtraced = config, pathtraced
        self.twin = TwinRenderer(config, size, "cpu")
        self.rig = self.twin.rig
        self.size = self.twin.size
        self.layout = self.twin.layout
        self.warp = PinholeWarp(self.rig)
        pw, ph = self.rig.projector.size
        fp = float(self.rig.projector.K[0, 0])
        self.projector_fov = math.degrees(2 * math.atan(pw / 2 / fp))
        self.scale = 1.0 / _white_radiance(self.mi.variant(), (pw, ph), self.projector_fov,
                                           config.rig.working_distance_mm)
        bitmaps = pattern_bitmaps(self.rig.projector, config.sequence, config.camera)
        dark = torch.zeros_like(bitmaps["white"])
        self.packs = packs(config.sequence.bits)
        self.bitmaps = [torch.stack([bitmaps[n] if n else dark for n in pack], -1).numpy() for pack in self.packs]

    @property
    def variant(self) -> str:
        """The Mitsuba variant rendering."""
        return self.mi.variant()

    # ----------------------------------------------------------------------------- one scene
    def scene(self, seed: int, scene: int):
        """``(plan, maps, parts, finishes)`` of global scene ``scene``: the fast twin's plan and maps as meshes."""
        plan, d = self.twin.plan(seed, scene)
        if any(o.family == "mesh" for o in plan.objects):
            raise ValueError("meshes: the path-traced twin renders the procedural families only; leave meshes empty")
        maps = build_maps(plan, d, self.config, "cpu")
        parts = export_meshes(plan, maps)
        generator = np.random.default_rng(_seed32("pathtraced", self.pathtraced.seed_salt, seed, scene))
        return plan, maps, parts, draw_finishes(plan, self.pathtraced, generator)

    def radiance(self, plan, maps, parts, finishes, render_seed: int) -> tuple[dict[str, Tensor], Tensor, object]:
        """``({pattern: (H, W)}, ambient (H, W), scene)``: camera-image radiance of one twin under each pattern
        and under the ambient light, and the Mitsuba scene rendered (``finishes`` None: the matte twin)."""
        mi, pt = self.mi, self.pathtraced
        base = scene_dict(mi, plan, maps, parts, finishes, pt, self.warp.film, self.warp.fov_x_deg, pt.spp)
        scene = mi.load_dict(dict(base, projector=self._projector(self.bitmaps[0])))
        params = mi.traverse(scene)
        images = []
        for k, bitmap in enumerate(self.bitmaps):
            if k:
                params["projector.irradiance.data"] = mi.TensorXf(bitmap)
                params.update()
            images.append(torch.from_numpy(np.array(mi.render(scene, seed=render_seed, spp=pt.spp))).permute(2, 0, 1))
        ambient_scene = mi.load_dict(dict(base, ambient={"type": "constant", "radiance": float(plan.ambient)}))
        ambient = torch.from_numpy(np.array(mi.render(ambient_scene, seed=render_seed + 1, spp=pt.ambient_spp)))
        stack = self.warp(torch.cat(images + [ambient.permute(2, 0, 1)[1:2]]).float())
        names = [n for pack in self.packs for n in pack]
        return {n: stack[i] for i, n in enumerate(names) if n}, stack[-1], scene

    def truth(self, scene, parts) -> dict[str, Tensor]:
        """``truth/phase``, ``truth/depth``, ``truth/mask``, ``truth/ids`` ``(H, W)`` cast through ``scene``."""
        H, W = self.size
        dirs = self.warp.rays.reshape(-1, 3).numpy()
        labels = {f"object{p.label}" if p.label else "plane": p.label for p in parts}
        centre = -(self.rig.R.double().T @ self.rig.T.double()).numpy()
        points, ids, lit = _cast(self.mi, scene, dirs, labels, centre)
        pts = torch.from_numpy(points)
        uv = project(self.rig.projector, pts, self.rig.R, self.rig.T)
        pw, ph = self.rig.projector.size
        inside = (uv[..., 0] >= -0.5) & (uv[..., 0] <= pw - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= ph - 0.5)
        lit = torch.from_numpy(lit) & inside & torch.isfinite(uv[..., 0])
        phase = torch.where(lit, uv[..., 0] * (2 * math.pi / self.config.sequence.period), torch.nan)
        ids_t = torch.from_numpy(ids)
        return {"truth/phase": phase.reshape(H, W).float(), "truth/depth": pts[:, 2].reshape(H, W).float(),
                "truth/mask": (ids_t > 0).reshape(H, W), "truth/ids": ids_t.reshape(H, W).long()}

    def direct_share(self, plan, maps, parts, render_seed: int, total_white: Tensor) -> Tensor:
        """``(H, W)`` share of the matte twin's white radiance that is direct light (one bounce)."""
        mi, pt = self.mi, self.pathtraced
        base = scene_dict(mi, plan, maps, parts, None, pt, self.warp.film, self.warp.fov_x_deg, pt.spp)
        base["integrator"] = {"type": "path", "max_depth": 2}
        base["projector"] = self._projector(self.bitmaps[0])
        image = torch.from_numpy(np.array(mi.render(mi.load_dict(base), seed=render_seed, spp=pt.spp)))
        direct = self.warp(image.permute(2, 0, 1)[:1].float())[0]
        return torch.where(total_white > 0, direct / total_white.clamp(min=1e-12), torch.zeros_like(direct))

    def _projector(self, bitmap) -> dict:
        T = self.mi.ScalarTransform4f
        return {"type": "projector", "fov": self.projector_fov, "scale": self.scale,
                "to_world": T().look_at(**projector_frame(self.rig)),
                "irradiance": {"type": "bitmap", "raw": True, "filter_type": "bilinear", "wrap_mode": "clamp",
                               "bitmap": self.mi.Bitmap(bitmap)}}

    def render(self, seed: int, scene: int, noise: bool = True, direct_share: bool = False) -> dict[str, Tensor]:
        """One sample (no batch dimension): the keys of ``TwinRenderer.render(..., bracket_full=True)``
        that scan export reads (``shiny/*``, ``diffuse/*``, ``bracket_full/*``, ``bracket/*``, ``truth/*``,
        ``npr``, ``family``, ``index``); ``direct_share``: also ``truth/direct_share`` (``direct_share``,
        one more render), what the realism check uses to find where direct light dominates."""
        cam, seq = self.config.camera, self.config.sequence
        plan, maps, parts, finishes = self.scene(seed, scene)
        render_seed = _seed32("render", seed, scene)
        out: dict[str, Tensor] = {}
        truth_scene = None
        for twin, fin in (("shiny", finishes), ("diffuse", None)):
            renders, ambient, mi_scene = self.radiance(plan, maps, parts, fin, render_seed)
            if truth_scene is None:
                truth_scene = mi_scene
            if direct_share and fin is None:
                out["truth/direct_share"] = self.direct_share(plan, maps, parts, render_seed, renders["white"])
            frames = combine(renders, self.layout, seq, cam)
            times = [None] + (list(range(len(cam.bracket))) if twin == "shiny" else [])
            for e in times:
                k = cam.sensitivity * cam.gain * cam.exposure * (1.0 if e is None else cam.bracket[e])
                for name, radiance in frames.items():
                    signal = (k * (radiance + ambient) + cam.black_level)[None]
                    label = f"{twin}/{name}" if e is None else f"bracket_full/{name}@{e}"
                    z = None
                    if noise:
                        g = torch.Generator().manual_seed(_seed32("noise", sample_seed(seed, scene), label))
                        z = torch.randn(signal.shape, generator=g)
                    image = finish(signal.float(), z, cam.gain, cam)[0]
                    if e is None:
                        out[label] = image
                    else:
                        out.setdefault(f"bracket_full/{name}", []).append(image)
        for name in self.layout.slices():
            out[f"bracket_full/{name}"] = torch.stack(out[f"bracket_full/{name}"])
        for name in seq.bracket_sequences:
            out[f"bracket/{name}"] = out[f"bracket_full/{name}"]
        out["bracket/times"] = torch.tensor(cam.bracket, dtype=torch.float32)
        out.update(self.truth(truth_scene, parts))
        usable = phase_usable(out[f"shiny/{seq.npr_sequence}"][None], seq.min_modulation,
                              underexposure=cam.dark_level / 255.0)
        out["npr"] = (out["truth/mask"][None] & ~usable)[0]
        out["family"] = torch.tensor(plan.family)
        out["index"] = torch.tensor(scene)
        return out


def _cast(mi, scene, dirs: np.ndarray, labels: dict[str, int], light: np.ndarray):
    """First hits of camera rays ``dirs (N, 3)`` from the origin: points (NaN: none), labels, projector sight."""
    N = len(dirs)
    points = np.full((N, 3), np.nan)
    ids = np.zeros(N, dtype=np.int64)
    lit = np.zeros(N, dtype=bool)
    if not mi.variant().startswith("scalar"):
        return _cast_vectorised(mi, scene, dirs, labels, light)
    origin = mi.Point3f(0.0, 0.0, 0.0)
    by_name = {s.id(): labels.get(s.id(), 0) for s in scene.shapes()}
    for i in range(N):
        si = scene.ray_intersect(mi.Ray3f(origin, mi.Vector3f(*dirs[i])))
        if not si.is_valid():
            continue
        p = np.array([si.p[0], si.p[1], si.p[2]])
        n = np.array([si.n[0], si.n[1], si.n[2]])
        if n @ dirs[i] > 0:  # the side the camera sees
            n = -n
        points[i] = p
        ids[i] = by_name.get(si.shape.id(), 0)
        to_light = light - p
        dist = float(np.linalg.norm(to_light))
        w = to_light / dist
        if n @ w <= 0:
            continue
        start = p + 1e-5 * dist * n  # off the surface: no self-hit
        lit[i] = not scene.ray_test(mi.Ray3f(mi.Point3f(*start), mi.Vector3f(*w), dist * (1 - 1e-4)))
    return points, ids, lit


def _cast_vectorised(mi, scene, dirs: np.ndarray, labels: dict[str, int], light: np.ndarray):
    """:func:`_cast` for the JIT variants (one wavefront of rays)."""
    import drjit as dr

    d = mi.Vector3f(*(mi.Float(dirs[:, k].astype(np.float32)) for k in range(3)))
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(0.0, 0.0, 0.0), d))
    valid = np.array(si.is_valid(), dtype=bool)
    label = mi.UInt32(0)
    for s in scene.shapes():
        label = dr.select(si.shape == mi.ShapePtr(s), labels.get(s.id(), 0), label)
    n = mi.Vector3f(si.n)
    n = dr.select(dr.dot(n, d) > 0, -n, n)
    to_light = mi.Point3f(*(float(v) for v in light)) - si.p
    dist = dr.norm(to_light)
    w = to_light / dist
    start = si.p + 1e-5 * dist * n
    blocked = scene.ray_test(mi.Ray3f(start, w, dist * (1 - 1e-4)))
    facing = dr.dot(n, w) > 0
    points = np.stack([np.array(si.p[k]) for k in range(3)], -1).astype(np.float64)
    points[~valid] = np.nan
    ids = np.where(valid, np.array(label, dtype=np.int64), 0)
    lit = valid & np.array(facing, dtype=bool) & ~np.array(blocked, dtype=bool)
    return points, ids, lit
