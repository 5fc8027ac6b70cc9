"""Realism check of the path-traced twin against the paper's regime (docs/pathtraced.md).

    python -m src.simulate.pathtraced.realism --n 6 --size 256 256 --seed 0 [--set spp=32 ...]
    python -m src.simulate.pathtraced.realism --suite data/suites/pathtraced_validation/256x256   # cached scans

Renders ``n`` test scenes and reports, as ``src.simulate.realism`` does for the
fast twin (accurate coverage: decoded within 0.1 rad of the true absolute
phase, paper eq. 17):

- the shiny twin's accurate coverage for every sequence, over all reference
  pixels and over the resolved ones (below); the bands of
  ``realism.TARGET_BANDS`` (3-step 60-80 %, 12-step 88-98 %, the paper's
  regime) are checked on the resolved pixels: the paper's captures are full
  sensor frames (about 90 camera pixels per fringe period) where its parts are
  resolved nearly everywhere, while a 256x256 twin image (about 18) leaves a
  gear's teeth a few pixels wide;
- the matte twin's 12-step accurate coverage and phase MAE where direct light
  dominates: reference pixels whose white radiance is at least
  ``DIRECT_DOMINANT`` direct (one bounce) and whose surface the camera resolves.
  An interreflected share ``r`` can pull a pixel's phase by up to
  ``asin(r / (1 - r))``, 0.053 rad at 5 %, so the matte twin must decode those
  pixels to the truth (MAE <= 0.05 rad, >= 99 % accurate); elsewhere
  interreflections bend the phase by design. *Resolved*: the true phase bends
  by less than the 0.1 rad tolerance between neighbouring pixels (second
  difference along either axis). A camera pixel integrates its whole
  footprint; where the phase bends faster (gear teeth, fine ridges a few pixels
  wide) the integrated phase of an exact renderer differs from the
  pixel-centre truth by about as much, so no decoder meets the tolerance there.
  The fast twin samples pixel centres and never shows this. The report gives
  the share of reference pixels the matte check keeps.
"""

from __future__ import annotations

import argparse
import time
from typing import Sequence

import torch
import torch.nn.functional as F
import yaml
from torch import Tensor

from ..config import SimConfig
from ..realism import DIFFUSE_FLOOR, DIFFUSE_MAE, TARGET_BANDS, TOLERANCE, accurate_coverage
from ..seeding import SceneIndex
from .config import PathTracedConfig
from .render import PathTracedRenderer

__all__ = ["DIRECT_DOMINANT", "check", "format_report", "realism_report", "resolved", "sample_metrics",
           "suite_report"]

DIRECT_DOMINANT = 0.95


def resolved(phase: Tensor) -> Tensor:
    """``(..., H, W)`` bool: the true phase bends by less than ``TOLERANCE`` between neighbouring pixels."""
    p = phase.double()
    nan = float("nan")
    d2x = F.pad((p[..., :, 2:] - 2 * p[..., :, 1:-1] + p[..., :, :-2]).abs(), (1, 1), value=nan)
    d2y = F.pad((p[..., 2:, :] - 2 * p[..., 1:-1, :] + p[..., :-2, :]).abs(), (0, 0, 1, 1), value=nan)
    return (d2x < TOLERANCE) & (d2y < TOLERANCE)


