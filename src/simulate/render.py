"""The digital twin: scene -> geometry -> shading -> every capture of both twins, batched.

Direct illumination only (docs/simulate.md, Limitations): a camera pixel sees the
surface point ``X`` lit by the projector ray through ``X``, so geometry and
shading are computed once per scene and every pattern frame is a per-pixel
map ``I_f = k (S E(P_f(x_p)) + ambient)`` (``sensor.py``). Inter-reflections
between parts of the object are not modelled.

Per scene and pixel: the ray-cast hit (height-field march, or ray casting
of a user mesh), its normal and object id, the projector coordinate
``x_p`` of the hit (``geometry.project``), projector visibility (frustum,
shadow ray, back-facing), the material, and the two shadings: shiny (GGX
metal) and diffuse (matte-coated objects, same background).

``TwinRenderer.render(scenes)`` returns the batched sample dict of
docs/CONTRACTS.md (``shiny/<seq>``, ``diffuse/<seq>``, ``bracket/*``,
``truth/*``, ``npr``, ``family``, ``index``).

On the CPU the per-pixel work runs in compiled kernels where they are built
(docs/simulate.md, "Compiled CPU stages"): ray casting and the hit surface
(``heightfield``), shading (``shading``), the patterns and image formation
(``sensor``). The torch code here is their reference and the GPU path.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Collection, NamedTuple, Sequence

import torch
from torch import Tensor

from src.structured_light.decode import phase_usable
from src.structured_light.geometry import camera_rays, project

from . import heightfield, shading, shapes
from .config import SimConfig
from .draw import Draw
from .heap import retain_freed_memory
from .fringes import FrameLayout, blur_contrast, blur_sigma, frame_descriptors, fringe_phasor, pattern_stack
from .reflectance import lobe_terms
from .rig import build_rig, projector_centre
from .scenes import CHANNELS, ScenePlan, SceneMaps, build_maps, plan_scene
from .seeding import sample_generator, sample_seed
from .shared import frame_buffer
from .sensor import (emission, exposure_terms, expose_into, finish, form_frames_native, gaussian_blur, native_available,
                     pattern_pixels, patterns_native, split_black)

__all__ = ["Geometry", "Shading", "TwinRenderer"]

_CH = {name: i for i, name in enumerate(CHANNELS)}
_FG_HEIGHT = 0.05  # mm: hits lower than this are the plane, whatever texel is nearest


@dataclass
class Geometry:
    """Per-pixel buffers of a batch, ``(B, N)`` with ``N = H * W`` (vectors ``(B, N, 3)``)."""

    points: Tensor  # camera frame, mm
    normals: Tensor  # camera frame, unit
    ids: Tensor  # 0 background plane, k object k
    plane_xy: Tensor  # (B, N, 2) plane coordinates of the hit (material lookup)
    shadowed: Tensor  # bool: the projector cannot see the point (cast shadow)
    maps: Tensor | None = None  # (B, C, G, G) the scenes' texel maps (material lookup)
    frame: object = None  # heightfield.GridFrame of those maps


def _mat_vec(M: Tensor, v: Tensor) -> Tensor:
    """``M (B, 3, 3) @ v (B, N, 3)`` written out per component.

    Elementwise only: a batched matmul may pick thread-count dependent
    kernels, and the twin promises identical bytes in every process.
    """
    return torch.stack(
        [v[..., 0] * M[:, None, i, 0] + v[..., 1] * M[:, None, i, 1] + v[..., 2] * M[:, None, i, 2] for i in range(3)], -1)


def _stack(tensors: list[Tensor]) -> Tensor:
    """``torch.stack`` without the copy for a batch of one (the CPU dataset's case)."""
    return tensors[0].unsqueeze(0) if len(tensors) == 1 else torch.stack(tensors)


def _normalize(v: Tensor) -> Tensor:
    return v / torch.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2 + v[..., 2] ** 2).clamp(min=1e-12)[..., None]


class FrameGroup(NamedTuple):
    """One capture to render: sample key, sequence name, bracket exposure index (None: main), frame count."""

    key: str
    sequence: str
    exposure: int | None
    frames: int


