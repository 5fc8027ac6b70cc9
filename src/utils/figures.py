"""Figures for the run's artifacts (matplotlib, Agg backend, atomic writes).

Every function takes plain tensors/arrays and a destination path and
returns the path; nothing is overwritten.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from src.utils.atomic import atomic_write  # noqa: E402


def _np(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().float().cpu().numpy()
    return np.asarray(x, dtype=np.float32)


def _save(fig, path: str | Path) -> Path:
    def write(tmp: Path) -> None:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format=Path(path).suffix.lstrip(".") or "png")

    try:
        return atomic_write(path, write)
    finally:
        plt.close(fig)


def mgaf_figure(examples: Sequence[Mapping[str, torch.Tensor]], path: str | Path) -> Path:
    """Rows of (target I_t, reference I_r, mask M with R_t, fused I_f).

    Each example holds ``target``, ``reference``, ``fused`` ``(H, W)`` frames
    and ``mask``, ``region`` ``(H, W)`` bool.
    """
    cols = ("target I_t", "reference I_r", "mask M / NPR R_t", "fused I_f")
    fig, axes = plt.subplots(len(examples), 4, figsize=(10, 2.6 * len(examples)), squeeze=False)
    for row, ex in zip(axes, examples):
        row[0].imshow(_np(ex["target"]), cmap="gray", vmin=0, vmax=1)
        row[1].imshow(_np(ex["reference"]), cmap="gray", vmin=0, vmax=1)
        overlay = np.zeros(tuple(ex["mask"].shape) + (3,), dtype=np.float32)
        overlay[..., 2] = _np(ex["mask"]) * 0.6
        overlay[..., 0] = _np(ex["region"])
        row[2].imshow(overlay)
        row[3].imshow(_np(ex["fused"]), cmap="gray", vmin=0, vmax=1)
    for ax, title in zip(axes[0], cols):
        ax.set_title(title, fontsize=9)
    for ax in axes.flat:
        ax.axis("off")
    return _save(fig, path)


def restoration_figure(rows: Sequence[Mapping[str, torch.Tensor]], path: str | Path) -> Path:
    """Rows of (shiny input, restored, diffuse target, |restored - target|), first frame of each."""
    fig, axes = plt.subplots(len(rows), 4, figsize=(10, 2.6 * len(rows)), squeeze=False)
    for row, ex in zip(axes, rows):
        row[0].imshow(_np(ex["input"]), cmap="gray", vmin=0, vmax=1)
        row[1].imshow(_np(ex["restored"]), cmap="gray", vmin=0, vmax=1)
        row[2].imshow(_np(ex["target"]), cmap="gray", vmin=0, vmax=1)
        im = row[3].imshow(np.abs(_np(ex["restored"]) - _np(ex["target"])), cmap="magma", vmin=0, vmax=0.3)
        fig.colorbar(im, ax=row[3], fraction=0.046)
    for ax, title in zip(axes[0], ("shiny input", "restored", "diffuse target", "|restored - target|")):
        ax.set_title(title, fontsize=9)
    for ax in axes.flat:
        ax.axis("off")
    return _save(fig, path)


def phase_error_figure(errors: Mapping[str, torch.Tensor], path: str | Path, vmax: float = 1.0) -> Path:
    """One panel per method: ``|phase - reference|`` in rad (NaN = no point, shown white)."""
    fig, axes = plt.subplots(1, len(errors), figsize=(3 * len(errors), 3), squeeze=False)
    for ax, (name, err) in zip(axes[0], errors.items()):
        im = ax.imshow(_np(err), cmap="inferno", vmin=0, vmax=vmax)
        ax.set_title(name, fontsize=9)
        ax.axis("off")
    fig.colorbar(im, ax=axes[0].tolist(), fraction=0.02, label="|phase error| (rad)")
    return _save(fig, path)


def aae_heatmap(aae: Mapping[str, Sequence[float]], path: str | Path, xlabel: str = "test scene") -> Path:
    """Methods x test scenes AAE heatmap (paper figure 10); darker = larger error."""
    names = list(aae)
    matrix = np.array([list(aae[n]) for n in names], dtype=np.float32)
    fig, ax = plt.subplots(figsize=(max(6, 0.25 * matrix.shape[1] + 2), 0.5 * len(names) + 1.5))
    finite = matrix[np.isfinite(matrix)]
    vmax = float(np.percentile(finite, 98)) if finite.size else 1.0
    im = ax.imshow(matrix, aspect="auto", cmap="Blues", vmin=0, vmax=max(vmax, 1e-6))
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel(xlabel)
    fig.colorbar(im, ax=ax, label="AAE (rad)")
    return _save(fig, path)


def point_cloud_figure(points: torch.Tensor, path: str | Path, max_points: int = 20000) -> Path:
    """Scatter of an ``(M, 3)`` point cloud (mm), coloured by depth."""
    pts = _np(points)
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    fig = plt.figure(figsize=(5, 4))
    ax = fig.add_subplot(projection="3d")
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=pts[:, 2], s=0.5, cmap="viridis")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.invert_zaxis()
    return _save(fig, path)


def bar_plot(values: Mapping[str, Mapping[str, float]], path: str | Path, ylabel: str,
             order: Sequence[str] | None = None, errors: Mapping[str, Mapping[str, float]] | None = None,
             better: str | None = None) -> Path:
    """Grouped bars: ``values[group][method]`` (e.g. family -> method -> coverage), methods in ``order``
    (the table's row order; default: first seen), ``errors[group][method]`` as error bars (e.g. the std
    over seeds), the legend outside the axes so it hides no bar, and ``better`` ("lower" / "higher")
    said on the value axis."""
    groups = list(values)
    seen = list(dict.fromkeys(m for g in values.values() for m in g))
    methods = [m for m in order if m in seen] + [m for m in seen if m not in order] if order else seen
    width = 0.8 / max(1, len(methods))
    colours = plt.get_cmap("tab10" if len(methods) <= 10 else "tab20")  # no two methods share a colour
    fig, ax = plt.subplots(figsize=(max(5, 1.4 * len(groups) + 2) + 2.5, 3.5))
    for k, method in enumerate(methods):
        ys = [values[g].get(method, math.nan) for g in groups]
        err = [(errors or {}).get(g, {}).get(method, math.nan) for g in groups] if errors else None
        ax.bar(np.arange(len(groups)) + k * width, ys, width, label=method, color=colours(k % colours.N),
               yerr=None if err is None or all(math.isnan(e) for e in err) else np.nan_to_num(err), capsize=2)
    ax.set_xticks(np.arange(len(groups)) + 0.4 - width / 2, groups)
    ax.set_ylabel(f"{ylabel}, {better} is better" if better else ylabel)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    return _save(fig, path)


def curve_plot(curves: Mapping[str, Sequence[tuple[float, float, float]]], path: str | Path, xlabel: str, ylabel: str,
               better: str | None = None, log: bool = False) -> Path:
    """Line per ``curves[label]`` of ``(x, mean, std)`` points, a band of ± std where it is finite, the
    legend outside the axes, ``better`` ("lower" / "higher") said on the value axis, ``log``: a log value axis."""
    fig, ax = plt.subplots(figsize=(8.5, 4))
    for label, points in curves.items():
        x, mean, std = (np.array(v, dtype=float) for v in zip(*points)) if points else ([], [], [])
        line, = ax.plot(x, mean, marker="o", markersize=3, label=label)
        if len(x) and np.isfinite(std).any():
            ax.fill_between(x, mean - np.nan_to_num(std), mean + np.nan_to_num(std), color=line.get_color(), alpha=0.15)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{ylabel}, {better} is better" if better else ylabel)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    return _save(fig, path)
