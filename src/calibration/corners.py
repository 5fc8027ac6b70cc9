"""Board features in the camera image and their projector coordinates.

Camera features come from OpenCV's detectors on the white image. Projector
features come from the decoded projector coordinates (phase along projector x
and along projector y): around each camera feature a homography camera ->
projector is fitted to the decoded pixels of a small window (the board is a
plane, so the map is a homography up to lens distortion, which is negligible
over a few pixels; Moreno & Taubin 2012) and the feature is mapped through it.
RANSAC discards pixels whose Gray-code order was misread.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from src.structured_light import decode, geometry
from src.structured_light.io import Scan

from .board import Board


def to_uint8(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """`(H, W)` float in [0, 1] -> uint8 stretched so the light paper is near 255
    (detectors threshold adaptively, but a dim white image loses corners)."""
    img = np.asarray(image, dtype=np.float64)
    top = np.percentile(img, 99.5)
    scale = 255.0 / top if top > 0 else 255.0
    return np.clip(img * scale, 0, 255).round().astype(np.uint8)


def detect_features(white: torch.Tensor | np.ndarray, board: Board, subpix_window: int = 5) -> np.ndarray | None:
    """Board features `(cols * rows, 2)` float64 camera pixels (OpenCV pixel
    centres), in :meth:`Board.object_points` order; None if not found."""
    img = to_uint8(white)
    if board.kind == "checkerboard":
        # classic detector + cornerSubPix: ~0.03 px on rendered boards, where
        # findChessboardCornersSB(ACCURACY) measured 0.06-0.2 px
        found, corners = cv2.findChessboardCorners(
            img, board.pattern_size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if found:
            criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-5)
            corners = cv2.cornerSubPix(img, corners, (subpix_window, subpix_window), (-1, -1), criteria)
    else:
        found, corners = cv2.findCirclesGrid(img, board.pattern_size, flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    if not found:
        return None
    return corners.reshape(-1, 2).astype(np.float64)


def pick_sequence(scan: Scan, name: str | None) -> str:
    """The phase-shift sequence to decode: ``name`` or the one with most steps."""
    if name is None:
        return max(scan.phase_shift, key=lambda n: scan.phase_shift[n].shape[0])
    if name not in scan.phase_shift:
        raise ValueError(f"{scan.path}: phase_shift.{name}: sequence not in this scan "
                         f"(has {sorted(scan.phase_shift)})")
    return name


def projector_coordinate_map(scan: Scan, sequence: str | None = None, min_modulation: float = 5.0) -> torch.Tensor:
    """Decode ``scan`` -> `(H, W)` float64 projector coordinate along its axis, NaN where invalid.

    ``min_modulation`` is in grey levels of the file's full scale (8-bit: 0..255);
    calibration wants only well-lit pixels, hence a higher default than a scan's 1.5.
    """
    name = pick_sequence(scan, sequence)
    spec = scan.sequences[name]

    def batch(t):
        return None if t is None else t[None].double()

    result = decode.decode_sequence(
        batch(scan.phase_shift[name]), batch(scan.gray), period=spec.period, offset=spec.offset,
        inverse=batch(scan.gray_inverse), complementary=batch(scan.complementary),
        white=batch(scan.white), black=batch(scan.black),
        options=decode.DecodeOptions(min_modulation=min_modulation, full_scale=scan.full_scale))
    return geometry.projector_coordinate(result.phase[0], spec.period)


def projector_features(camera_pts: np.ndarray, proj_x: torch.Tensor, proj_y: torch.Tensor,
                       window: int = 10, min_valid: float = 0.5,
                       ransac_px: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Map camera features `(M, 2)` into the projector through local homographies.

    proj_x, proj_y: `(H, W)` decoded projector coordinates (NaN where invalid).
    Returns (`(M, 2)` projector pixels, `(M,)` bool ok). A feature is not ok
    when fewer than ``min_valid`` of its ``(2 window + 1)^2`` pixels decoded or
    the homography fit failed.
    """
    px, py = np.asarray(proj_x, dtype=np.float64), np.asarray(proj_y, dtype=np.float64)
    h, w = px.shape
    out = np.full((len(camera_pts), 2), np.nan)
    ok = np.zeros(len(camera_pts), bool)
    for m, (u, v) in enumerate(camera_pts):
        c0, r0 = int(round(u)), int(round(v))
        rs = slice(max(r0 - window, 0), min(r0 + window + 1, h))
        cs = slice(max(c0 - window, 0), min(c0 + window + 1, w))
        qx, qy = px[rs, cs], py[rs, cs]
        good = np.isfinite(qx) & np.isfinite(qy)
        if good.sum() < min_valid * (2 * window + 1) ** 2:
            continue
        rr, cc = np.nonzero(good)
        src = np.stack([cc + cs.start, rr + rs.start], 1).astype(np.float64)
        dst = np.stack([qx[good], qy[good]], 1)
        H, inliers = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px)
        if H is None or inliers.sum() < 0.5 * len(src):
            continue
        p = H @ np.array([u, v, 1.0])
        out[m] = p[:2] / p[2]
        ok[m] = True
    return out, ok