def _group_seed(seed: int, group: FrameGroup) -> int:
    """Noise seed of one capture group of a sample (stable, independent of the other groups)."""
    label = group.key if group.exposure is None else f"{group.key}@{group.exposure}"
    digest = hashlib.blake2b(f"{seed}:{label}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & ((1 << 63) - 1)


@dataclass
class Shading:
    """Radiance terms of a batch, ``(B, H, W)`` each (grey levels = sensitivity x gain x exposure x these).

    ``shiny``/``diffuse``: radiance per unit projector intensity (0 where the
    projector does not reach); ``*_ambient``: ambient radiance;
    ``projector_x``: projector column seen by each pixel, NaN where unlit.
    """

    shiny: Tensor
    shiny_ambient: Tensor
    diffuse: Tensor
    diffuse_ambient: Tensor
    projector_x: Tensor


class TwinRenderer:
    """Renders scenes of one dataset: fixed config, image size, device, families and meshes.

    Args:
        config: simulator settings.
        size: ``(H, W)`` of the camera images.
        device: where the maps, rays and frames live.
        meshes: user meshes (:class:`src.simulate.mesh.MeshLibrary`) or None.
    """

    def __init__(self, config: SimConfig, size: tuple[int, int] = (256, 256), device: str | torch.device = "cpu",
                 meshes=None) -> None:
        self.config = config
        self.size = (int(size[0]), int(size[1]))
        self.device = torch.device(device)
        if self.device.type == "cpu":
            retain_freed_memory()  # a quarter of a CPU scene's cost was page faults of its temporaries (heap.py)
        self.rig = build_rig(config.rig, self.size)
        rays = camera_rays(self.rig.camera)  # (H, W, 3), z = 1, float64
        rays = rays / rays.norm(dim=-1, keepdim=True)
        self.rays64 = rays.reshape(-1, 3)
        self.rays = self.rays64.to(self.device, torch.float32)
        H, W = self.size
        border = torch.cat([rays[0], rays[-1], rays[:, 0], rays[:, -1]])
        self.border_rays = border
        self.grid_size = int(math.ceil(config.scene.texels_per_pixel * max(H, W)))
        self.layout = FrameLayout(tuple(int(n) for n in config.sequence.steps), config.sequence.bits)
        self.families = tuple(f for f in config.scene.families if f != "mesh")
        self.meshes = meshes
        self.centre = projector_centre(self.rig)

    # ----------------------------------------------------------------------------- planning
    def plan(self, seed: int, scene: int) -> tuple[ScenePlan, Draw]:
        """The plan of global scene ``scene`` and the draw stream that continues into its textures."""
        d = Draw(sample_generator(seed, scene))
        n_meshes = len(self.meshes) if self.meshes is not None else 0
        extent = self.meshes.extent if self.meshes is not None else None
        plan = plan_scene(d, self.config, self.border_rays, self.grid_size, self.config.scene.families, n_meshes, extent)
        return plan, d

    # ----------------------------------------------------------------------------- geometry
    def geometry(self, plans: Sequence[ScenePlan], maps: Sequence[SceneMaps]) -> Geometry:
        """Ray-cast every pixel of every scene (height field, or mesh scenes through the mesh library)."""
        dev, sc = self.device, self.config.scene
        B = len(plans)
        basis = torch.stack([p.plane_basis for p in plans]).to(dev, torch.float32)  # (B, 3, 3) columns e1 e2 n
        origin = torch.stack([p.plane_origin for p in plans]).to(dev, torch.float32)  # (B, 3)
        basis_t = basis.transpose(1, 2).contiguous()
        cam_plane = -_mat_vec(basis_t, origin[:, None, :])[:, 0]  # camera centre in plane coordinates (B, 3)
        light = self.centre.to(dev, torch.float32)
        light_plane = _mat_vec(basis_t, (light[None, :] - origin)[:, None, :])[:, 0]
        stack = _stack([m.maps for m in maps])
        frame = heightfield.GridFrame(
            torch.tensor([p.grid_origin for p in plans], device=dev, dtype=torch.float32),
            torch.tensor([p.texel for p in plans], device=dev, dtype=torch.float32), self.grid_size)
        hmax = torch.tensor([m.hmax + 0.5 for m in maps], device=dev, dtype=torch.float32)
        ids_grid = _stack([m.ids for m in maps])[:, None]
        dirs = heightfield.rotate(basis_t, self.rays)  # (B, N, 3) plane coordinates
        if dirs is None:
            dirs = _mat_vec(basis_t, self.rays[None].expand(B, -1, -1))
        height = stack[:, :1]
        # On the CPU only the rays that can meet an object are marched (see heightfield).
        boxes = heightfield.object_boxes(ids_grid[:, 0], frame, max(len(p.objects) for p in plans)) \
            if dev.type == "cpu" else None
        t = heightfield.trace(height, frame, cam_plane, dirs, hmax, sc.march_steps, sc.refine_steps, boxes)
        surface = heightfield.surface_native(t, cam_plane, dirs, stack[:, 1:3], ids_grid[:, 0], frame, basis, origin,
                                             _FG_HEIGHT)
        if surface is not None:  # the compiled CPU pass, or the torch reference below
            hit, points, normals, ids = surface
        else:
            hit = cam_plane[:, None, :] + t[..., None] * dirs
            slopes = heightfield.sample_maps(stack[:, 1:3], frame, hit[..., :2])  # (B, 2, N)
            nearest = heightfield.sample_maps(ids_grid, frame, hit[..., :2], mode="nearest")[:, 0]
            ids = torch.where(hit[..., 2] > _FG_HEIGHT, nearest, torch.zeros_like(nearest)).round().long()
            n_plane = _normalize(torch.stack([-slopes[:, 0], -slopes[:, 1], torch.ones_like(slopes[:, 0])], -1))
            points = origin[:, None, :] + _mat_vec(basis, hit)
            normals = _mat_vec(basis, n_plane)
        shadowed = heightfield.shadow(height, frame, hit, light_plane, hmax, sc.shadow_steps, boxes)
        geo = Geometry(points, normals, ids, hit[..., :2], shadowed, stack, frame)
        mesh_rows = [b for b, p in enumerate(plans) if p.objects and p.objects[0].family == "mesh"]
        if mesh_rows:
            self.meshes.trace(self, plans, geo, mesh_rows)
        return geo

    # ----------------------------------------------------------------------------- shading + frames
    def render(self, seed: int, scenes: Sequence[int], noise: bool = True, bracket_full: bool = False,
               keys: Collection[str] | None = None, frames_dtype: torch.dtype = torch.float32) -> dict:
        """Batched sample dict (docs/CONTRACTS.md) of global scene indices ``scenes`` under ``seed``.

        ``bracket_full``: also return every sequence at every bracket exposure
        (``bracket_full/<seq>`` ``(B, E, n, H, W)``), which scan export needs.
        ``keys``: render only these captures (truth always comes along);
        a training loop that needs ``shiny/ps3`` and ``diffuse/ps3`` skips
        the other ~75 % of the frames. The keys rendered are the same bytes.
        ``frames_dtype``: ``torch.float32`` (level / 255, the contract's default) or
        ``torch.uint8`` (the grey level itself: the same information in a quarter of
        the memory, which is what a DataLoader worker's sample costs to hand over).
        """
        if frames_dtype not in (torch.float32, torch.uint8):
            raise ValueError(f"frames_dtype: expected torch.float32 or torch.uint8, got {frames_dtype}")
        planned = [self.plan(seed, s) for s in scenes]
        plans = [p for p, _ in planned]
        maps = [build_maps(p, d, self.config, self.device, mesh_objects=p.objects[0].family == "mesh")
                for p, d in planned]
        geo = self.geometry(plans, maps)
        return self._capture(seed, scenes, plans, maps, geo, noise, bracket_full, keys, frames_dtype)

    def _materials(self, plans, maps, geo: Geometry) -> dict[str, Tensor]:
        dev = self.device
        mats = heightfield.sample_maps(geo.maps[:, 3:], geo.frame, geo.plane_xy)
        get = {name: mats[:, _CH[name] - 3] for name in CHANNELS[3:]}
        obj = geo.ids > 0
        bg_spec = torch.tensor([p.background["specular"] for p in plans], device=dev)[:, None]
        bg_rough = torch.tensor([p.background["roughness"] for p in plans], device=dev)[:, None]
        zero = torch.zeros_like(get["albedo"])
        return {
            "albedo": torch.where(obj, get["albedo"], get["background"]),
            "specular": torch.where(obj, get["specular"], bg_spec.expand_as(zero)),
            "roughness": torch.where(obj, get["roughness"], bg_rough.expand_as(zero)),
            "f0": torch.where(obj, get["f0"], torch.full_like(zero, 0.04)),
            "coating": torch.where(obj, get["coating"], get["background"]),
            "coated_specular": torch.where(obj, zero, bg_spec.expand_as(zero)),
        }

    def shade(self, plans: Sequence[ScenePlan], maps: Sequence[SceneMaps], geo: Geometry) -> Shading:
        """Per-pixel radiance terms of both twins and the projector coordinate, ``(B, H, W)`` maps."""
        cfg = self.config
        dev = self.device
        H, W = self.size
        B = len(plans)
        ambient = torch.tensor([p.ambient for p in plans], device=dev)[:, None]
        if shading.KERNEL.accepts(geo.points, geo.normals, geo.plane_xy, geo.maps):  # one pass per pixel
            bg = [torch.tensor([p.background[k] for p in plans]) for k in ("specular", "roughness")]
            terms = shading.shade_native(geo.points, geo.normals, geo.plane_xy, geo.ids, geo.shadowed, geo.maps[:, 3:],
                                         geo.frame.scale, geo.frame.shift, bg[0], bg[1], ambient,
                                         self.centre.to(torch.float32), cfg.rig.working_distance_mm, self.rig)
            return Shading(*(t.reshape(B, H, W) for t in terms))
        mat = self._materials(plans, maps, geo)
        light = self.centre.to(dev, torch.float32)
        to_light = light - geo.points
        dist = torch.sqrt((to_light**2).sum(-1))
        to_light = to_light / dist[..., None]
        to_cam = _normalize(-geo.points)
        falloff = (cfg.rig.working_distance_mm / dist) ** 2
        cos_l, lobe = lobe_terms(geo.normals, to_cam, to_light, mat["roughness"], mat["f0"])
        uv = project(self.rig.projector, geo.points, self.rig.R, self.rig.T)
        pw, ph = self.rig.projector.size
        u, v = uv[..., 0], uv[..., 1]
        lit = (~geo.shadowed) & (cos_l > 0) & (u >= -0.5) & (u <= pw - 0.5) & (v >= -0.5) & (v <= ph - 0.5)
        lit = lit & torch.isfinite(u)
        weight = cos_l * falloff * lit

        def img(t: Tensor) -> Tensor:
            return t.reshape(B, H, W)

        return Shading(
            shiny=img((mat["albedo"] + mat["specular"] * lobe) * weight),
            shiny_ambient=img(ambient * (mat["albedo"] + 0.5 * mat["specular"] * mat["f0"])),
            diffuse=img((mat["coating"] + mat["coated_specular"] * lobe) * weight),
            diffuse_ambient=img(ambient * (mat["coating"] + 0.5 * mat["coated_specular"] * 0.04)),
            projector_x=img(torch.where(lit, u, torch.full_like(u, float("nan")))),
        )

    def _fused_images(self) -> bool:
        """Whether images are formed by the compiled kernel (CPU, no camera blur, kernel built)."""
        return self.device.type == "cpu" and self.config.camera.camera_blur_px <= 0 and native_available()

    @property
    def noise_stream(self) -> str:
        """Which code renders the bytes: the same ``(seed, i)`` gives the same bytes only under the
        same stream (shard manifests and the training data cache record it).

        It names the sensor noise generator and patterns (the compiled image stage or torch),
        and whether the compiled ray caster, shading and object maps (shapes, textures)
        ran: each agrees with its torch reference to float rounding, which moves a few
        bytes by one grey level.
        """
        if self.device.type != "cpu":
            return f"torch-{self.device.type}"
        images = "compiled-xoshiro128+-box-muller-v2" if self._fused_images() else "torch-cpu"
        rays = "rays-compiled" if heightfield.native_available() else "rays-torch"
        shade = "shading-compiled" if shading.native_available() else "shading-torch"
        objects = "shapes-compiled" if shapes.native_available() else "shapes-torch"
        return f"{images}/{rays}/{shade}/{objects}"

    def frame_groups(self, keys: Collection[str] | None = None, bracket_full: bool = False) -> list[FrameGroup]:
        """The capture groups to render, in buffer order (all of them when ``keys`` is None).

        ``keys``: sample keys wanted (``shiny/ps3``, ``bracket/ps4``, ``npr``,
        ...); ``npr`` pulls in the shiny ``npr_sequence``.
        """
        cam, seq = self.config.camera, self.config.sequence
        slices = self.layout.slices()
        wanted = None if keys is None else set(keys)
        if wanted is not None and "npr" in wanted:
            wanted.add(f"shiny/{seq.npr_sequence}")
        groups = []
        for twin in ("shiny", "diffuse"):
            for name, sl in slices.items():
                if wanted is None or f"{twin}/{name}" in wanted:
                    groups.append(FrameGroup(f"{twin}/{name}", name, None, sl.stop - sl.start))
        bracket = list(slices) if bracket_full else list(seq.bracket_sequences)
        for name in bracket:  # name-major, exposure-minor: bracket/<name> is one (E, n) block
            key = f"bracket_full/{name}" if bracket_full else f"bracket/{name}"
            if wanted is None or key in wanted or f"bracket/{name}" in wanted:
                for e in range(len(cam.bracket)):
                    groups.append(FrameGroup(key, name, e, slices[name].stop - slices[name].start))
        return groups

    def form_images(self, shading: Shading, noise_seeds: Sequence[int] | None, bracket_full: bool = False,
                    keys: Collection[str] | None = None, frames_dtype: torch.dtype = torch.float32) -> dict[str, Tensor]:
        """The captures of both twins and the bracket, in [0, 1] (8-bit levels), as CONTRACTS keys.

        Args:
            shading: the batch's radiance terms.
            noise_seeds: one noise seed per scene (None: noise-free).
            bracket_full: every sequence at every bracket exposure (``bracket_full/<seq>``).
            keys: render only these keys (None: all); what is rendered is the
                same bytes either way, since each group's noise has its own stream.
            frames_dtype: float32 (level / 255) or uint8 (the level).

        Returns ``{key: (B, n, H, W)}`` (bracket keys ``(B, E, n, H, W)``), views
        into one frame buffer.
        """
        cam, seq = self.config.camera, self.config.sequence
        dev = self.device
        B, H, W = shading.shiny.shape
        groups = self.frame_groups(keys, bracket_full)
        sigma = blur_sigma(shading.projector_x, cam.defocus_px, cam.pixel_footprint)
        x = torch.nan_to_num(shading.projector_x, nan=0.0)
        fused = self._fused_images()
        names = [name for name, _ in self.layout.entries if name in {g.sequence for g in groups}]
        if fused:  # every pattern in one compiled pass from five per-pixel maps
            pixels = pattern_pixels(x, sigma, fringe_phasor(x, blur_contrast(sigma, seq.period), seq.period, seq.offset),
                                    seq.period)
            stack = patterns_native(pixels, [v for n in names for v in frame_descriptors(self.layout, n, seq.period)],
                                    seq.period, cam)
            slices = self.layout.slices()
            sizes = [slices[n].stop - slices[n].start for n in names]
            emitted = dict(zip(names, stack.split(sizes, dim=1)))
        else:
            patterns = pattern_stack(x, sigma, self.layout, seq.period, seq.offset, set(names))
            emitted = {name: emission(p, cam) for name, p in patterns.items()}
        frame_count = sum(g.frames for g in groups)
        bytes_out = frames_dtype == torch.uint8
        buffer = frame_buffer((B, frame_count, H, W), dev, torch.uint8 if bytes_out and fused else torch.float32)
        k = cam.sensitivity * cam.gain * cam.exposure
        shiny = split_black(shading.shiny, shading.shiny_ambient, cam)
        terms = {"shiny": exposure_terms(*shiny, k, cam),
                 "diffuse": exposure_terms(*split_black(shading.diffuse, shading.diffuse_ambient, cam), k, cam)}
        for e, t in enumerate(cam.bracket):
            terms[e] = exposure_terms(*shiny, k * t, cam)
        # Exposure, noise and quantisation chunk by chunk: ~1 MB of frames at a
        # time stays in cache through all the passes (on the CPU the memory
        # traffic, not the arithmetic, is what this stage costs). The chunk
        # depends on the image size only, never on the batch, and every group
        # has its own noise stream: a sample's bytes do not depend on the
        # batch or on which other keys are rendered.
        chunk = max(1, (1 << 18) // (H * W)) if dev.type == "cpu" else buffer.shape[1]
        z_buf, sd_buf = (None, None) if fused else self._scratch((B, chunk, H, W))
        start = 0
        for group in groups:
            s_term, a_term = terms[group.key.split("/")[0] if group.exposure is None else group.exposure]
            E = emitted[group.sequence]
            if fused:  # one pass per frame, noise from the kernel's own per-frame streams
                seeds = None if noise_seeds is None else [_group_seed(s, group) for s in noise_seeds]
                form_frames_native(buffer[:, start:start + group.frames], s_term, a_term, E, seeds, cam.gain, cam)
                start += group.frames
                continue
            generators = None if noise_seeds is None else [
                torch.Generator(device=dev).manual_seed(_group_seed(s, group)) for s in noise_seeds]
            for a in range(0, group.frames, chunk):
                n = min(chunk, group.frames - a)
                out = buffer[:, start + a:start + a + n]
                expose_into(out, s_term, a_term, E[:, a:a + n])
                if cam.camera_blur_px > 0:
                    out.copy_(gaussian_blur(out, cam.camera_blur_px))
                z = None
                if generators is not None:
                    z = z_buf[:, :n]
                    for b, g in enumerate(generators):
                        z[b].normal_(generator=g)
                finish(out, z, cam.gain, cam, sd_buf[:, :n])
            start += group.frames
        if bytes_out and buffer.dtype != torch.uint8:  # the torch stage: k / 255 back to k, exactly
            float_buffer, buffer = buffer, frame_buffer(buffer.shape, dev, torch.uint8)
            torch.mul(float_buffer, 255.0, out=float_buffer).round_()
            buffer.copy_(float_buffer)
        return self._name_frames(buffer, groups, bracket_full)

    def _name_frames(self, buffer: Tensor, groups: list[FrameGroup], bracket_full: bool) -> dict[str, Tensor]:
        B, _, H, W = buffer.shape
        E = len(self.config.camera.bracket)
        out: dict[str, Tensor] = {}
        start = 0
        for group in groups:
            if group.exposure is None:
                out[group.key] = buffer[:, start:start + group.frames]
            elif group.exposure == 0:
                block = buffer[:, start:start + E * group.frames].view(B, E, group.frames, H, W)
                out[group.key] = block
                if bracket_full and group.sequence in self.config.sequence.bracket_sequences:
                    out[f"bracket/{group.sequence}"] = block
            start += group.frames
        out["bracket/times"] = torch.tensor(self.config.camera.bracket, dtype=torch.float32,
                                            device=buffer.device).expand(B, E).clone()
        return out

    def _capture(self, seed, scenes, plans, maps, geo: Geometry, noise: bool, bracket_full: bool,
                 keys: Collection[str] | None = None, frames_dtype: torch.dtype = torch.float32) -> dict:
        seq = self.config.sequence
        B = len(plans)
        H, W = self.size
        shading = self.shade(plans, maps, geo)
        seeds = [sample_seed(seed, s) for s in scenes] if noise else None
        out = self.form_images(shading, seeds, bracket_full, keys, frames_dtype)
        mask = (geo.ids > 0).reshape(B, H, W)
        out["truth/phase"] = shading.projector_x * (2 * math.pi / seq.period)
        out["truth/depth"] = geo.points[..., 2].reshape(B, H, W)
        out["truth/mask"] = mask
        out["truth/ids"] = geo.ids.reshape(B, H, W)
        out["truth/normals"] = geo.normals.reshape(B, H, W, 3).permute(0, 3, 1, 2).contiguous()
        if keys is None or "npr" in keys:
            out["npr"] = self.npr(out[f"shiny/{seq.npr_sequence}"], mask)
        out["family"] = torch.tensor([p.family for p in plans], device=self.device)
        out["index"] = torch.tensor(list(scenes), device=self.device)
        return out

    def _scratch(self, shape: torch.Size) -> tuple[Tensor, Tensor]:
        """Two reusable buffers of ``shape`` (noise draws, noise deviation), kept between calls."""
        cached = getattr(self, "_scratch_buffers", None)
        if cached is None or cached[0].shape != shape:
            cached = (torch.empty(shape, device=self.device), torch.empty(shape, device=self.device))
            self._scratch_buffers = cached
        return cached

    def npr(self, frames: Tensor, mask: Tensor) -> Tensor:
        """Non-phase regions: foreground pixels whose shiny frames ``(B, N, H, W)`` give no valid phase.

        Saturated (any frame >= 254/255), under-modulated (B < min_modulation
        grey levels) or underexposed (brightest frame < camera.dark_level).
        """
        seq, cam = self.config.sequence, self.config.camera
        return mask & ~phase_usable(frames, seq.min_modulation, underexposure=cam.dark_level / 255.0)
