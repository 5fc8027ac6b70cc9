"""calibration.yaml reader and writer (OpenCV conventions, millimetres).

Layout (docs/scan_format.md)::

    camera:    {K: [[fx,0,cx],[0,fy,cy],[0,0,1]], dist: [k1,k2,p1,p2,k3], size: [w,h]}
    projector: {K: ..., dist: ..., size: [w,h]}
    R: [[...],[...],[...]]   # camera frame -> projector frame: X_p = R @ X_c + T
    T: [tx, ty, tz]

The reader refuses non-finite values, a singular intrinsic matrix (fx or fy
not > 0, last row not [0, 0, 1]), an R that is not a rotation, and a zero
baseline T (triangulation would be singular).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from src.utils.numbers import is_int

__all__ = ["CalibrationError", "read_calibration", "write_calibration"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_ROTATION_TOL = 1e-6


class CalibrationError(ValueError):
    """An invalid calibration file; the message names the file and the key."""


def _matrix(path: Path, key: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"{path}: {key}: expected numbers of shape {list(shape)}, got {value!r}") from None
    if array.shape != shape:
        raise CalibrationError(f"{path}: {key}: expected shape {list(shape)}, got {list(array.shape)}")
    if not np.isfinite(array).all():
        raise CalibrationError(f"{path}: {key}: contains NaN or inf")
    return array


def _pinhole(path: Path, key: str, value: Any):
    from .geometry import PinholeModel  # geometry imports nothing from here; keep io importable on its own

    if not isinstance(value, dict) or set(value) != {"K", "dist", "size"}:
        found = sorted(map(str, value)) if isinstance(value, dict) else type(value).__name__
        raise CalibrationError(f"{path}: {key}: expected a mapping with keys K, dist, size; got {found}")
    K = _matrix(path, f"{key}.K", value["K"], (3, 3))
    if not (K[0, 0] > 0 and K[1, 1] > 0) or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise CalibrationError(
            f"{path}: {key}.K: singular or not an intrinsic matrix (need fx, fy > 0, K[1][0] = 0, "
            f"last row [0, 0, 1]); got {K.tolist()}"
        )
    dist = _matrix(path, f"{key}.dist", value["dist"], (5,))
    size = value["size"]
    if (not isinstance(size, list) or len(size) != 2
            or not all(is_int(v) and v > 0 for v in size)):
        raise CalibrationError(f"{path}: {key}.size: expected [width, height] positive integers, got {size!r}")
    try:
        return PinholeModel(torch.from_numpy(K), torch.from_numpy(dist), (size[0], size[1]), key)
    except ValueError as err:  # the model's own checks, in its words
        raise CalibrationError(f"{path}: {err}") from None


def read_calibration(path: str | os.PathLike):
    """Read ``calibration.yaml`` -> ``geometry.Rig`` (float64 tensors)."""
    from .geometry import Rig

    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    try:
        data = yaml.safe_load(path.read_bytes().decode("utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise CalibrationError(f"{path}: not valid YAML ({' '.join(str(err).split())})") from None
    except RecursionError:
        raise CalibrationError(f"{path}: not valid YAML (nested too deeply)") from None
    except OSError as err:
        raise CalibrationError(f"{path}: cannot read ({err.strerror})") from None
    if not isinstance(data, dict) or set(data) != {"camera", "projector", "R", "T"}:
        found = sorted(map(str, data)) if isinstance(data, dict) else type(data).__name__
        raise CalibrationError(f"{path}: expected keys camera, projector, R, T; got {found}")
    camera = _pinhole(path, "camera", data["camera"])
    projector = _pinhole(path, "projector", data["projector"])
    R = _matrix(path, "R", data["R"], (3, 3))
    if (not np.allclose(R @ R.T, np.eye(3), atol=_ROTATION_TOL)
            or not math.isclose(np.linalg.det(R), 1.0, abs_tol=_ROTATION_TOL)):
        raise CalibrationError(f"{path}: R: not a rotation matrix (R R^T != I or det != 1, "
                               f"det = {np.linalg.det(R):.6g})")
    T = _matrix(path, "T", data["T"], (3,))
    if np.linalg.norm(T) == 0:
        raise CalibrationError(f"{path}: T: zero baseline, triangulation is singular")
    try:
        return Rig(camera, projector, torch.from_numpy(R), torch.from_numpy(T))
    except ValueError as err:
        raise CalibrationError(f"{path}: {err}") from None


def _model_dict(model) -> dict:
    return {
        "K": (np.asarray(torch.as_tensor(model.K, dtype=torch.float64)) + 0.0).tolist(),
        "dist": np.asarray(torch.as_tensor(model.dist, dtype=torch.float64)).reshape(-1).tolist(),
        "size": [int(v) for v in model.size],
    }


def write_calibration(path: str | os.PathLike, rig) -> None:
    """Write ``rig`` as ``calibration.yaml`` (temporary file renamed into place)."""
    path = Path(path)
    data = {
        "camera": _model_dict(rig.camera),
        "projector": _model_dict(rig.projector),
        "R": (np.asarray(torch.as_tensor(rig.R, dtype=torch.float64)) + 0.0).tolist(),  # + 0.0: no "-0.0" written
        "T": np.asarray(torch.as_tensor(rig.T, dtype=torch.float64)).reshape(-1).tolist(),
    }
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; match a plain open()
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
