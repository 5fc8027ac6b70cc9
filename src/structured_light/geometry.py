"""Pinhole camera/projector geometry with OpenCV distortion, and triangulation.

Conventions (``shared/SCAN_FORMAT.md``, OpenCV): pixel centres on integer coordinates,
``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, distortion ``(k1, k2, p1, p2, k3)`` applied
to normalized coordinates ``(X/Z, Y/Z)``; the rig maps camera to projector frame with
``X_p = R @ X_c + T``; millimetres throughout.

Everything is computed in float64 (sub-micron triangulation needs it) and returned in the
caller's floating dtype; all functions are vectorised over arbitrary leading shapes, work
on any device and are differentiable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "PinholeModel",
    "Rig",
    "camera_rays",
    "depth_map",
    "distort",
    "distort_normalized",
    "point_cloud",
    "project",
    "projector_coordinate",
    "triangulate",
    "undistort",
]

_F64 = torch.float64


def _finite_tensor(value, name: str, shape: tuple[int, ...]) -> Tensor:
    t = value.to(_F64).clone() if isinstance(value, Tensor) else torch.as_tensor(value, dtype=_F64)
    if tuple(t.shape) != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: contains non-finite values: {t.tolist()}")
    return t


@dataclass(frozen=True)
class PinholeModel:
    """Intrinsics of a camera or projector.

    Args:
        K: ``(3, 3)`` intrinsic matrix (``fx, fy > 0``, last row ``[0, 0, 1]``).
        dist: OpenCV distortion ``(k1, k2, p1, p2, k3)``; 4 or fewer values are zero-padded.
        size: ``(width, height)`` in pixels.
        name: used in error messages (``"camera"``, ``"projector"``).
    """

    K: Tensor
    dist: Tensor
    size: tuple[int, int]
    name: str = "model"

    def __post_init__(self) -> None:
        K = _finite_tensor(self.K, f"{self.name}.K", (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or not torch.equal(K[2], K.new_tensor([0.0, 0.0, 1.0])):
            raise ValueError(
                f"{self.name}.K: singular or not an intrinsic matrix (need fx, fy > 0, K[1][0] = 0, "
                f"last row [0, 0, 1]), got {K.tolist()}"
            )
        dist = torch.as_tensor(self.dist, dtype=_F64).reshape(-1).to(K.device)
        if dist.numel() > 5:
            raise ValueError(f"{self.name}.dist: expected up to 5 coefficients (k1, k2, p1, p2, k3), got {dist.numel()}")
        dist = _finite_tensor(torch.cat([dist, dist.new_zeros(5 - dist.numel())]), f"{self.name}.dist", (5,))
        size = tuple(int(v) for v in self.size) if len(self.size) == 2 else None
        if size is None or min(size) <= 0 or any(float(a) != b for a, b in zip(self.size, size)):
            raise ValueError(f"{self.name}.size: expected (width, height) positive integers, got {self.size!r}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "size", size)

    @property
    def has_distortion(self) -> bool:
        return bool((self.dist != 0).any())

    def to(self, device: torch.device | str) -> "PinholeModel":
        return PinholeModel(self.K.to(device), self.dist.to(device), self.size, self.name)


@dataclass(frozen=True)
class Rig:
    """Camera + projector with the rigid transform ``X_p = R @ X_c + T`` (mm)."""

    camera: PinholeModel
    projector: PinholeModel
    R: Tensor
    T: Tensor

    def __post_init__(self) -> None:
        for field in ("camera", "projector"):
            if not isinstance(getattr(self, field), PinholeModel):
                raise TypeError(f"Rig.{field}: expected a PinholeModel, got {type(getattr(self, field)).__name__}")
        R = _finite_tensor(self.R, "Rig.R", (3, 3))
        T = _finite_tensor(torch.as_tensor(self.T, dtype=_F64).reshape(-1), "Rig.T", (3,))
        ortho = (R @ R.T - torch.eye(3, dtype=_F64, device=R.device)).abs().max()
        if ortho > 1e-6 or torch.linalg.det(R) <= 0:
            raise ValueError(
                f"Rig.R: expected a rotation matrix (R @ R.T = I within 1e-6, det = +1), got {R.tolist()} "
                f"(max |R R^T - I| = {float(ortho):.3g}, det = {float(torch.linalg.det(R)):.6g})"
            )
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "T", T.to(R.device))

    def to(self, device: torch.device | str) -> "Rig":
        return Rig(self.camera.to(device), self.projector.to(device), self.R.to(device), self.T.to(device))


# ----------------------------------------------------------------------------- lens model
def _intrinsics(model: PinholeModel, device: torch.device):
    K = model.K.to(device)
    k1, k2, p1, p2, k3 = model.dist.to(device).unbind()
    return K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2], (k1, k2, p1, p2, k3)


def _out_dtype(t: Tensor) -> torch.dtype:
    return t.dtype if t.is_floating_point() else _F64


def _distort_xy(x: Tensor, y: Tensor, dist) -> tuple[Tensor, Tensor]:
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy = x * y
    return x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy


def distort_normalized(model: PinholeModel, xy: Tensor) -> Tensor:
    """OpenCV lens distortion of ideal normalized coordinates ``(..., 2)`` -> ``(..., 2)``."""
    xy64 = xy.to(_F64)
    *_, dist = _intrinsics(model, xy.device)
    xd, yd = _distort_xy(xy64[..., 0], xy64[..., 1], dist)
    return torch.stack([xd, yd], -1).to(_out_dtype(xy))


def distort(model: PinholeModel, xy_norm: Tensor) -> Tensor:
    """Ideal normalized coordinates ``(..., 2)`` -> distorted pixel coordinates ``(..., 2)``.

    The inverse of :func:`undistort`.
    """
    fx, fy, s, cx, cy, dist = _intrinsics(model, xy_norm.device)
    xy64 = xy_norm.to(_F64)
    xd, yd = _distort_xy(xy64[..., 0], xy64[..., 1], dist)
    return torch.stack([fx * xd + s * yd + cx, fy * yd + cy], -1).to(_out_dtype(xy_norm))


def undistort(model: PinholeModel, uv: Tensor, iterations: int = 8, init: Tensor | None = None) -> Tensor:
    """Distorted pixel coordinates ``(..., 2)`` -> ideal normalized coordinates ``(..., 2)``.

    Newton's method on the distortion map with its analytic Jacobian, started from the
    distorted normalized point (or ``init``); it converges quadratically where OpenCV's
    fixed-point iteration converges linearly. Points where it does not converge to
    1e-9 (beyond the fold of a strong barrel distortion) come back NaN.
    """
    if uv.shape[-1:] != (2,):
        raise ValueError(f"uv: expected pixel coordinates (..., 2), got shape {tuple(uv.shape)}")
    fx, fy, s, cx, cy, dist = _intrinsics(model, uv.device)
    uv64 = uv.to(_F64)
    yd = (uv64[..., 1] - cy) / fy
    xd = (uv64[..., 0] - cx - s * yd) / fx
    if not model.has_distortion:
        return torch.stack([xd, yd], -1).to(_out_dtype(uv))
    k1, k2, p1, p2, k3 = dist
    x, y = (xd, yd) if init is None else (init[..., 0].to(_F64), init[..., 1].to(_F64))
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + r2 * (3 * k3))  # d radial / d r2
        xy = x * y
        ex = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x) - xd
        ey = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy - yd
        jxx = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        jyy = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        jxy = 2 * xy * dradial + 2 * p1 * x + 2 * p2 * y  # the Jacobian is symmetric
        det = jxx * jyy - jxy * jxy
        x = x - (jyy * ex - jxy * ey) / det
        y = y - (jxx * ey - jxy * ex) / det
    ex, ey = _distort_xy(x, y, dist)
    converged = ((ex - xd).abs() + (ey - yd).abs()) < 1e-9 * (1 + xd.abs() + yd.abs())
    out = torch.stack([x, y], -1).masked_fill(~converged[..., None], float("nan"))
    return out.to(_out_dtype(uv))


def project(model: PinholeModel, X: Tensor, R: Tensor | None = None, T: Tensor | None = None) -> Tensor:
    """Project 3D points ``(..., 3)`` to distorted pixel coordinates ``(..., 2)`` of ``model``.

    With ``R``/``T`` the points are first mapped ``X' = R @ X + T`` (e.g. camera frame to
    projector frame with the rig's ``R``, ``T``). Points at or behind the centre
    (``Z' <= 0``) and NaN points give NaN.
    """
    if X.shape[-1:] != (3,):
        raise ValueError(f"X: expected 3D points (..., 3), got shape {tuple(X.shape)}")
    X64 = X.to(_F64)
    if R is not None:
        X64 = X64 @ torch.as_tensor(R, dtype=_F64, device=X.device).T
    if T is not None:
        X64 = X64 + torch.as_tensor(T, dtype=_F64, device=X.device).reshape(3)
    z = X64[..., 2]
    ahead = z > 0
    z = torch.where(ahead, z, torch.ones_like(z))
    uv = distort(model, X64[..., :2] / z[..., None])
    return uv.masked_fill(~ahead[..., None], float("nan")).to(_out_dtype(X))


def _pixel_grid(height: int, width: int, device) -> Tensor:
    v, u = torch.meshgrid(
        torch.arange(height, dtype=_F64, device=device), torch.arange(width, dtype=_F64, device=device), indexing="ij"
    )
    return torch.stack([u, v], -1)


def camera_rays(model: PinholeModel, height: int | None = None, width: int | None = None, device=None) -> Tensor:
    """Undistorted viewing ray of every pixel, ``(H, W, 3)`` float64 with ``z = 1``.

    So a point at depth ``z`` along pixel ``(v, u)`` is ``z * rays[v, u]``. ``height``/``width``
    default to ``model.size`` and must match it when given.
    """
    w, h = model.size
    if (height is not None and height != h) or (width is not None and width != w):
        raise ValueError(f"camera_rays: image {height}x{width} (HxW) does not match {model.name}.size {w}x{h} (WxH)")
    xy = undistort(model, _pixel_grid(h, w, device if device is not None else model.K.device))
    return torch.cat([xy, torch.ones_like(xy[..., :1])], -1)


# ----------------------------------------------------------------------------- triangulation
def projector_coordinate(phase: Tensor, period: float) -> Tensor:
    """Absolute phase -> projector pixel coordinate along the coded axis: ``phase * period / (2*pi)``."""
    return phase * (period / (2 * math.pi))


def triangulate(
    rig: Rig,
    proj_x: Tensor,
    axis: str = "x",
    iterations: int = 8,
    rays: Tensor | None = None,
) -> Tensor:
    """3D point of every camera pixel from its projector coordinate along the coded axis.

    Each pixel's undistorted camera ray is intersected with the plane through the projector
    centre that contains its projector column (``axis="x"``; row for ``"y"``). The projector
    coordinate is a *distorted* pixel coordinate, so undistorting it needs the other
    projector coordinate too: start from the principal point, then repeatedly take it from
    the current 3D estimate's projection, undistort, and re-intersect. Without projector
    distortion one pass is exact.

    Args:
        rig: calibration.
        proj_x: ``(B, H, W)`` (or ``(H, W)``) projector pixel coordinate, NaN where unknown;
            ``H, W`` must match ``rig.camera.size``.
        axis: coded projector axis, ``"x"`` or ``"y"``.
        iterations: distortion-correction passes.
        rays: optional precomputed :func:`camera_rays` ``(H, W, 3)``.

    Returns:
        ``(B, H, W, 3)`` points in the camera frame, mm; NaN where ``proj_x`` is NaN, the ray
        is parallel to the plane, or the point would lie behind the camera or projector.
    """
    if axis not in ("x", "y"):
        raise ValueError(f"axis: expected 'x' or 'y', got {axis!r}")
    w, h = rig.camera.size
    if proj_x.ndim < 2 or tuple(proj_x.shape[-2:]) != (h, w):
        raise ValueError(
            f"proj_x: expected (B, H, W) with H, W = {h}, {w} (rig.camera.size), got shape {tuple(proj_x.shape)}"
        )
    device = proj_x.device
    if rays is None:
        rays = camera_rays(rig.camera, device=device)
    rays = rays.to(device=device, dtype=_F64)
    R, T = rig.R.to(device), rig.T.to(device)
    coded = proj_x.to(_F64)
    rotated = rays @ R.T  # R d: ray direction in the projector frame, (H, W, 3)
    c = 0 if axis == "x" else 1  # index of the coded coordinate
    f_p = rig.projector.K.to(device)
    other = torch.full_like(coded, float(f_p[1 - c, 2]))  # principal point to start
    passes = iterations if rig.projector.has_distortion else 1
    xy_p = None
    for _ in range(passes):
        uv = torch.stack([coded, other] if c == 0 else [other, coded], -1)
        xy_p = undistort(rig.projector, uv, iterations=8 if xy_p is None else 3, init=xy_p)
        a = xy_p[..., c]
        # Plane {X_p : X_p[c] = a * X_p[2]} through the projector centre; X_p = t R d + T.
        denom = rotated[..., c] - a * rotated[..., 2]
        t = -(T[c] - a * T[2]) / denom
        X_p = t[..., None] * rotated + T
        z_p = X_p[..., 2]
        ahead = z_p > 0
        xy = X_p[..., :2] / torch.where(ahead, z_p, torch.ones_like(z_p))[..., None]
        other = distort(rig.projector, xy)[..., 1 - c]
        # Keep a valid projector point for the next warm start.
        xy_p = torch.where(torch.isfinite(xy_p), xy_p, torch.zeros_like(xy_p))
    points = t[..., None] * rays
    bad = ~(torch.isfinite(t) & (t > 0) & ahead & torch.isfinite(coded))
    return points.masked_fill(bad[..., None], float("nan")).to(_out_dtype(proj_x))


def depth_map(points: Tensor) -> Tensor:
    """Depth along the camera z axis, ``(B, H, W, 3)`` -> ``(B, H, W)`` (NaN where no point)."""
    if points.shape[-1:] != (3,):
        raise ValueError(f"points: expected (..., 3), got shape {tuple(points.shape)}")
    return points[..., 2]


def point_cloud(points: Tensor, valid: Tensor | None = None) -> Tensor:
    """Finite points (and ``valid``, if given) of ``(B, H, W, 3)`` as ``(M, 3)``."""
    if points.shape[-1:] != (3,):
        raise ValueError(f"points: expected (..., 3), got shape {tuple(points.shape)}")
    keep = torch.isfinite(points).all(-1)
    if valid is not None:
        if valid.shape != keep.shape:
            raise ValueError(f"valid: expected shape {tuple(keep.shape)} matching points, got {tuple(valid.shape)}")
        keep = keep & valid
    return points[keep]
