"""Pinhole camera/projector geometry with OpenCV distortion, and triangulation.

Conventions (``docs/scan_format.md``, OpenCV): pixel centres on integer coordinates,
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
from typing import NamedTuple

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
class _Lens(NamedTuple):
    fx: float | Tensor
    fy: float | Tensor
    skew: float | Tensor
    cx: float | Tensor
    cy: float | Tensor
    k1: float | Tensor
    k2: float | Tensor
    p1: float | Tensor
    p2: float | Tensor
    k3: float | Tensor
    tangential: bool


def _lens(model: PinholeModel, device: torch.device) -> _Lens:
    """Intrinsics as Python floats (fewer, fused per-pixel ops), or as tensors when a
    calibration parameter requires grad, so gradients reach it."""
    if model.K.requires_grad or model.dist.requires_grad:
        K, dist = model.K.to(device), model.dist.to(device)
        return _Lens(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2], *dist.unbind(), True)
    (fx, skew, cx), (_, fy, cy), _ = model.K.tolist()
    k1, k2, p1, p2, k3 = model.dist.tolist()
    return _Lens(fx, fy, skew, cx, cy, k1, k2, p1, p2, k3, p1 != 0 or p2 != 0)


def _out_dtype(t: Tensor) -> torch.dtype:
    return t.dtype if t.is_floating_point() else _F64


def _distort_xy(x: Tensor, y: Tensor, lens: _Lens) -> tuple[Tensor, Tensor]:
    """OpenCV distortion of normalized ``x, y`` (same shape, float64)."""
    r2 = torch.addcmul(x * x, y, y)
    radial = (r2 * lens.k3).add_(lens.k2).mul_(r2).add_(lens.k1).mul_(r2).add_(1.0)
    xd, yd = x * radial, y * radial
    if lens.tangential:
        xy2 = (x * y).mul_(2.0)
        xd = xd + lens.p1 * xy2 + lens.p2 * (r2 + 2 * x * x)
        yd = yd + lens.p1 * (r2 + 2 * y * y) + lens.p2 * xy2
    return xd, yd


def _to_pixels(xd: Tensor, yd: Tensor, lens: _Lens) -> tuple[Tensor, Tensor]:
    u = xd * lens.fx + lens.cx
    if not (isinstance(lens.skew, float) and lens.skew == 0.0):
        u = u + lens.skew * yd
    return u, yd * lens.fy + lens.cy


def _from_pixels(u: Tensor, v: Tensor, lens: _Lens) -> tuple[Tensor, Tensor]:
    yd = (v - lens.cy) / lens.fy
    xd = u - lens.cx
    if not (isinstance(lens.skew, float) and lens.skew == 0.0):
        xd = xd - lens.skew * yd
    return xd / lens.fx, yd


def _undistort_xy(
    xd: Tensor, yd: Tensor, lens: _Lens, iterations: int, init: tuple[Tensor, Tensor] | None = None, tol: float = 1e-13
) -> tuple[Tensor, Tensor]:
    """Newton's method for ``distort(x, y) = (xd, yd)``; stops early once every step < ``tol``."""
    x, y = (xd, yd) if init is None else init
    k1, k2, k3, p1, p2 = lens.k1, lens.k2, lens.k3, lens.p1, lens.p2
    for _ in range(iterations):
        r2 = torch.addcmul(x * x, y, y)
        radial = (r2 * k3).add_(k2).mul_(r2).add_(k1).mul_(r2).add_(1.0)
        dradial = (r2 * (3 * k3)).add_(2 * k2).mul_(r2).add_(k1)  # d radial / d r2
        ex = x * radial - xd
        ey = y * radial - yd
        jxx = torch.addcmul(radial, x * x, dradial, value=2.0)
        jyy = torch.addcmul(radial, y * y, dradial, value=2.0)
        jxy = (x * y).mul_(dradial).mul_(2.0)  # the Jacobian is symmetric
        if lens.tangential:
            xy2 = 2 * x * y
            ex = ex + p1 * xy2 + p2 * (r2 + 2 * x * x)
            ey = ey + p1 * (r2 + 2 * y * y) + p2 * xy2
            jxx = jxx + 2 * p1 * y + 6 * p2 * x
            jyy = jyy + 6 * p1 * y + 2 * p2 * x
            jxy = jxy + 2 * p1 * x + 2 * p2 * y
        det = jxx * jyy - jxy * jxy
        step_x = (jyy * ex - jxy * ey) / det
        step_y = (jxx * ey - jxy * ex) / det
        x, y = x - step_x, y - step_y
        step = torch.maximum(step_x.detach().abs(), step_y.detach().abs()).nan_to_num_(0.0, 0.0, 0.0)
        if step.numel() == 0 or float(step.max()) < tol:
            break
    return x, y


