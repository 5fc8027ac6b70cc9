"""The example scan: a shiny hemispherical bump on a tilted matte board.

    python -m src.structured_light.example [--out data/examples/shiny_bump] [--overwrite]

An analytic scene seen by a calibrated camera/projector rig with mild lens
distortion (camera 320x256, projector 1280x720 like the paper's DLP3010),
forward-projected with the core geometry and the core pattern code:

- board: a 220 x 170 mm semi-glossy plane 420 mm away, tilted ~15 deg;
- bump: a dark metallic hemisphere (radius 40 mm);
- both have Blinn-Phong highlights that saturate the camera, so the classic
  decoders lose points there (ps4 decodes ~86 % of the reference points, the
  saturation-aware fit ~96 %, multi-exposure fusion with ``--exposures 0.25`` ~99.8 %);
- projector shadows behind the bump and the unlit image borders give
  ``truth.phase = NaN`` inside the mask, like a real scan.

Images: every phase-shift sequence asked for (default ps4 and ps3, period 40,
offset 0), 5-bit Gray code with inverse and complementary, white, black, then
``calibration.yaml`` and the ground truth (phase, depth, mask). Gaussian noise
and 8-bit quantisation; deterministic from ``seed``. :func:`render_example`
returns the :class:`~.io.Scan` in memory (tests use small sizes and extra
exposures); the script writes it with :func:`~.io.write_scan`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .geometry import PinholeModel, Rig, camera_rays, project
from .io import Exposure, PhaseShiftSpec, Projector, Scan, write_scan
from .patterns import complementary_intensity, gray_code_intensity, phase_shift_intensity

__all__ = ["example_rig", "render_example"]

_F64 = torch.float64
PROJECTOR_SIZE = (1280, 720)
PERIOD = 40
BITS = 5
STEPS = {"ps3": 3, "ps4": 4, "ps12": 12}
BOARD_CENTRE = (0.0, 10.0, 420.0)  # mm, camera frame
BOARD_HALF = (110.0, 85.0)  # mm
BUMP_AT = (-15.0, -5.0)  # mm, in board coordinates
BUMP_RADIUS = 40.0


def _look_at(centre: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(R, T)`` of a device at ``centre`` looking at ``target`` (camera frame, OpenCV axes)."""
    z = target - centre
    z = z / z.norm()
    x = torch.linalg.cross(torch.tensor([0.0, 1.0, 0.0], dtype=_F64), z)
    x = x / x.norm()
    R = torch.stack([x, torch.linalg.cross(z, x), z])
    return R, -R @ centre


def example_rig(width: int = 320, height: int = 256) -> Rig:
    """Camera (``width`` x ``height``, ~34 deg wide) with a projector 150 mm to its right, verging at 420 mm."""
    f = 520.0 * width / 320
    camera = PinholeModel(
        torch.tensor([[f, 0, (width - 1) / 2 + 1.5 * width / 320], [0, f, (height - 1) / 2 - width / 320], [0, 0, 1]], dtype=_F64),
        torch.tensor([-0.06, 0.02, 3e-4, -2e-4, 0.0], dtype=_F64), (width, height), "camera")
    projector = PinholeModel(
        torch.tensor([[1500.0, 0, 639.5], [0, 1500.0, 359.5], [0, 0, 1]], dtype=_F64),
        torch.tensor([0.02, 0.0, 0.0, 0.0, 0.0], dtype=_F64), PROJECTOR_SIZE, "projector")
    R, T = _look_at(torch.tensor([150.0, -10.0, 0.0], dtype=_F64), torch.tensor([0.0, 0.0, 420.0], dtype=_F64))
    return Rig(camera, projector, R, T)


