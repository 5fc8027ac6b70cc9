"""Calibrate a rig from a calibration capture folder (see capture.py)."""
from __future__ import annotations

import logging

from .capture import CalibrationCapture
from .corners import detect_features, projector_coordinate_map, projector_features
from .stereo import CalibrationResult, calibrate_rig

log = logging.getLogger(__name__)


def calibrate_capture(capture: CalibrationCapture, sequence: str | None = None, window: int = 10,
                      min_modulation: float = 5.0, fix_k3: bool = True, zero_tangent: bool = False,
                      refine_intrinsics: bool = True) -> CalibrationResult:
    """Detect, decode and calibrate every pose of ``capture``.

    Poses whose board is not found in the white image are skipped (logged);
    fewer than 3 usable poses is an error naming the poses.
    """
    names, obj, cam, prj, ok = [], [], [], [], []
    skipped = []
    for pose in capture.poses:
        features = detect_features(pose.white, capture.board)
        if features is None:
            skipped.append(pose.name)
            log.warning("%s: board not found in the white image, pose skipped", capture.path / pose.name)
            continue
        proj_x = projector_coordinate_map(pose.x, sequence, min_modulation)
        proj_y = projector_coordinate_map(pose.y, sequence, min_modulation)
        pts, good = projector_features(features, proj_x, proj_y, window=window)
        names.append(pose.name)
        obj.append(capture.board.object_points())
        cam.append(features)
        prj.append(pts)
        ok.append(good)
    if len(names) < 3:
        raise ValueError(f"{capture.path}: board ({capture.board.kind} {capture.board.cols}x{capture.board.rows}) "
                         f"found in only {len(names)} pose(s) {names}; not found in {skipped}; need >= 3")
    return calibrate_rig(names, obj, cam, prj, ok, capture.camera_size, capture.projector_size,
                         fix_k3=fix_k3, zero_tangent=zero_tangent, refine_intrinsics=refine_intrinsics)
