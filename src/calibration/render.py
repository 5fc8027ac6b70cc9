"""Simulated calibration captures: a planar board at known poses, lit by the
projector's Gray-code and phase-shift sequences along both projector axes.

Image formation (direct illumination, no interreflection; docs/simulate.md
"Limitations"): for each camera pixel the ray is intersected with the board
plane, the surface point ``X`` is projected into the projector with the core
geometry's ``project`` (distortion included), and

    I = albedo(X) * (gain * pattern(x_p) + ambient)

where ``pattern`` is the projected image's value at the projector coordinate
``x_p`` (docs/scan_format.md conventions, via ``structured_light.patterns``). The board
albedo has blurred (linear-ramp, symmetric) edges wider than a pixel, so a
point sample at the pixel centre is alias-free and the corners stay exactly at
the board features; the pattern is sampled at the pixel centre too, which is
what the decoder reconstructs.

The capture is written in the calibration folder layout of docs/deploy.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from src.structured_light import geometry, patterns
from src.structured_light.io import PhaseShiftSpec, Projector, Scan, atomic_directory, write_calibration, write_scan

from .board import Board
from .capture import CAPTURE_FILE, FORMAT_VERSION

AXES = ("x", "y")


@dataclass(frozen=True)
class CaptureSpec:
    """What the projector shows and how the camera records it."""

    sequence: str = "ps4"
    steps: int = 4
    period: float = 40.0
    bits: int = 5
    inverse: bool = True        # Gray-code inverse images (per-pixel thresholds)
    complementary: bool = True  # complementary Gray bit (period-edge correction)
    offset: float = 0.0
    gain: float = 0.8           # light paper under full projector light -> 0.72 of full scale
    ambient: float = 0.03
    noise: float = 0.0          # Gaussian sigma, fraction of full scale
    blur: float = 1.2           # mm, optical blur of the board's edges (>= 1.5 px at these poses)
    bit_depth: int = 8


def rotation(rx: float, ry: float, rz: float) -> torch.Tensor:
    """`(3, 3)` float64 rotation ``Rz @ Ry @ Rx`` from angles in degrees."""
    ax, ay, az = (math.radians(a) for a in (rx, ry, rz))
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    Rx = torch.tensor([[1, 0, 0], [0, cx, -sx], [0, sx, cx]], dtype=torch.float64)
    Ry = torch.tensor([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]], dtype=torch.float64)
    Rz = torch.tensor([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]], dtype=torch.float64)
    return Rz @ Ry @ Rx


def look_at_rig(camera: geometry.PinholeModel, projector: geometry.PinholeModel,
                baseline: float = 150.0, distance: float = 500.0) -> geometry.Rig:
    """A rig whose projector sits ``baseline`` mm to the camera's right and
    looks at the point ``distance`` mm down the camera's optical axis."""
    centre = torch.tensor([baseline, 0.0, 0.0], dtype=torch.float64)
    target = torch.tensor([0.0, 0.0, distance], dtype=torch.float64)
    z = (target - centre) / (target - centre).norm()
    x = torch.linalg.cross(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), z)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])            # rows: projector axes in camera frame
    T = -R @ centre                       # X_p = R X_c + T
    return geometry.Rig(camera, projector, R, T)


