"""The simulated bench: camera and projector intrinsics, extrinsics, and the training-size crop.

The camera is the paper's 1624x1240 class with a 12 mm lens (4.5 um pixels:
fx = 12 / 0.0045 = 2667 px). A training image of size ``(H, W)`` is the
largest centred crop of the sensor with aspect ``W/H`` resized to ``W x H``:
for 256x256 the 1240x1240 centre crop scaled by 256/1240 (fx = 551 px, the
field is ~195 mm wide at 420 mm). Distortion coefficients are normalised, so
they are unchanged by the crop and resize. The projector (1280x720, fx 1400
px) sits ``baseline`` mm along camera +x, its axis turned to cross the
camera's at the working distance (20.9 deg for 160 mm at 420 mm).

Extrinsics follow docs/scan_format.md: ``X_p = R @ X_c + T``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from src.structured_light.geometry import PinholeModel, Rig

from .config import RigConfig

__all__ = ["build_rig", "camera_intrinsics", "projector_centre"]


def camera_intrinsics(config: RigConfig, size: tuple[int, int]) -> Tensor:
    """Camera matrix (3, 3) for an ``(H, W)`` output: centred crop to the aspect, then resize."""
    H, W = size
    sensor_w, sensor_h = config.sensor_size
    f = config.focal_mm / config.pixel_pitch_mm
    # Largest centred crop with the output aspect, then a uniform resize.
    crop_w = sensor_w if sensor_w / sensor_h < W / H else sensor_h * W / H
    scale = W / crop_w
    # Principal point at the sensor centre; pixel centres on integers (OpenCV),
    # so the centre sits at (W - 1) / 2 before and after the crop and resize.
    return torch.tensor(
        [[f * scale, 0.0, (W - 1) / 2], [0.0, f * scale, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64
    )


def build_rig(config: RigConfig, size: tuple[int, int]) -> Rig:
    """The bench for camera images of ``size = (H, W)`` as a ``geometry.Rig`` (float64)."""
    H, W = size
    if H < 8 or W < 8:
        raise ValueError(f"size: camera images must be at least 8x8 pixels, got (H, W) = {tuple(size)}")
    pw, ph = config.projector_size
    fp = config.projector_focal_px
    K_proj = torch.tensor([[fp, 0.0, (pw - 1) / 2], [0.0, fp, (ph - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    b, z0 = config.baseline_mm, config.working_distance_mm
    # Projector axes in the camera frame: z towards the point (0, 0, z0) on the
    # camera axis, y parallel to the camera's y.
    z_axis = torch.tensor([-b, 0.0, z0], dtype=torch.float64) / math.hypot(b, z0)
    x_axis = torch.tensor([z0, 0.0, b], dtype=torch.float64) / math.hypot(b, z0)
    y_axis = torch.linalg.cross(z_axis, x_axis)
    R = torch.stack([x_axis, y_axis, z_axis])  # rows = projector axes: the camera-to-projector rotation
    T = -(R @ torch.tensor([b, 0.0, 0.0], dtype=torch.float64))
    camera = PinholeModel(camera_intrinsics(config, size), torch.tensor(config.camera_dist), (W, H), "camera")
    projector = PinholeModel(K_proj, torch.tensor(config.projector_dist), (pw, ph), "projector")
    return Rig(camera, projector, R, T)


def projector_centre(rig: Rig) -> Tensor:
    """Projector centre in the camera frame, ``-R^T T`` (3,) float64."""
    return -(rig.R.T @ rig.T)
