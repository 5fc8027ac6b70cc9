"""Camera-projector calibration: board targets, simulated calibration captures,
feature detection from decoded phase, and OpenCV stereo calibration."""
from .board import Board
from .capture import CalibrationCapture, CaptureError, PoseCapture, read_capture
from .pipeline import calibrate_capture
from .stereo import CalibrationResult, calibrate_rig

__all__ = ["Board", "CalibrationCapture", "CalibrationResult", "CaptureError", "PoseCapture",
           "calibrate_capture", "calibrate_rig", "read_capture"]