def _converged(x: Tensor, y: Tensor, xd: Tensor, yd: Tensor, lens: _Lens) -> Tensor:
    ex, ey = _distort_xy(x, y, lens)
    return ((ex - xd).abs() + (ey - yd).abs()) < 1e-9 * (1 + xd.abs() + yd.abs())


def distort_normalized(model: PinholeModel, xy: Tensor) -> Tensor:
    """OpenCV lens distortion of ideal normalized coordinates ``(..., 2)`` -> ``(..., 2)``."""
    xy64 = xy.to(_F64)
    xd, yd = _distort_xy(xy64[..., 0], xy64[..., 1], _lens(model, xy.device))
    return torch.stack([xd, yd], -1).to(_out_dtype(xy))


def distort(model: PinholeModel, xy_norm: Tensor) -> Tensor:
    """Ideal normalized coordinates ``(..., 2)`` -> distorted pixel coordinates ``(..., 2)``.

    The inverse of :func:`undistort`.
    """
    lens = _lens(model, xy_norm.device)
    xy64 = xy_norm.to(_F64)
    u, v = _to_pixels(*_distort_xy(xy64[..., 0], xy64[..., 1], lens), lens)
    return torch.stack([u, v], -1).to(_out_dtype(xy_norm))


def undistort(model: PinholeModel, uv: Tensor, iterations: int = 10) -> Tensor:
    """Distorted pixel coordinates ``(..., 2)`` -> ideal normalized coordinates ``(..., 2)``.

    Newton's method on the distortion map with its analytic Jacobian, started from the
    distorted normalized point; it converges quadratically (typically 3-5 steps) where
    OpenCV's fixed-point iteration converges linearly. Points where it does not converge
    to 1e-9 (beyond the fold of a strong barrel distortion) come back NaN.
    """
    if uv.shape[-1:] != (2,):
        raise ValueError(f"uv: expected pixel coordinates (..., 2), got shape {tuple(uv.shape)}")
    lens = _lens(model, uv.device)
    uv64 = uv.to(_F64)
    xd, yd = _from_pixels(uv64[..., 0], uv64[..., 1], lens)
    if not model.has_distortion:
        return torch.stack([xd, yd], -1).to(_out_dtype(uv))
    x, y = _undistort_xy(xd, yd, lens, iterations)
    out = torch.stack([x, y], -1).masked_fill(~_converged(x, y, xd, yd, lens)[..., None], float("nan"))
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


_RAYS_CACHE: dict[tuple, Tensor] = {}


def _rays(model: PinholeModel, device) -> Tensor:
    """Cached camera rays: undistorting 2 megapixels takes a while and calibrations repeat."""
    device = torch.device(device if device is not None else model.K.device)
    differentiable = model.K.requires_grad or model.dist.requires_grad
    key = (tuple(model.K.flatten().tolist()), tuple(model.dist.tolist()), model.size, str(device))
    if not differentiable and key in _RAYS_CACHE:
        return _RAYS_CACHE[key]
    w, h = model.size
    xy = undistort(model, _pixel_grid(h, w, device))
    rays = torch.cat([xy, torch.ones_like(xy[..., :1])], -1)
    if not differentiable:
        if len(_RAYS_CACHE) >= 4:
            _RAYS_CACHE.pop(next(iter(_RAYS_CACHE)))
        _RAYS_CACHE[key] = rays
    return rays


def camera_rays(model: PinholeModel, height: int | None = None, width: int | None = None, device=None) -> Tensor:
    """Undistorted viewing ray of every pixel, ``(H, W, 3)`` float64 with ``z = 1``.

    So a point at depth ``z`` along pixel ``(v, u)`` is ``z * rays[v, u]``. ``height``/``width``
    default to ``model.size`` and must match it when given. NaN where the lens model cannot
    be inverted (far outside a strongly distorted field).
    """
    w, h = model.size
    if (height is not None and height != h) or (width is not None and width != w):
        raise ValueError(f"camera_rays: image {height}x{width} (HxW) does not match {model.name}.size {w}x{h} (WxH)")
    return _rays(model, device).clone()


