"""Point cloud writer: binary little-endian PLY, readable by Open3D, CloudCompare and MeshLab.

Header: one standard ``element vertex M`` with ``property float x``, ``y``,
``z`` (mm, camera frame) and, when given, ``property float intensity`` and
``property float confidence`` scalar fields.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement

__all__ = ["write_ply"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _column(name: str, value, count: int) -> np.ndarray:
    array = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    array = array.astype(np.float32).reshape(-1)
    if array.shape[0] != count:
        raise ValueError(f"write_ply: {name} has {array.shape[0]} values, expected one per point ({count})")
    if not np.isfinite(array).all():
        raise ValueError(f"write_ply: {name} contains NaN or inf")
    return array


def write_ply(path: str | os.PathLike, points, intensity=None, confidence=None) -> None:
    """Write ``points (M, 3)`` with optional per-point ``intensity (M,)`` and ``confidence (M,)``.

    Non-finite points are refused (filter with the validity mask first). The file
    is written to a temporary name and renamed into place.
    """
    path = Path(path)
    xyz = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"write_ply: points must be (M, 3), got shape {tuple(xyz.shape)}")
    xyz = xyz.astype(np.float32)
    if not np.isfinite(xyz).all():
        raise ValueError("write_ply: points contain NaN or inf; keep only valid points")
    columns = [("x", xyz[:, 0]), ("y", xyz[:, 1]), ("z", xyz[:, 2])]
    for name, value in (("intensity", intensity), ("confidence", confidence)):
        if value is not None:
            columns.append((name, _column(name, value, len(xyz))))
    vertex = np.empty(len(xyz), dtype=[(name, "<f4") for name, _ in columns])
    for name, value in columns:
        vertex[name] = value
    ply = PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; match a plain open()
        ply.write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
