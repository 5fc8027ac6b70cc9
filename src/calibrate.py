"""``python -m src.calibrate capture=DIR out=DIR``: camera-projector calibration.

Reads a calibration capture folder (docs/deploy.md), detects the board in
every pose's white image, decodes the projector coordinates along projector x
and y, maps the board features into the projector through local homographies,
calibrates camera and projector (Zhang) and the pair (``cv2.stereoCalibrate``),
and writes ``calibration.yaml`` (readable by ``read_calibration``; the
reprojection errors are in its header comment) and ``calibration_report.json``.
When the capture holds ``truth/calibration.yaml`` (simulated captures) the
report compares the result with it.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from src.calibration import CaptureError, calibrate_capture, read_capture
from src.calibration.stereo import CalibrationResult
from src.structured_light.io import read_calibration, write_calibration
from src.utils.cli import fail, run_hydra_cli
from src.utils.numbers import is_number
from src.utils.output_dirs import OutputPathError, check_output_dir, marker_fields, output_directory

log = logging.getLogger(__name__)

TOOL = "calibrate"
MARKER = "calibration_report.json"  # holds marker_fields(TOOL): overwrite=true recognises a previous output


def compare_with_truth(result: CalibrationResult, truth_path: Path) -> dict:
    """Relative errors of the calibrated rig against a known rig."""
    truth = read_calibration(truth_path)
    est = result.rig
    base_t, base_e = float(np.linalg.norm(truth.T.numpy())), float(np.linalg.norm(est.T.numpy()))
    dR = est.R.numpy() @ truth.R.numpy().T
    out = {
        "truth": str(truth_path),
        "baseline_rel_error": abs(base_e - base_t) / base_t,
        "rotation_error_deg": float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))),
    }
    for name in ("camera", "projector"):
        Kt, Ke = getattr(truth, name).K.numpy(), getattr(est, name).K.numpy()
        out[f"{name}_focal_rel_error"] = float(max(abs(Ke[0, 0] / Kt[0, 0] - 1), abs(Ke[1, 1] / Kt[1, 1] - 1)))
        out[f"{name}_principal_point_error_px"] = float(np.hypot(Ke[0, 2] - Kt[0, 2], Ke[1, 2] - Kt[1, 2]))
    return out


def _header(report: dict) -> str:
    rms = report["reprojection_rms_px"]
    return ("# camera-projector calibration (python -m src.calibrate); X_p = R @ X_c + T, mm\n"
            f"# reprojection RMS px: camera {rms['camera']:.4f}, projector {rms['projector']:.4f}, "
            f"stereo {rms['stereo']:.4f}; {report['points']} points in {len(report['per_pose_rms_px'])} poses\n"
            f"# baseline {report['baseline_mm']:.3f} mm; details: calibration_report.json\n")


def check_options(cfg: DictConfig | dict) -> None:
    """Types and ranges of the numeric and switch options; ``ValueError`` names the key."""
    for key, low, default in (("window", 1, 10), ("min_modulation", 0, 5.0)):
        value = cfg.get(key, default)
        if not is_number(value) or value < low or value != value:
            raise ValueError(f"{key}={value!r}: expected a number >= {low}")
    for key in ("fix_k3", "zero_tangent", "refine_intrinsics", "overwrite"):
        if key in cfg and not isinstance(cfg.get(key), bool):
            raise ValueError(f"{key}={cfg.get(key)!r}: expected true or false")
    if cfg.get("sequence") is not None and not isinstance(cfg.get("sequence"), str):
        raise ValueError(f"sequence={cfg.get('sequence')!r}: expected a sequence name or null")


def calibrate(cfg: DictConfig | dict) -> dict:
    """Run the calibration described by ``cfg`` (conf/calibrate.yaml keys); returns the report."""
    for key in ("capture", "out"):
        if cfg.get(key) in (None, "???"):
            raise ValueError(f"{key}=PATH is required")
        if not isinstance(cfg.get(key), str):
            raise ValueError(f"{key}={cfg.get(key)!r}: expected a folder path")
    check_options(cfg)
    overwrite = bool(cfg.get("overwrite", False))
    check_output_dir(cfg["out"], TOOL, MARKER, [cfg["capture"]], overwrite)
    capture = read_capture(cfg["capture"])
    result = calibrate_capture(capture, sequence=cfg.get("sequence"), window=int(cfg.get("window", 10)),
                               min_modulation=float(cfg.get("min_modulation", 5.0)),
                               fix_k3=bool(cfg.get("fix_k3", True)), zero_tangent=bool(cfg.get("zero_tangent", False)),
                               refine_intrinsics=bool(cfg.get("refine_intrinsics", True)))
    report = {**marker_fields(TOOL), "capture": str(capture.path), "board": capture.board.to_dict(), **result.report()}
    truth = capture.path / "truth" / "calibration.yaml"
    if truth.is_file():
        report["against_truth"] = compare_with_truth(result, truth)
    with output_directory(cfg["out"], TOOL, MARKER, [cfg["capture"]], overwrite) as tmp:
        write_calibration(tmp / "calibration.yaml", result.rig)
        text = (tmp / "calibration.yaml").read_text()
        (tmp / "calibration.yaml").write_text(_header(report) + text)
        read_calibration(tmp / "calibration.yaml")  # never publish a file the reader refuses
        (tmp / MARKER).write_text(json.dumps(report, indent=2) + "\n")
    rms = report["reprojection_rms_px"]
    log.info("calibration: RMS camera %.4f px, projector %.4f px, stereo %.4f px, baseline %.2f mm -> %s",
             rms["camera"], rms["projector"], rms["stereo"], report["baseline_mm"], cfg["out"])
    return report


@hydra.main(version_base="1.3", config_path="../conf", config_name="calibrate")
def main(cfg: DictConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        report = calibrate(cfg)
    except (CaptureError, OutputPathError, ValueError, FileExistsError) as err:
        fail(TOOL, err)
    print(json.dumps({k: report[k] for k in ("reprojection_rms_px", "baseline_mm")
                      if k in report} | ({"against_truth": report["against_truth"]} if "against_truth" in report else {}),
                     indent=2))


if __name__ == "__main__":
    run_hydra_cli(TOOL, "calibrate", main)
