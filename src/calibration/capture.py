"""Calibration capture folder: one pair of scan folders per board pose.

Layout (documented in docs/deploy.md)::

    CAPTURE/
      calibration_capture.yaml    # format: 1, board: {...}, poses: [pose_00, ...] (optional)
      pose_00/
        x/scan.yaml + images      # scan folder (docs/scan_format.md), projector.axis: x, with white.png
        y/scan.yaml + images      # the same sequences with projector.axis: y
      pose_01/ ...

Both axis folders of a pose are read with the strict scan reader; they must
share the camera size, the projector size and have a white image (for corner
detection) in the ``x`` folder (``y``'s white is used when ``x`` has none).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from src.structured_light.io import Scan, ScanFormatError, read_scan

from .board import Board

CAPTURE_FILE = "calibration_capture.yaml"
FORMAT_VERSION = 1


class CaptureError(ValueError):
    """A calibration capture folder that does not follow the layout; names the file and the key."""


@dataclass
class PoseCapture:
    """One board pose: the scans with fringes along projector x and y."""

    name: str
    x: Scan
    y: Scan

    @property
    def white(self):
        """`(H, W)` image under full projector light, for corner detection."""
        return self.x.white if self.x.white is not None else self.y.white


@dataclass
class CalibrationCapture:
    board: Board
    poses: list[PoseCapture]
    path: Path

    @property
    def camera_size(self) -> tuple[int, int]:
        h, w = self.poses[0].x.image_size
        return (w, h)

    @property
    def projector_size(self) -> tuple[int, int]:
        p = self.poses[0].x.projector
        return (p.width, p.height)


def _read_pose(root: Path, name: str) -> PoseCapture:
    scans = {}
    for axis in ("x", "y"):
        folder = root / name / axis
        try:
            scan = read_scan(folder)
        except ScanFormatError as err:
            raise CaptureError(f"{root / CAPTURE_FILE}: poses: {name}: {err}") from None
        if scan.projector.axis != axis:
            raise CaptureError(f"{folder / 'scan.yaml'}: projector.axis: expected {axis!r} for the {axis}/ "
                               f"folder of a calibration pose, got {scan.projector.axis!r}")
        scans[axis] = scan
    x, y = scans["x"], scans["y"]
    if x.image_size != y.image_size:
        raise CaptureError(f"{root / name}: x/ images are {x.image_size} but y/ images are {y.image_size} (H, W)")
    if (x.projector.width, x.projector.height) != (y.projector.width, y.projector.height):
        raise CaptureError(f"{root / name}: projector size differs between x/ and y/ scan.yaml")
    if x.white is None and y.white is None:
        raise CaptureError(f"{root / name / 'x' / 'scan.yaml'}: white: required for calibration "
                           "(corner detection under full projector light)")
    return PoseCapture(name, x, y)


def read_capture(directory: str | os.PathLike) -> CalibrationCapture:
    """Read and validate a calibration capture folder -> :class:`CalibrationCapture`."""
    root = Path(directory)
    meta_path = root / CAPTURE_FILE
    if not meta_path.is_file():
        raise CaptureError(f"{meta_path}: not found; a calibration capture folder needs {CAPTURE_FILE} "
                           "(see docs/deploy.md)")
    try:
        meta = yaml.safe_load(meta_path.read_text())
    except yaml.YAMLError as err:
        raise CaptureError(f"{meta_path}: not valid YAML ({err})") from None
    if not isinstance(meta, dict):
        raise CaptureError(f"{meta_path}: expected a mapping")
    unknown = set(meta) - {"format", "board", "poses"}
    if unknown:
        raise CaptureError(f"{meta_path}: unknown key(s) {sorted(unknown)}; allowed: board, format, poses")
    if meta.get("format") != FORMAT_VERSION:
        raise CaptureError(f"{meta_path}: format: expected {FORMAT_VERSION}, got {meta.get('format')!r}")
    if "board" not in meta:
        raise CaptureError(f"{meta_path}: board: required key is missing")
    try:
        board = Board.from_dict(meta["board"], where=f"{meta_path}: board")
    except (TypeError, ValueError) as err:
        raise CaptureError(str(err)) from None
    names = meta.get("poses")
    if names is None:
        names = sorted(p.name for p in root.iterdir() if (p / "x" / "scan.yaml").is_file())
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise CaptureError(f"{meta_path}: poses: expected a list of sub-folder names, got {names!r}")
    if len(names) < 3:
        raise CaptureError(f"{meta_path}: poses: calibration needs >= 3 board poses, found {len(names)}")
    poses = [_read_pose(root, n) for n in names]
    first = poses[0]
    for pose in poses[1:]:
        if pose.x.image_size != first.x.image_size:
            raise CaptureError(f"{root / pose.name}: image size {pose.x.image_size} differs from "
                               f"{first.name}'s {first.x.image_size}")
        if (pose.x.projector.width, pose.x.projector.height) != (first.x.projector.width, first.x.projector.height):
            raise CaptureError(f"{root / pose.name}: projector size differs from {first.name}'s")
    return CalibrationCapture(board, poses, root)
