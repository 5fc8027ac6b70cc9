"""Camera-projector calibration with OpenCV: Zhang's method for each device,
then ``cv2.stereoCalibrate`` with the projector as the second camera.

OpenCV's stereo convention is ``X_2 = R X_1 + T``: with the camera first and
the projector second this is docs/scan_format.md's ``X_p = R X_c + T``; units are the
board's (mm).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import torch

from src.structured_light import geometry


@dataclass
class CalibrationResult:
    rig: geometry.Rig
    camera_rms: float      # px, Zhang on the camera alone (all detected features)
    projector_rms: float   # px, Zhang on the projector alone
    stereo_rms: float      # px, joint camera + projector after stereoCalibrate
    per_pose: dict = field(default_factory=dict)  # name -> {camera, projector}: RMS px after stereo
    n_points: int = 0

    def report(self) -> dict:
        R = self.rig.R.numpy()
        angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
        return {
            "reprojection_rms_px": {"camera": self.camera_rms, "projector": self.projector_rms,
                                    "stereo": self.stereo_rms},
            "per_pose_rms_px": self.per_pose,
            "points": self.n_points,
            "baseline_mm": float(np.linalg.norm(self.rig.T.numpy())),
            "rotation_deg": angle,
        }


def _flags(fix_k3: bool, zero_tangent: bool) -> int:
    flags = 0
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    if zero_tangent:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return flags


def _model(K: np.ndarray, dist: np.ndarray, size) -> geometry.PinholeModel:
    return geometry.PinholeModel(torch.from_numpy(np.asarray(K, np.float64)),
                                 torch.from_numpy(np.asarray(dist, np.float64).reshape(-1)[:5].copy()),
                                 (int(size[0]), int(size[1])))


def _rms(obj, img, rvec, tvec, K, dist) -> float:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, 1))))


def calibrate_rig(names: list[str], object_pts: list[np.ndarray], camera_pts: list[np.ndarray],
                  projector_pts: list[np.ndarray], projector_ok: list[np.ndarray],
                  camera_size: tuple[int, int], projector_size: tuple[int, int],
                  fix_k3: bool = True, zero_tangent: bool = False,
                  refine_intrinsics: bool = True) -> CalibrationResult:
    """Calibrate from per-pose features.

    object_pts[k] `(M, 3)` mm, camera_pts[k] `(M, 2)`, projector_pts[k] `(M, 2)`
    with projector_ok[k] `(M,)` saying which projector features are usable;
    sizes are (w, h). ``refine_intrinsics`` lets stereoCalibrate refine both
    intrinsics jointly with R, T (else they stay fixed from Zhang).
    """
    if len(object_pts) < 3:
        raise ValueError(f"calibrate_rig: need >= 3 board poses with detected features, got {len(object_pts)}")
    flags = _flags(fix_k3, zero_tangent)
    obj_all = [o.astype(np.float32) for o in object_pts]
    cam_all = [c.astype(np.float32).reshape(-1, 1, 2) for c in camera_pts]
    camera_rms, Kc, dc, _, _ = cv2.calibrateCamera(obj_all, cam_all, tuple(camera_size), None, None, flags=flags)

    obj = [o[ok].astype(np.float32) for o, ok in zip(object_pts, projector_ok)]
    cam = [c[ok].astype(np.float32).reshape(-1, 1, 2) for c, ok in zip(camera_pts, projector_ok)]
    prj = [p[ok].astype(np.float32).reshape(-1, 1, 2) for p, ok in zip(projector_pts, projector_ok)]
    keep = [i for i, o in enumerate(obj) if len(o) >= 6]
    if len(keep) < 3:
        raise ValueError("calibrate_rig: fewer than 3 poses have >= 6 features decoded in the projector")
    obj, cam, prj = [obj[i] for i in keep], [cam[i] for i in keep], [prj[i] for i in keep]
    projector_rms, Kp, dp, _, _ = cv2.calibrateCamera(obj, prj, tuple(projector_size), None, None, flags=flags)

    stereo_flags = flags | (cv2.CALIB_USE_INTRINSIC_GUESS if refine_intrinsics else cv2.CALIB_FIX_INTRINSIC)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    stereo_rms, Kc, dc, Kp, dp, R, T, _, _ = cv2.stereoCalibrate(
        obj, cam, prj, Kc, dc, Kp, dp, tuple(camera_size), flags=stereo_flags, criteria=criteria)

    # per-pose errors with the final intrinsics: the board pose from the camera,
    # carried into the projector frame by R, T (what triangulation relies on)
    per_pose = {}
    for i, o, c, p in zip(keep, obj, cam, prj):
        _, rvec, tvec = cv2.solvePnP(o, c, Kc, dc, flags=cv2.SOLVEPNP_ITERATIVE)
        Rb, _ = cv2.Rodrigues(rvec)
        rvec_p, _ = cv2.Rodrigues(R @ Rb)
        tvec_p = R @ tvec + T.reshape(3, 1)
        per_pose[names[i]] = {"camera": _rms(o, c, rvec, tvec, Kc, dc),
                              "projector": _rms(o, p, rvec_p, tvec_p, Kp, dp)}
    rig = geometry.Rig(_model(Kc, dc, camera_size), _model(Kp, dp, projector_size),
                       torch.from_numpy(np.asarray(R, np.float64)),
                       torch.from_numpy(np.asarray(T, np.float64).reshape(3)))
    return CalibrationResult(rig, float(camera_rms), float(projector_rms), float(stereo_rms), per_pose,
                             int(sum(len(o) for o in obj)))
