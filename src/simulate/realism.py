"""Realism check: how classic decoding fares on the twin, against the paper's table 1.

Accurate coverage (docs/scan_format.md, "Coverage and accuracy"): the share of reference pixels
(``truth/phase`` finite and ``truth/mask`` set) that plain N-step decoding
over all frames, with the Gray code, its inverse and the complementary bit,
and the paper's modulation threshold (1.5 grey levels), reconstructs within
0.1 rad of the true absolute phase. Per-scene coverages are averaged, as the
paper averages its scenes.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import torch
from torch import Tensor

from src.structured_light.decode import DecodeOptions, decode_sequence

__all__ = ["PAPER_COVERAGE", "TARGET_BANDS", "accurate_coverage", "check", "format_report", "realism_report"]

PAPER_COVERAGE = {"ps3": 70.8, "ps4": 79.9, "ps12": 95.1}  # table 1, mean of the real scenes (%)
TARGET_BANDS = {"ps3": (60.0, 80.0), "ps4": (70.0, 88.0), "ps12": (88.0, 98.0)}  # shiny twin, test split (%)
DIFFUSE_FLOOR = 99.0  # diffuse twin, 12-step (%)
DIFFUSE_MAE = 0.05  # rad
TOLERANCE = 0.1  # rad


def accurate_coverage(sample: Mapping[str, Tensor], twin: str, sequence: str, period: float,
                      min_modulation: float = 1.5) -> tuple[Tensor, Tensor]:
    """Per-scene accurate coverage and phase MAE (over decoded reference pixels), ``(B,)`` each.

    ``sample`` holds batched keys (``(B, N, H, W)`` frames, ``(B, H, W)`` truth).
    """
    result = decode_sequence(
        sample[f"{twin}/{sequence}"], sample[f"{twin}/gray"], period=period,
        inverse=sample[f"{twin}/gray_inverse"], complementary=sample[f"{twin}/complementary"],
        white=sample[f"{twin}/white"], black=sample[f"{twin}/black"], options=DecodeOptions(min_modulation=min_modulation),
    )
    # "Plain N-step over all frames": a clipped frame stays in the fit and only
    # the modulation threshold rejects pixels (DecodeOptions' saturated=drop
    # would also drop every pixel with one saturated frame).
    valid = torch.isfinite(result.modulation) & (result.modulation * 255.0 >= min_modulation)
    phase = torch.where(valid, result.wrapped + 2 * math.pi * result.order.to(result.wrapped.dtype),
                        torch.full_like(result.wrapped, float("nan")))
    truth = sample["truth/phase"]
    reference = torch.isfinite(truth) & sample["truth/mask"].bool()
    error = (phase - truth).abs()
    decoded = reference & torch.isfinite(error)
    accurate = decoded & (error <= TOLERANCE)  # inclusive, as src.models.functional.accurate_points
    n_ref = reference.flatten(1).sum(1).clamp(min=1)
    coverage = accurate.flatten(1).sum(1) / n_ref
    mae = torch.where(decoded, error, torch.zeros_like(error)).flatten(1).sum(1) / decoded.flatten(1).sum(1).clamp(min=1)
    return coverage, mae


def realism_report(batches: Iterable[Mapping[str, Tensor]], period: float, steps: Iterable[int] = (3, 4, 12),
                   min_modulation: float = 1.5) -> dict:
    """Mean accurate coverage (%) and phase MAE (rad) per twin and sequence over all scenes of ``batches``."""
    per: dict[str, list[Tensor]] = {}
    npr_share: list[Tensor] = []
    for batch in batches:
        for twin in ("shiny", "diffuse"):
            for n in steps:
                cov, mae = accurate_coverage(batch, twin, f"ps{n}", period, min_modulation)
                per.setdefault(f"{twin}/ps{n}/coverage", []).append(cov)
                per.setdefault(f"{twin}/ps{n}/mae", []).append(mae)
        mask = batch["truth/mask"].bool()
        npr_share.append(batch["npr"].flatten(1).sum(1) / mask.flatten(1).sum(1).clamp(min=1))
    report = {}
    for key, values in per.items():
        v = torch.cat(values).double()
        scale = 100.0 if key.endswith("coverage") else 1.0
        report[key] = float(v.mean()) * scale
        if key.endswith("coverage"):
            report[key.replace("coverage", "coverage_std")] = float(v.std()) * scale if v.numel() > 1 else 0.0
    report["npr_share"] = float(torch.cat(npr_share).double().mean()) * 100.0
    report["scenes"] = int(sum(v.numel() for v in per[f"shiny/ps{next(iter(steps))}/coverage"]))
    return report


def check(report: dict) -> list[str]:
    """Failed acceptance bands of a report (empty: all inside)."""
    failures = []
    for seq, (lo, hi) in TARGET_BANDS.items():
        key = f"shiny/{seq}/coverage"
        if key in report and not lo <= report[key] <= hi:
            failures.append(f"{key} = {report[key]:.1f} % outside [{lo}, {hi}] %")
    key = "diffuse/ps12/coverage"
    if key in report and report[key] < DIFFUSE_FLOOR:
        failures.append(f"{key} = {report[key]:.2f} % < {DIFFUSE_FLOOR} %")
    key = "diffuse/ps12/mae"
    if key in report and not report[key] <= DIFFUSE_MAE:
        failures.append(f"{key} = {report[key]:.4f} rad > {DIFFUSE_MAE} rad")
    return failures


def format_report(report: dict) -> str:
    """Human-readable table of a realism report, with the paper's figures."""
    lines = [f"Realism on {report['scenes']} scenes (accurate coverage within {TOLERANCE} rad, B >= 1.5):",
             f"  {'sequence':<8} {'shiny %':>9} {'(std)':>7} {'paper %':>8} {'band %':>11} {'diffuse %':>10} "
             f"{'diffuse MAE':>12}"]
    for seq in ("ps3", "ps4", "ps12"):
        if f"shiny/{seq}/coverage" not in report:
            continue
        lo, hi = TARGET_BANDS[seq]
        lines.append(
            f"  {seq:<8} {report[f'shiny/{seq}/coverage']:>9.1f} {report[f'shiny/{seq}/coverage_std']:>7.1f} "
            f"{PAPER_COVERAGE[seq]:>8.1f} {f'{lo:g}-{hi:g}':>11} {report[f'diffuse/{seq}/coverage']:>10.2f} "
            f"{report[f'diffuse/{seq}/mae']:>12.4f}")
    lines.append(f"  NPR share of the foreground: {report['npr_share']:.1f} %")
    failures = check(report)
    lines.append("  all inside the acceptance bands" if not failures else "  OUTSIDE: " + "; ".join(failures))
    return "\n".join(lines)