def sample_metrics(sample: dict, period: float, steps: Sequence[int] = (3, 4, 12),
                   min_modulation: float = 1.5) -> dict[str, float]:
    """Coverages (fractions) and MAE of one rendered sample with ``truth/direct_share``."""
    batch = {k: v[None] for k, v in sample.items()}
    sharp = resolved(batch["truth/phase"])
    kept = dict(batch, **{"truth/mask": batch["truth/mask"] & sharp})
    out = {}
    for n in steps:
        cov, mae = accurate_coverage(batch, "shiny", f"ps{n}", period, min_modulation)
        out[f"shiny/ps{n}/coverage_all"], out[f"shiny/ps{n}/mae_all"] = float(cov), float(mae)
        cov, mae = accurate_coverage(kept, "shiny", f"ps{n}", period, min_modulation)
        out[f"shiny/ps{n}/coverage"], out[f"shiny/ps{n}/mae"] = float(cov), float(mae)
    direct = batch["truth/mask"] & (batch["truth/direct_share"] >= DIRECT_DOMINANT) & sharp
    cov, mae = accurate_coverage(dict(batch, **{"truth/mask": direct}), "diffuse", "ps12", period, min_modulation)
    out["diffuse/ps12/coverage"], out["diffuse/ps12/mae"] = float(cov), float(mae)
    reference = batch["truth/mask"] & torch.isfinite(batch["truth/phase"])
    out["resolved_share"] = float((sharp & reference).sum() / reference.sum().clamp(min=1))
    out["matte_reference_share"] = float((direct & reference).sum() / reference.sum().clamp(min=1))
    return out


def _scan_sample(scan) -> dict:
    """The sample keys ``accurate_coverage`` reads, from a scan folder read by ``io.read_scan``."""
    out = {f"x/{name}": frames for name, frames in scan.phase_shift.items()}
    out.update({"x/gray": scan.gray, "x/gray_inverse": scan.gray_inverse, "x/complementary": scan.complementary[None],
                "x/white": scan.white[None], "x/black": scan.black[None]})
    out["truth/phase"] = torch.from_numpy(scan.truth["phase"])
    out["truth/mask"] = torch.from_numpy(scan.truth["mask"])
    return out


def suite_report(folder, period: float = 40.0, min_modulation: float = 1.5) -> dict:
    """Mean accurate coverage (%) of the scan folders under ``folder`` (a suite part), no rendering.

    ``shiny/<seq>/coverage`` (resolved pixels) and ``..._all`` from the ``*_shiny`` scans,
    ``diffuse/ps12/coverage_resolved`` from the ``*_diffuse`` ones (a scan folder keeps no
    direct-light share, so this is over every resolved pixel, interreflected ones included).
    """
    from pathlib import Path

    from src.structured_light.io import read_scan

    rows: dict[str, list[float]] = {}
    for twin in ("shiny", "diffuse"):
        for path in sorted(Path(folder).glob(f"*_{twin}")):
            sample = {k: v[None] for k, v in _scan_sample(read_scan(path)).items()}
            kept = dict(sample, **{"truth/mask": sample["truth/mask"] & resolved(sample["truth/phase"])})
            names = [k[2:] for k in sample if k.startswith("x/ps")] if twin == "shiny" else ["ps12"]
            for name in names:
                cov, _ = accurate_coverage(kept, "x", name, period, min_modulation)
                key = f"shiny/{name}/coverage" if twin == "shiny" else "diffuse/ps12/coverage_resolved"
                rows.setdefault(key, []).append(float(cov))
                if twin == "shiny":
                    cov, _ = accurate_coverage(sample, "x", name, period, min_modulation)
                    rows.setdefault(f"shiny/{name}/coverage_all", []).append(float(cov))
    if not rows:
        raise FileNotFoundError(f"{folder}: no *_shiny / *_diffuse scan folders")
    report = {k: 100.0 * sum(v) / len(v) for k, v in rows.items()}
    report["scenes"] = len(rows["shiny/ps3/coverage"]) if "shiny/ps3/coverage" in rows else 0
    return report


def realism_report(renderer: PathTracedRenderer, seed: int, n: int, log=print) -> dict:
    """Mean metrics (%, rad) over the first ``n`` test scenes of ``seed``."""
    index = SceneIndex()
    rows = []
    for i in range(n):
        start = time.perf_counter()
        sample = renderer.render(seed, index.scene("test", i), direct_share=True)
        rows.append(sample_metrics(sample, renderer.config.sequence.period, renderer.config.sequence.steps,
                                   renderer.config.sequence.min_modulation))
        log(f"  scene {i}: " + ", ".join(f"{k} {v:.3f}" for k, v in rows[-1].items())
            + f" ({time.perf_counter() - start:.1f} s)")
    report = {}
    for key in rows[0]:
        mean = sum(r[key] for r in rows) / len(rows)
        report[key] = mean if "mae" in key else 100.0 * mean
    report["scenes"] = n
    return report