def default_rig(camera_size=(640, 512)) -> geometry.Rig:
    """Test rig: small camera with mild radial distortion, 1280x720 projector
    with an offset principal point (projectors throw upwards) and slight
    distortion."""
    w, h = camera_size
    f = 1.4 * w
    camera = geometry.PinholeModel(
        torch.tensor([[f, 0, (w - 1) / 2 + 3.0], [0, f, (h - 1) / 2 - 2.0], [0, 0, 1]], dtype=torch.float64),
        torch.tensor([-0.12, 0.08, 0.0005, -0.0003, 0.0], dtype=torch.float64), (w, h))
    projector = geometry.PinholeModel(
        torch.tensor([[1500.0, 0, 640.0], [0, 1500.0, 500.0], [0, 0, 1]], dtype=torch.float64),
        torch.tensor([0.03, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64), (1280, 720))
    return look_at_rig(camera, projector)


def board_corners_3d(board: Board, R_b: torch.Tensor, t_b: torch.Tensor) -> torch.Tensor:
    """Paper outline corners `(4, 3)` in the camera frame."""
    u0, u1, v0, v1 = board.extent()
    uv = torch.tensor([[u0, v0, 0], [u1, v0, 0], [u1, v1, 0], [u0, v1, 0]], dtype=torch.float64)
    return uv @ R_b.T + t_b


def _inside(uv: torch.Tensor, size, margin: float) -> bool:
    w, h = size
    return bool(((uv[..., 0] >= margin) & (uv[..., 0] <= w - 1 - margin)
                 & (uv[..., 1] >= margin) & (uv[..., 1] <= h - 1 - margin)).all())


def sample_poses(rig: geometry.Rig, board: Board, n: int, seed: int = 0, distance: float = 500.0,
                 max_tilt: float = 30.0, max_tries: int = 10000) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``n`` board poses `(R_b (3, 3), t_b (3,))`, board -> camera frame, whose
    whole paper is inside both the camera and the projector image.

    Tilts alternate in sign so Zhang's method sees well-spread normals.
    """
    g = np.random.default_rng(seed)
    u0, u1, v0, v1 = board.extent()
    centre = torch.tensor([(u0 + u1) / 2, (v0 + v1) / 2, 0.0], dtype=torch.float64)
    poses = []
    for _ in range(max_tries):
        if len(poses) == n:
            return poses
        k = len(poses)
        rx = (1 if k % 2 else -1) * g.uniform(0.3, 1.0) * max_tilt
        ry = (1 if (k // 2) % 2 else -1) * g.uniform(0.3, 1.0) * max_tilt
        R_b = rotation(rx, ry, g.uniform(-15, 15))
        target = torch.tensor([g.uniform(-30, 30), g.uniform(-25, 25), distance + g.uniform(-60, 60)],
                              dtype=torch.float64)
        t_b = target - R_b @ centre
        corners = board_corners_3d(board, R_b, t_b)
        if not _inside(geometry.project(rig.camera, corners), rig.camera.size, 4.0):
            continue
        if not _inside(geometry.project(rig.projector, corners, rig.R, rig.T), rig.projector.size, 2.0):
            continue
        poses.append((R_b, t_b))
    raise RuntimeError(f"sample_poses: found only {len(poses)} of {n} poses with the board inside "
                       "both the camera and the projector view; move the board or change the rig")


def intersect_board(rays: torch.Tensor, R_b: torch.Tensor,
                    t_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera rays `(..., 3)` -> (surface points `(..., 3)` camera frame,
    board coordinates `(..., 2)` mm); NaN where the ray misses the plane."""
    normal = R_b[:, 2]
    denom = rays @ normal
    s = (t_b @ normal) / denom
    s = torch.where((denom.abs() > 1e-12) & (s > 0), s, torch.full_like(s, float("nan")))
    X = rays * s[..., None]
    board_uv = (X - t_b) @ R_b[:, :2]
    return X, board_uv


def _projector_coordinates(rig: geometry.Rig, X: torch.Tensor) -> torch.Tensor:
    """`(..., 2)` projector pixel coordinates of points X; NaN outside the projector image."""
    up = geometry.project(rig.projector, X, rig.R, rig.T)
    w, h = rig.projector.size
    inside = (up[..., 0] >= -0.5) & (up[..., 0] <= w - 0.5) & (up[..., 1] >= -0.5) & (up[..., 1] <= h - 0.5)
    return torch.where(inside[..., None], up, torch.full_like(up, float("nan")))


class BoardRenderer:
    """Renders board poses for one rig; the camera rays (Newton undistortion of
    every pixel, the expensive part) are computed once."""

    def __init__(self, rig: geometry.Rig, board: Board, spec: CaptureSpec = CaptureSpec()):
        self.rig, self.board, self.spec = rig, board, spec
        w, h = rig.camera.size
        self.rays = geometry.camera_rays(rig.camera, h, w)  # (H, W, 3), z = 1

    def render(self, R_b: torch.Tensor, t_b: torch.Tensor,
               generator: torch.Generator | None = None) -> dict[str, dict]:
        """One board pose -> ``{axis: images}`` for axis ``x`` and ``y``, each
        ``{"ps": (N, H, W), "gray": (bits, H, W), "gray_inverse", "complementary",
        "white", "black"}`` float32 in [0, 1] (quantised to ``spec.bit_depth``)."""
        rig, spec = self.rig, self.spec
        X, board_uv = intersect_board(self.rays, R_b, t_b)
        albedo = self.board.albedo(board_uv[..., 0], board_uv[..., 1], spec.blur).nan_to_num(0.0).float()
        proj = _projector_coordinates(rig, X)
        lit = proj.isfinite().all(-1)

        def camera_image(pattern: torch.Tensor) -> torch.Tensor:
            light = torch.where(lit, spec.gain * pattern.nan_to_num(0.0).float(), torch.zeros((), dtype=torch.float32))
            img = albedo * (light + spec.ambient)
            if spec.noise > 0:
                img = img + spec.noise * torch.randn(img.shape, generator=generator, dtype=img.dtype)
            levels = 2 ** spec.bit_depth - 1
            return (img.clamp(0, 1) * levels).round().div(levels)

        out = {}
        for i, axis in enumerate(AXES):
            x = proj[..., i]
            images = {
                "ps": camera_image(patterns.phase_shift_intensity(x, spec.steps, spec.period, spec.offset)),
                "gray": camera_image(patterns.gray_code_intensity(x, spec.bits, spec.period)),
                "white": camera_image(torch.ones_like(x)),
                "black": camera_image(torch.zeros_like(x)),
            }
            if spec.inverse:
                images["gray_inverse"] = camera_image(
                    patterns.gray_code_intensity(x, spec.bits, spec.period, inverse=True))
            if spec.complementary:
                images["complementary"] = camera_image(patterns.complementary_intensity(x, spec.bits, spec.period))
            out[axis] = images
        return out


def _as_scan(images: dict, rig: geometry.Rig, axis: str, spec: CaptureSpec) -> Scan:
    w, h = rig.projector.size
    return Scan(
        phase_shift={spec.sequence: images["ps"]}, gray=images["gray"],
        gray_inverse=images.get("gray_inverse"), complementary=images.get("complementary"),
        white=images["white"], black=images["black"],
        projector=Projector(width=int(w), height=int(h), axis=axis),
        sequences={spec.sequence: PhaseShiftSpec(period=spec.period, offset=spec.offset)},
        bit_depth=spec.bit_depth,
    )


def write_capture(directory: str | Path, rig: geometry.Rig, board: Board,
                  poses: list[tuple[torch.Tensor, torch.Tensor]], spec: CaptureSpec = CaptureSpec(),
                  seed: int = 0, overwrite: bool = False) -> Path:
    """Render every pose and write a calibration capture folder (docs/deploy.md
    layout) plus the ground truth: ``truth/calibration.yaml`` (the rig) and
    ``truth/poses.yaml`` (board -> camera ``R``, ``t`` per pose)."""
    g = torch.Generator().manual_seed(seed)
    renderer = BoardRenderer(rig, board, spec)
    names = [f"pose_{k:02d}" for k in range(len(poses))]
    with atomic_directory(directory, overwrite=overwrite) as tmp:
        for name, (R_b, t_b) in zip(names, poses):
            views = renderer.render(R_b, t_b, g)
            for axis in AXES:
                write_scan(tmp / name / axis, _as_scan(views[axis], rig, axis, spec))
        meta = {"format": FORMAT_VERSION, "board": board.to_dict(), "poses": names}
        (tmp / CAPTURE_FILE).write_text(yaml.safe_dump(meta, sort_keys=False))
        (tmp / "truth").mkdir()
        write_calibration(tmp / "truth" / "calibration.yaml", rig)
        truth = {n: {"R": R.tolist(), "t": t.tolist()} for n, (R, t) in zip(names, poses)}
        (tmp / "truth" / "poses.yaml").write_text(yaml.safe_dump(truth, sort_keys=False, default_flow_style=None))
    return Path(directory)