def _board_frame() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Board centre, its in-plane axes ``u``, ``v`` and its normal (towards the camera)."""
    tilt_x, tilt_y = math.radians(15.0), math.radians(-10.0)
    rx = torch.tensor([[1, 0, 0], [0, math.cos(tilt_x), -math.sin(tilt_x)], [0, math.sin(tilt_x), math.cos(tilt_x)]], dtype=_F64)
    ry = torch.tensor([[math.cos(tilt_y), 0, math.sin(tilt_y)], [0, 1, 0], [-math.sin(tilt_y), 0, math.cos(tilt_y)]], dtype=_F64)
    axes = ry @ rx
    return torch.tensor(BOARD_CENTRE, dtype=_F64), axes[:, 0], axes[:, 1], -axes[:, 2]


def _sphere_hits(origin: torch.Tensor, d: torch.Tensor, centre: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
    """Smallest ray parameter > 0 where ``origin + t d`` meets the bump's front half, else inf."""
    oc = origin - centre
    a = (d * d).sum(-1)
    b = 2 * (d * oc).sum(-1)
    c = (oc * oc).sum(-1) - BUMP_RADIUS**2
    disc = b * b - 4 * a * c
    root = torch.sqrt(disc.clamp_min(0))
    best = torch.full_like(a, math.inf)
    for t in ((-b - root) / (2 * a), (-b + root) / (2 * a)):
        point = origin + t[..., None] * d
        ok = (disc >= 0) & (t > 1e-9) & (((point - centre) * normal).sum(-1) >= 0)
        best = torch.where(ok & (t < best), t, best)
    return best


def _surface(rays: torch.Tensor) -> dict[str, torch.Tensor]:
    """Ray-cast the scene: points ``(H, W, 3)``, normals, hit mask and bump mask."""
    centre, u, v, n = _board_frame()
    bump = centre + BUMP_AT[0] * u + BUMP_AT[1] * v
    zero = torch.zeros(3, dtype=_F64)
    t_plane = (centre @ n) / (rays @ n)
    on_plane = t_plane[..., None] * rays
    local = on_plane - centre
    inside = ((local @ u).abs() <= BOARD_HALF[0]) & ((local @ v).abs() <= BOARD_HALF[1])
    inside &= ((on_plane - bump).norm(dim=-1) > BUMP_RADIUS) & (t_plane > 0)
    t_plane = torch.where(inside, t_plane, torch.full_like(t_plane, math.inf))
    t_bump = _sphere_hits(zero, rays, bump, n)
    t = torch.minimum(t_plane, t_bump)
    on_bump = t_bump < t_plane
    points = t[..., None] * rays
    normals = torch.where(on_bump[..., None], (points - bump) / BUMP_RADIUS, n.expand_as(points))
    hit = torch.isfinite(t)
    points = points.masked_fill(~hit[..., None], float("nan"))
    return {"points": points, "normals": normals, "hit": hit, "bump": on_bump & hit, "bump_centre": bump, "n": n}