# ----------------------------------------------------------------------------- triangulation
def projector_coordinate(phase: Tensor, period: float | Tensor) -> Tensor:
    """Absolute phase -> projector pixel coordinate along the coded axis: ``phase * period / (2*pi)``
    (``period``: a number, or a tensor that broadcasts against ``phase``)."""
    return phase * (period / (2 * math.pi))


def triangulate(
    rig: Rig,
    proj_x: Tensor,
    axis: str = "x",
    iterations: int = 10,
    rays: Tensor | None = None,
    tol: float = 1e-5,
) -> Tensor:
    """3D point of every camera pixel from its projector coordinate along the coded axis.

    Each pixel's undistorted camera ray is intersected with the plane through the projector
    centre that contains its projector column (``axis="x"``; row for ``"y"``). The projector
    coordinate is a *distorted* pixel coordinate, so undistorting it needs the other
    projector coordinate too: start from the principal point, then repeatedly take it from
    the current 3D estimate's projection, undistort, and re-intersect, until it moves less
    than ``tol`` pixels (at most ``iterations`` passes; typically 3-4). Without projector
    distortion one pass is exact. Only pixels with a finite ``proj_x`` are computed.

    Args:
        rig: calibration.
        proj_x: ``(B, H, W)`` (or ``(H, W)``) projector pixel coordinate, NaN where unknown;
            ``H, W`` must match ``rig.camera.size``.
        axis: coded projector axis, ``"x"`` or ``"y"``; it must run along the baseline
            (planes of the other axis nearly contain the baseline: no depth resolution).
        iterations: maximum distortion-correction passes.
        rays: optional precomputed :func:`camera_rays` ``(H, W, 3)`` (else cached per model).
        tol: convergence threshold on the other projector coordinate, pixels; it enters
            the points only through the distortion's cross terms (1e-5 px: ~1e-11 relative).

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
    rays = (_rays(rig.camera, device) if rays is None else rays).to(device=device, dtype=_F64)
    coded_all = proj_x.to(_F64).reshape(-1, h * w)
    b_idx, p_idx = torch.isfinite(coded_all).nonzero(as_tuple=True)
    coded = coded_all[b_idx, p_idx]  # (M,)
    d = rays.reshape(-1, 3)[p_idx].T  # (3, M): contiguous rows below
    R, T = rig.R.to(device), rig.T.to(device)
    rd = R @ d  # ray directions in the projector frame
    c = 0 if axis == "x" else 1  # index of the coded coordinate
    lens = _lens(rig.projector, device)
    # Pass 0 ignores the projector distortion (pinhole plane); each later pass undistorts
    # (coded, other) warm-started from the previous estimate's normalized projection, which
    # is within the distortion correction of the answer, so Newton needs 1-2 steps.
    a = _from_pixels(coded, torch.full_like(coded, lens.cy), lens)[0] if c == 0 else None
    if c == 1:
        a = _from_pixels(torch.full_like(coded, lens.cx), coded, lens)[1]
    other = None
    for _ in range(max(1, iterations) if rig.projector.has_distortion else 1):
        # Plane {X_p : X_p[c] = a * X_p[2]} through the projector centre; X_p = t R d + T.
        t = (a * T[2] - T[c]) / (rd[c] - a * rd[2])
        X_p = rd * t + T[:, None]
        ahead = X_p[2] > 0
        z = torch.where(ahead, X_p[2], torch.ones_like(X_p[2]))
        xn, yn = X_p[0] / z, X_p[1] / z
        if not rig.projector.has_distortion:
            break
        new_other = _to_pixels(*_distort_xy(xn, yn, lens), lens)[1 - c]
        if other is not None:
            moved = (new_other - other).detach().abs().nan_to_num_(0.0, 0.0, 0.0)
            if moved.numel() == 0 or float(moved.max()) < tol:
                break
        other = new_other
        u, v = (coded, other) if c == 0 else (other, coded)
        xd, yd = _from_pixels(u, v, lens)
        init = (torch.nan_to_num(xn), torch.nan_to_num(yn))
        a = _undistort_xy(xd, yd, lens, 10, init, tol=1e-12)[c]
    good = torch.isfinite(t) & (t > 0) & ahead
    points = (d * t).T.masked_fill(~good[:, None], float("nan"))  # (M, 3)
    out = torch.full((coded_all.shape[0], h * w, 3), float("nan"), dtype=_F64, device=device)
    out = out.index_put((b_idx, p_idx), points)
    return out.reshape(*proj_x.shape, 3).to(_out_dtype(proj_x))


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