def check(report: dict) -> list[str]:
    """Failed acceptance bands (empty: all inside)."""
    failures = []
    for seq in ("ps3", "ps12"):
        lo, hi = TARGET_BANDS[seq]
        value = report.get(f"shiny/{seq}/coverage")
        if value is not None and not lo <= value <= hi:
            failures.append(f"shiny/{seq}/coverage = {value:.1f} % outside [{lo}, {hi}] %")
    if "diffuse/ps12/coverage" not in report:
        return failures
    if report["diffuse/ps12/coverage"] < DIFFUSE_FLOOR:
        failures.append(f"diffuse/ps12/coverage (direct-dominant, resolved) = {report['diffuse/ps12/coverage']:.2f} % "
                        f"< {DIFFUSE_FLOOR} %")
    if not report["diffuse/ps12/mae"] <= DIFFUSE_MAE:
        failures.append(f"diffuse/ps12/mae (direct-dominant, resolved) = {report['diffuse/ps12/mae']:.4f} rad "
                        f"> {DIFFUSE_MAE}")
    return failures


def format_report(report: dict) -> str:
    lines = [f"Path-traced realism on {report['scenes']} test scenes (accurate coverage within 0.1 rad, B >= 1.5; "
             f"resolved: {report['resolved_share']:.1f} % of the reference pixels):"]
    for seq in ("ps3", "ps4", "ps12"):
        if f"shiny/{seq}/coverage" in report:
            lo, hi = TARGET_BANDS[seq]
            lines.append(f"  shiny {seq:<5} {report[f'shiny/{seq}/coverage']:6.1f} % on resolved pixels (band {lo:g}-"
                         f"{hi:g} %), {report[f'shiny/{seq}/coverage_all']:6.1f} % on all")
    lines.append(f"  matte ps12, direct-dominant resolved pixels ({report['matte_reference_share']:.1f} % of the "
                 "reference): "
                 f"{report['diffuse/ps12/coverage']:.2f} % accurate, MAE {report['diffuse/ps12/mae']:.4f} rad "
                 f"(floor {DIFFUSE_FLOOR} %, {DIFFUSE_MAE} rad)")
    failures = check(report)
    lines.append("  all inside the acceptance bands" if not failures else "  OUTSIDE: " + "; ".join(failures))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=6)
    parser.add_argument("--size", type=int, nargs=2, default=(256, 256), metavar=("H", "W"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="PathTracedConfig overrides (YAML values), e.g. roughness_scale=1.2")
    parser.add_argument("--suite", default=None, help="report on the scan folders of a built suite part instead")
    args = parser.parse_args(argv)
    if args.suite is not None:
        report = suite_report(args.suite)
        print(f"{args.suite}: {report['scenes']} scans")
        for key, value in report.items():
            if key != "scenes":
                print(f"  {key:<32} {value:6.1f} %")
        failures = check(report)
        print("  all inside the acceptance bands" if not failures else "  OUTSIDE: " + "; ".join(failures))
        return 0 if not failures else 1
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set {item}: expected KEY=VALUE")
        overrides[key] = yaml.safe_load(value)
    pt = PathTracedConfig.from_dict(overrides)
    renderer = PathTracedRenderer(SimConfig(), pt, tuple(args.size))
    print(f"Mitsuba {renderer.variant}, {pt.spp} spp, {args.size[0]}x{args.size[1]}")
    report = realism_report(renderer, args.seed, args.n)
    print(format_report(report))
    return 0 if not check(report) else 1


if __name__ == "__main__":
    raise SystemExit(main())