def _projector_light(rig: Rig, scene: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Projector pixel coordinates ``(H, W, 2)`` of every lit point and the lit mask (field of view, shadows)."""
    points = scene["points"]
    centre_p = -rig.R.T @ rig.T  # projector centre in the camera frame
    uv = project(rig.projector, points, rig.R, rig.T)
    w, h = rig.projector.size
    in_view = (uv[..., 0] >= -0.5) & (uv[..., 0] < w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < h - 0.5)
    to_light = centre_p - points
    facing = (scene["normals"] * to_light).sum(-1) > 0
    # Shadow: the segment projector -> point crosses the bump before reaching the point.
    s = _sphere_hits(centre_p.expand_as(points), points - centre_p, scene["bump_centre"], scene["n"])
    shadowed = s < 1 - 1e-7
    lit = scene["hit"] & in_view & facing & ~shadowed
    return uv.masked_fill(~lit[..., None], float("nan")), lit


def _radiance(rig: Rig, scene: dict[str, torch.Tensor], lit: torch.Tensor) -> torch.Tensor:
    """Image intensity per unit projector level ``(H, W)``: Lambert + Blinn-Phong.

    Board: albedo 0.6 with a narrow highlight (0.8 (n.h)^40); bump: dark metal, albedo
    0.15 with a broad one (3.0 (n.h)^6). Both highlights exceed full scale, which is
    the saturation the example is about.
    """
    points, normals = scene["points"], scene["normals"]
    centre_p = -rig.R.T @ rig.T
    light = centre_p - points
    light = light / light.norm(dim=-1, keepdim=True)
    view = -points / points.norm(dim=-1, keepdim=True)
    cos_l = (normals * light).sum(-1).clamp_min(0)
    half = light + view
    half = half / half.norm(dim=-1, keepdim=True)
    n_dot_h = (normals * half).sum(-1).clamp_min(0)
    bump = scene["bump"]
    diffuse = torch.where(bump, 0.15, 0.6) * cos_l
    specular = torch.where(bump, 3.0 * n_dot_h**6, 0.8 * n_dot_h**40)
    return torch.where(lit, diffuse + specular, torch.zeros_like(cos_l)).nan_to_num(0.0)


def _capture(x: torch.Tensor, lit: torch.Tensor, radiance: torch.Tensor, ambient: torch.Tensor,
             sequences: Sequence[str], offset: float, bits: int, exposure: float, noise: float,
             generator: torch.Generator) -> dict:
    """One exposure's images from the projector coordinate map ``x (H, W)`` (NaN where unlit)."""

    def shoot(pattern: torch.Tensor) -> torch.Tensor:
        signal = exposure * (ambient + radiance * pattern.nan_to_num(0.0))
        signal = signal + noise * torch.randn(signal.shape, generator=generator, dtype=_F64)
        return (signal.clamp(0, 1) * 255).round().div(255).float()

    ones = torch.ones_like(x)
    return {
        "phase_shift": {name: shoot(phase_shift_intensity(x, STEPS[name], PERIOD, offset)) for name in sequences},
        "gray": shoot(gray_code_intensity(x, bits, PERIOD)),
        "gray_inverse": shoot(gray_code_intensity(x, bits, PERIOD, inverse=True)),
        "complementary": shoot(complementary_intensity(x, bits, PERIOD)),
        "white": shoot(ones),
        "black": shoot(torch.zeros_like(x)),
    }


def render_example(width: int = 320, height: int = 256, *, sequences: Sequence[str] = ("ps4", "ps3"),
                   offset: float = 0.0, exposures: Sequence[float] = (), seed: int = 0,
                   noise: float = 0.6 / 255) -> Scan:
    """Render the example scene -> :class:`Scan` (8-bit, calibrated, with truth).

    Args:
        width, height: camera image size (the rig's intrinsics scale with it).
        sequences: phase-shift sequences to capture, from ``ps3``, ``ps4``, ``ps12``.
        offset: pattern phase at ``x = 0`` (``-pi`` for crest-mid-period rigs).
        exposures: extra exposure times relative to the main capture (1.0).
        seed: noise seed; the scene itself is fixed.
        noise: standard deviation of the camera noise, fraction of full scale.
    """
    unknown = [s for s in sequences if s not in STEPS]
    if unknown or not sequences:
        raise ValueError(f"sequences: expected names from {sorted(STEPS)}, got {list(sequences)}")
    rig = example_rig(width, height)
    rays = camera_rays(rig.camera)
    scene = _surface(rays)
    uv, lit = _projector_light(rig, scene)
    x = uv[..., 0]
    radiance = _radiance(rig, scene, lit)
    ambient = torch.where(scene["hit"], 0.03, 0.01).to(_F64)
    generator = torch.Generator().manual_seed(seed)
    main = _capture(x, lit, radiance, ambient, sequences, offset, BITS, 1.0, noise, generator)
    extra = [Exposure(time=t, prefix=f"e{t:g}/".replace(".", "p"),
                      **_capture(x, lit, radiance, ambient, sequences, offset, BITS, t, noise, generator))
             for t in exposures]
    truth_phase = torch.where(lit, x * (2 * math.pi / PERIOD), torch.full_like(x, float("nan")))
    return Scan(
        **main,
        projector=Projector(width=PROJECTOR_SIZE[0], height=PROJECTOR_SIZE[1], axis="x"),
        sequences={name: PhaseShiftSpec(period=PERIOD, offset=offset) for name in sequences},
        calibration=rig,
        exposures=extra,
        truth={
            "phase": truth_phase.float().numpy(),
            "depth": scene["points"][..., 2].float().numpy(),
            "mask": scene["hit"].numpy().astype(bool),
        },
        bit_depth=8,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="data/examples/shiny_bump", help="scan folder to create")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=256)
    parser.add_argument("--sequences", default="ps4,ps3", help="comma-separated, from ps3, ps4, ps12")
    parser.add_argument("--offset", type=float, default=0.0)
    parser.add_argument("--exposures", default="", help="comma-separated extra exposure times, e.g. 0.25")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    scan = render_example(args.width, args.height, sequences=[s for s in args.sequences.split(",") if s],
                          offset=args.offset, exposures=[float(t) for t in args.exposures.split(",") if t],
                          seed=args.seed)
    try:
        out = write_scan(args.out, scan, overwrite=args.overwrite)
    except FileExistsError:
        print(f"example: error: {args.out} exists and is not empty (use --overwrite to replace it)", file=sys.stderr)
        return 2
    size = sum(p.stat().st_size for p in Path(out).rglob("*") if p.is_file())
    print(f"example: wrote {out} ({size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
