"""User meshes (STL, PLY, OBJ through trimesh) as twin objects, ray cast with embree when installed.

A :class:`MeshLibrary` loads and checks the files once: a missing or empty
mesh is a :class:`MeshError`, a mesh that is not watertight a warning (it
still renders: the ray caster only needs triangles). Each mesh scene places
one mesh on the background plane:

- ``pose="random"``: centred, scaled so its largest extent is the scene's
  ``mesh_size``, turned by a uniformly random 3-D rotation and set down on
  the plane at a random place and heading (like the procedural objects),
  shrunk further if it would stand taller than ``scene.object_height``;
- ``pose="as_is"``: the file's coordinates are camera-frame millimetres (a
  CAD model placed in front of the camera); it must lie in front of the
  camera, inside the measurement volume and the field of view, or the
  library refuses it with an error saying where it is.

Camera rays are cast with ``trimesh.ray.ray_pyembree`` when ``embreex`` is
installed, else with a brute-force torch caster (small meshes only);
shadow rays run from every visible point to the projector centre. Normals
are interpolated from the vertex normals.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

__all__ = ["MeshError", "MeshLibrary", "MeshWarning", "has_embree"]


class MeshError(ValueError):
    """A user mesh that cannot be rendered; the message names the file and the problem."""


class MeshWarning(UserWarning):
    """A user mesh that renders but may look wrong (not watertight)."""


def has_embree() -> bool:
    """Whether trimesh ray casting runs on embree (``embreex`` installed)."""
    try:
        import trimesh.ray

        return bool(trimesh.ray.has_embree)
    except ImportError:
        return False


def _rotation(u: Sequence[float]) -> np.ndarray:
    """Uniform random rotation from three uniforms (Shoemake's quaternion method)."""
    u1, u2, u3 = u
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    x, y, z, w = a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2), b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class BruteForceCaster:
    """First-hit ray casting without embree: Moller-Trumbore over every triangle, in chunks (torch).

    Fine for small meshes and images (tests, a quick look); install
    ``embreex`` for real CAD models.
    """

    def __init__(self, mesh, budget: int = 1 << 22) -> None:
        tri = torch.from_numpy(np.array(mesh.triangles, dtype=np.float64))  # a writable copy
        self.v0, self.e1, self.e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        self.budget = budget

    def intersects_location(self, origins: np.ndarray, dirs: np.ndarray, multiple_hits: bool = False):
        o, d = torch.from_numpy(np.asarray(origins, np.float64)), torch.from_numpy(np.asarray(dirs, np.float64))
        best_t = torch.full((len(o),), math.inf, dtype=torch.float64)
        best_f = torch.full((len(o),), -1, dtype=torch.long)
        step = max(1, self.budget // max(len(self.v0), 1))
        for a in range(0, len(o), step):
            oo, dd = o[a:a + step, None, :], d[a:a + step, None, :]
            p = torch.linalg.cross(dd.expand(-1, len(self.e2), -1), self.e2[None].expand(len(dd), -1, -1))
            det = (self.e1[None] * p).sum(-1)
            inv = 1.0 / torch.where(det.abs() > 1e-12, det, torch.full_like(det, math.inf))
            tv = oo - self.v0[None]
            u = (tv * p).sum(-1) * inv
            q = torch.linalg.cross(tv, self.e1[None].expand_as(tv))
            v = (dd * q).sum(-1) * inv
            t = (self.e2[None] * q).sum(-1) * inv
            ok = (det.abs() > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
            t = torch.where(ok, t, torch.full_like(t, math.inf))
            tmin, fmin = t.min(dim=1)
            best_t[a:a + step], best_f[a:a + step] = tmin, torch.where(torch.isfinite(tmin), fmin, -1)
        hit = torch.isfinite(best_t)
        rays = torch.nonzero(hit).squeeze(1)
        loc = o[rays] + best_t[rays, None] * d[rays]
        return loc.numpy(), rays.numpy(), best_f[rays].numpy()


class MeshLibrary:
    """User meshes for mesh scenes.

    Args:
        paths: mesh files (STL, PLY, OBJ, anything ``trimesh.load`` reads as one mesh).
        pose: ``"random"`` or ``"as_is"`` (see module docstring).
        volume: ``(near, far)`` camera-axis depth range of the measurement volume, mm.
        max_height: tallest a randomly posed mesh may stand above the plane, mm (it is scaled down to fit).
    """

    def __init__(self, paths: Sequence[str | os.PathLike], pose: str = "random",
                 volume: tuple[float, float] = (300.0, 520.0), max_height: float = 50.0) -> None:
        try:
            import trimesh
        except ImportError as err:  # pragma: no cover - trimesh is a dev dependency
            raise MeshError("user meshes need trimesh: pip install trimesh (and embreex for speed)") from err
        if pose not in ("random", "as_is"):
            raise MeshError(f"mesh pose: expected 'random' or 'as_is', got {pose!r}")
        if not paths:
            raise MeshError("meshes: the list of mesh files is empty")
        self.pose, self.volume, self.max_height = pose, volume, max_height
        self.paths = [Path(p) for p in paths]
        self.meshes = []
        for path in self.paths:
            if not path.is_file():
                raise MeshError(f"{path}: mesh file not found")
            try:
                mesh = trimesh.load(path, force="mesh")
            except Exception as err:  # trimesh raises many types for unreadable files
                raise MeshError(f"{path}: cannot read mesh ({type(err).__name__}: {err})") from None
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) == 0:
                raise MeshError(f"{path}: mesh is empty (no triangles); expected a surface mesh (STL, PLY, OBJ)")
            if not np.isfinite(mesh.vertices).all():
                raise MeshError(f"{path}: mesh has NaN or infinite vertex coordinates")
            extent = float(np.max(mesh.extents))
            if not extent > 0:
                raise MeshError(f"{path}: mesh is degenerate (zero extent)")
            if not mesh.is_watertight:
                warnings.warn(f"{path}: mesh is not watertight (holes or open edges); rendering it anyway, but "
                              "the camera may see through the holes", MeshWarning, stacklevel=2)
            self.meshes.append(mesh)
        self._intersectors: dict[int, object] = {}

    def __len__(self) -> int:
        return len(self.meshes)

    def extent(self, index: int, params: dict) -> tuple[float, float]:
        """Half extents on the plane of mesh ``index`` at the scene's size (a bounding circle)."""
        # as_is meshes may sit anywhere: their material covers the whole grid.
        params["radius"] = 1e6 if self.pose == "as_is" else 0.5 * float(params["size"]) * math.sqrt(2)
        return (params["radius"],) * 2 if self.pose == "random" else (0.0, 0.0)

    # ------------------------------------------------------------------ posing
    def posed_vertices(self, index: int, obj, plan) -> np.ndarray:
        """Vertices of mesh ``index`` in the camera frame for scene ``plan`` (object plan ``obj``), mm."""
        mesh = self.meshes[index]
        v = np.asarray(mesh.vertices, dtype=np.float64)
        if self.pose == "as_is":
            return v
        v = v - mesh.bounds.mean(axis=0)
        v = v * (float(obj.params["size"]) / float(np.max(mesh.extents)))
        v = v @ _rotation(obj.params["rotation"]).T
        c, s = math.cos(obj.yaw), math.sin(obj.yaw)
        v = v @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        v[:, 2] -= v[:, 2].min()  # rest on the plane
        if v[:, 2].max() > self.max_height:  # standing tall: shrink it into the measurement volume
            v *= self.max_height / v[:, 2].max()
        v[:, 0] += obj.centre[0]
        v[:, 1] += obj.centre[1]
        basis = plan.plane_basis.numpy()
        return plan.plane_origin.numpy() + v @ basis.T

    def check_placement(self, vertices: np.ndarray, rig, path: Path) -> None:
        """Raise ``MeshError`` if the posed mesh is behind the camera, outside the volume or the view."""
        z = vertices[:, 2]
        near, far = self.volume
        if (z <= 0).any():
            raise MeshError(f"{path}: mesh lies (partly) behind the camera: camera-frame z from {z.min():.1f} to "
                            f"{z.max():.1f} mm; place it in front, inside the measurement volume [{near}, {far}] mm")
        if z.min() < near or z.max() > far:
            raise MeshError(f"{path}: mesh is outside the measurement volume: camera-frame z from {z.min():.1f} to "
                            f"{z.max():.1f} mm, volume [{near}, {far}] mm")
        K = rig.camera.K.numpy()
        u = K[0, 0] * vertices[:, 0] / z + K[0, 2]
        v = K[1, 1] * vertices[:, 1] / z + K[1, 2]
        w, h = rig.camera.size
        inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        if not inside.any():
            raise MeshError(f"{path}: mesh is outside the camera's field of view (no vertex projects into the "
                            f"{w}x{h} image)")

    # ------------------------------------------------------------------ ray casting
    def _intersector(self, mesh):
        if has_embree():
            from trimesh.ray.ray_pyembree import RayMeshIntersector

            return RayMeshIntersector(mesh)
        return BruteForceCaster(mesh)

    def trace(self, renderer, plans, geo, rows: Sequence[int]) -> None:
        """Overwrite the geometry buffers of mesh scenes ``rows`` with the mesh hits and their shadows."""
        import trimesh

        rays = renderer.rays64.numpy()
        light = renderer.centre.numpy()
        for b in rows:
            plan = plans[b]
            obj = plan.objects[0]
            vertices = self.posed_vertices(obj.mesh, obj, plan)
            self.check_placement(vertices, renderer.rig, self.paths[obj.mesh])
            mesh = trimesh.Trimesh(vertices=vertices, faces=self.meshes[obj.mesh].faces, process=False)
            caster = self._intersector(mesh)
            origins = np.zeros_like(rays)
            loc, ray_idx, tri_idx = caster.intersects_location(origins, rays, multiple_hits=False)
            plane_points = geo.points[b].double().cpu().numpy()
            t_plane = np.linalg.norm(plane_points, axis=1)
            t_mesh = np.linalg.norm(loc, axis=1)
            front = t_mesh < t_plane[ray_idx]
            ray_idx, tri_idx, loc = ray_idx[front], tri_idx[front], loc[front]
            normals = self._normals(mesh, loc, tri_idx, rays[ray_idx])
            points = plane_points.copy()
            points[ray_idx] = loc
            # Shadow rays from every visible point (mesh or plane) to the projector.
            to_light = light[None, :] - points
            dist = np.linalg.norm(to_light, axis=1)
            dirs = to_light / dist[:, None]
            normal_all = geo.normals[b].double().cpu().numpy()
            normal_all[ray_idx] = normals
            start = points + 0.05 * (dirs + normal_all)  # 0.05 mm off the surface: no self-hits
            hit_loc, hit_ray, _ = caster.intersects_location(start, dirs, multiple_hits=False)
            shadowed = np.zeros(len(points), dtype=bool)
            if len(hit_ray):
                blocked = np.linalg.norm(hit_loc - start[hit_ray], axis=1) < dist[hit_ray]
                shadowed[hit_ray[blocked]] = True
            basis = plan.plane_basis.numpy()
            plane_xy = (points - plan.plane_origin.numpy()) @ basis[:, :2]
            dev = geo.points.device
            geo.points[b] = torch.from_numpy(points).to(dev, geo.points.dtype)
            geo.normals[b] = torch.from_numpy(normal_all).to(dev, geo.normals.dtype)
            ids = torch.zeros(len(points), dtype=geo.ids.dtype)
            ids[torch.from_numpy(ray_idx)] = 1
            geo.ids[b] = ids.to(dev)
            geo.plane_xy[b] = torch.from_numpy(plane_xy).to(dev, geo.plane_xy.dtype)
            geo.shadowed[b] = torch.from_numpy(shadowed).to(dev) | geo.shadowed[b]

    @staticmethod
    def _normals(mesh, points: np.ndarray, triangles: np.ndarray, rays: np.ndarray) -> np.ndarray:
        """Vertex normals interpolated at the hits, flipped to face the camera."""
        import trimesh

        if len(points) == 0:
            return np.zeros((0, 3))
        corners = mesh.triangles[triangles]
        bary = trimesh.triangles.points_to_barycentric(corners, points)
        vn = mesh.vertex_normals[mesh.faces[triangles]]  # (M, 3, 3)
        n = (vn * bary[:, :, None]).sum(axis=1)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        face = mesh.face_normals[triangles]
        n = np.where(norm > 1e-9, n / np.maximum(norm, 1e-12), face)
        flip = (n * rays).sum(axis=1) > 0
        n[flip] *= -1
        return n
