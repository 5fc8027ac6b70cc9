"""Calibration targets: planar checkerboard or symmetric circle grid.

Board coordinates `(u, v)` are millimetres in the board plane (`z = 0`), with
the origin at the first feature (inner corner or circle centre) and features
at `(i * spacing, j * spacing)`, `i < cols`, `j < rows`, listed row by row
(`i` fastest), which is the order OpenCV's detectors return for
``pattern_size = (cols, rows)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

KINDS = ("checkerboard", "circles")


@dataclass(frozen=True)
class Board:
    """A calibration target.

    kind: ``checkerboard`` (``cols x rows`` inner corners, squares of
    ``spacing`` mm) or ``circles`` (symmetric grid of ``cols x rows`` dark
    dots, centre distance ``spacing`` mm, diameter ``0.5 * spacing``).
    dark, light: albedo of the dark squares/dots and of the light paper; the
    dark albedo is kept well above 0 so fringes decode on every square.
    """

    kind: str = "checkerboard"
    cols: int = 9
    rows: int = 6
    spacing: float = 20.0
    dark: float = 0.25
    light: float = 0.9

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"board.kind: expected one of {KINDS}, got {self.kind!r}")
        if self.cols < 2 or self.rows < 2 or self.spacing <= 0:
            raise ValueError(f"board: need cols, rows >= 2 and spacing > 0 mm, got "
                             f"cols={self.cols}, rows={self.rows}, spacing={self.spacing}")

    @classmethod
    def from_dict(cls, d: dict, where: str = "board") -> "Board":
        known = {"kind", "cols", "rows", "spacing", "dark", "light"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"{where}: unknown keys {sorted(unknown)}; expected {sorted(known)}")
        for key in ("kind", "cols", "rows", "spacing"):
            if key not in d:
                raise ValueError(f"{where}: missing key {key!r}")
        return cls(kind=str(d["kind"]), cols=int(d["cols"]), rows=int(d["rows"]),
                   spacing=float(d["spacing"]), **{k: float(d[k]) for k in ("dark", "light") if k in d})

    def to_dict(self) -> dict:
        return {"kind": self.kind, "cols": self.cols, "rows": self.rows, "spacing": self.spacing,
                "dark": self.dark, "light": self.light}

    @property
    def pattern_size(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    def object_points(self) -> np.ndarray:
        """Feature positions `(cols * rows, 3)` float32, mm, in detector order."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        pts = np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], 1) * self.spacing
        return pts.astype(np.float32)

    def extent(self) -> tuple[float, float, float, float]:
        """Paper outline `(u0, u1, v0, v1)` in mm, including a light quiet zone
        around the pattern (detectors need it)."""
        s = self.spacing
        pad = 1.75 * s if self.kind == "checkerboard" else 1.25 * s
        return (-pad, (self.cols - 1) * s + pad, -pad, (self.rows - 1) * s + pad)

    def albedo(self, u: torch.Tensor, v: torch.Tensor, blur: float = 0.0) -> torch.Tensor:
        """Albedo at board coordinates `(...)` mm; 0 off the paper (no surface).

        blur: width (mm) of a linear ramp across every dark/light edge, the
        optical blur of the imaging; a point sample of the blurred albedo is
        then a good pixel value (no aliasing). The ramps are symmetric, so
        the checkerboard saddle points and the dot centres stay exactly at
        the feature positions. 0: hard edges.
        """
        s = self.spacing
        u0, u1, v0, v1 = self.extent()
        on_paper = (u >= u0) & (u <= u1) & (v >= v0) & (v <= v1)
        mid, half = (self.light + self.dark) / 2, (self.light - self.dark) / 2
        if self.kind == "checkerboard":
            # squares span one spacing beyond the outer inner corners; sin(pi u / s) changes sign at
            # every edge, so g(u) g(v) > 0 on the squares with floor(u/s) + floor(v/s) even (dark)
            in_grid = (u >= -s) & (u < self.cols * s) & (v >= -s) & (v < self.rows * s)
            value = mid - half * _edge(torch.sin(math.pi * u / s), blur * math.pi / (2 * s)) \
                * _edge(torch.sin(math.pi * v / s), blur * math.pi / (2 * s))
            value = torch.where(in_grid, value, torch.full_like(u, self.light))
        else:
            du = u - s * torch.round(u / s).clamp(0, self.cols - 1)
            dv = v - s * torch.round(v / s).clamp(0, self.rows - 1)
            value = mid + half * _edge(torch.sqrt(du * du + dv * dv) - 0.25 * s, blur / 2)
        return torch.where(on_paper, value, torch.zeros_like(u))


def _edge(signed: torch.Tensor, half_width: float) -> torch.Tensor:
    """-1/+1 by the sign of ``signed``, with a linear ramp over ``|signed| < half_width``."""
    if half_width <= 0:
        return torch.sign(signed)
    return (signed / half_width).clamp(-1.0, 1.0)
