"""A checkpoint on test suites of scan folders, beside classic decoding: one row per suite.

A *suite* is a folder of scan folders with truth (docs/scan_format.md), e.g. a part
``data/suites/twin_rigs/256x256`` of ``python -m src.generate suite=rigs`` or the path-traced
``data/suites/pathtraced_validation/256x256``. Every ``scan.yaml`` below the folder is a scan
(parts in sub-folders are allowed); when some folders end in ``_shiny`` only those are read (the
``_diffuse`` twins are the matte references of the same scenes, not test scans).

Per scan (``measure_scan``), against the truth phase on the object mask:

- ``model``: ``src.models.reconstruction.reconstruct`` at ``python -m src.reconstruct``'s defaults
  (conf/reconstruct.yaml: ensembles, ``keep_reliable``, the saturation-aware decode, the
  checkpoint's Gray rule, its confidence rule) on the sequence it was trained on (ps3 for the main
  job; ``SuiteOptions.sequence`` to choose);
- ``ps3`` / ``ps4`` / ``ps12``: classic decoding of the capture alone (no exposure fusion, no phase
  refinement) under ``SuiteOptions.classic_decode`` (conf/decode/paper.yaml: B >= 1.5 grey levels,
  clipped pixels kept) with the checkpoint's Gray rule (``min_gray_contrast``, ``order_repair``);
- ``ps3_fit``: classic 3-step as above with ``reconstruct``'s default phase refinement
  (conf/refine/local_fit.yaml), so that the table shows what the refinement gives without a network.

Metrics (``src.models.harm``, tolerance 0.1 rad), all fractions in [0, 1] except where a unit is
given: ``accurate`` and ``wrong`` (shares of the object pixels decoded within / beyond 0.1 rad),
``coverage`` (their sum: the object pixels with a point), ``mae_rad`` (phase MAE over the method's
own object points, rad), with ``SuiteOptions.depth`` also ``depth_mae`` (mm) and ``depth_ssim``
(``depth_quality``); for the model also
``retention`` (share of classic 3-step's right pixels it keeps right), ``retention_unclipped``
(the same over the pixels with no clipped 3-step frame), ``ceiling`` (``harm.keep_classic_ceiling``:
the model's accurate coverage had it got every clipped or dark pixel right, its phase on the other
pixels, which ``keep_reliable`` keeps as captured, as the run left it (refined; agreed with the
net, ``refine.agree_gap``): what restoring the clipped and dark pixels better could still add), ``seconds`` (wall time of the
reconstruction, s), ``period_px`` (the camera period the restorer measured, camera pixels) and
``zoom`` (the resampling it chose), and ``unsure_precision`` / ``unsure_recall``
(``harm.confidence_separation``: the points the confidence rule leaves out, as a detector of
wrong points; NaN when the rule leaves none out) with ``left_out`` (how many points it left out;
measured only for nets with a confidence rule).

``evaluate_suites`` averages the scans of each suite (NaN-skipping means) and applies the floor
checks (``FLOOR_CHECKS``) to the means. A scan the checkpoint cannot serve (``ScanPeriodRefused``: its
fringe period cannot be measured or brought into the trained range) is *refused*: it is left out of
the means, counted in the table's ``refused`` column and listed with the reason in ``suites.md``,
and the other scans and suites are still measured; ``suite_table`` / ``write_suite_results`` /
``suite_metrics`` turn the results into the table, the files and the logged metrics.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
from omegaconf import OmegaConf

from src.models.do_no_harm import reliable_pixels
from src.models.harm import confidence_separation, keep_classic_ceiling, point_quality, retention
from src.models.reconstruction import ScanPeriodRefused, load_config, reconstruct
from src.structured_light.decode_options import DecodeOptions
from src.structured_light.io import read_scan
from src.structured_light.saturation import saturation_mask
from src.utils.atomic import atomic_write_text
from src.utils.tables import csv_text, markdown_table

__all__ = ["FLOOR_CHECKS", "SuiteError", "SuiteOptions", "SuiteResult", "checkpoint_gray_rule", "evaluate_suite",
           "evaluate_suites", "floor_checks", "measure_scan", "suite_means", "suite_metric_key", "suite_metrics", "suite_scans",
           "suite_table", "write_suite_results"]

MODEL = "model"
REFINED_CLASSIC = "ps3_fit"  # classic 3-step with reconstruct's default phase refinement (conf/refine/)
RETENTION_FLOOR = 0.995   # (d): the model keeps >= 99.5 % of classic 3-step's right pixels
LOST_OBJECT = 0.85        # (b) applies where classic 3-step decodes < 85 % of the object accurately
GAIN_WHERE_LOST = 0.10    # ... and then asks for >= 10 points more than classic 3-step


class SuiteError(ValueError):
    """A suite folder that cannot be evaluated; the message names the suite and the folder."""


@dataclass(frozen=True)
class SuiteOptions:
    """What ``evaluate_suites`` runs per scan.

    Args:
        sequence: the phase-shift sequence the model restores; ``None``: the one it was trained on
            (the main job: ``ps3``), as ``reconstruct`` chooses.
        classic: the classic baselines, phase-shift sequences decoded from the capture alone.
        classic_decode: the conf/decode/ option of the classic decodes (``paper``: B >= 1.5, clipped kept).
        refined_classic: also classic 3-step with ``reconstruct``'s default phase refinement
            (``ps3_fit``: the refinement's share of the model's gain, without a network).
        unsure: also reconstruct without the confidence rule (``confidence_floor=0``) to measure how
            well the points it leaves out are the wrong ones (a second restoration per scan).
        device: torch device of the model (``None``: the restorer's choice).
        depth: also triangulate every method's points (scans with a calibration and truth depth) and
            measure ``depth_mae`` (mm, over the points both maps have) and ``depth_ssim`` (holes score
            0), as the test split's Table 2 metrics (``src.models.metrics``).
        model: ``reconstruct`` options of the model run over its defaults (e.g. ``{"self_ensemble":
            False, "order_ensemble": False}`` for one pass); empty: the defaults.
    """

    sequence: str | None = None
    classic: tuple[str, ...] = ("ps3", "ps4", "ps12")
    classic_decode: str = "paper"
    unsure: bool = True
    refined_classic: bool = True
    device: str | None = None
    depth: bool = False
    model: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        reserved = {"scan", "out", "ckpt", "sequence", "depth", "device", "confidence_floor"} & set(self.model)
        if reserved:
            raise ValueError(f"SuiteOptions.model: {sorted(reserved)} are set by the suite evaluation itself")
        unknown = sorted(set(self.model) - set(load_config()))
        if unknown:
            raise ValueError(f"SuiteOptions.model: unknown reconstruct option(s) {unknown} (conf/reconstruct.yaml)")
        if "ps3" not in self.classic:
            raise ValueError(f"SuiteOptions.classic={self.classic}: needs ps3 (retention and the floor checks "
                             "compare with classic 3-step)")


@dataclass
class SuiteResult:
    """One suite: its per-scan ``rows``, their ``means`` (``{method: {metric: value}}``), ``checks``
    (``{check: True | False | None}``, None where a check does not apply) and the ``refused`` scans
    (``{"scan", "size", "reason"}``: the checkpoint cannot serve them; in no mean)."""

    name: str
    folder: str
    rows: list[dict]
    means: dict[str, dict[str, float]] = field(default_factory=dict)
    checks: dict[str, bool | None] = field(default_factory=dict)
    refused: list[dict] = field(default_factory=list)

    @property
    def sizes(self) -> str:
        """The image sizes of the suite's scans, ``HxW`` (several when the suite has several parts)."""
        sizes = {r["size"] for r in self.rows + self.refused}
        return ", ".join(sorted(sizes, key=lambda s: [int(v) for v in s.split("x")]))


# ----------------------------------------------------------------------------- one scan


def suite_scans(folder: str | Path) -> list[Path]:
    """The scan folders of a suite: every ``scan.yaml`` below ``folder`` (symlinked folders followed, each
    real folder once); only ``*_shiny`` ones when there are any."""
    folders, seen = [], set()
    for top, dirs, files in os.walk(folder, followlinks=True):
        real = os.path.realpath(top)
        if real in seen:
            dirs.clear()
            continue
        seen.add(real)
        if "scan.yaml" in files:  # a scan folder holds no further scans
            folders.append(Path(top))
            dirs.clear()
        dirs.sort()  # a real folder reached twice is kept under its first name in sorted order
    folders.sort()
    shiny = [p for p in folders if p.name.endswith("_shiny")]
    return shiny or folders


def checkpoint_gray_rule(ckpt: str | Path) -> dict:
    """``{min_gray_contrast, order_repair}`` the checkpoint was trained with (its ``hyper_parameters.decode``)."""
    from src.models.checkpoints import load_checkpoint

    decode = load_checkpoint(Path(ckpt))["hyper_parameters"].get("decode")
    trained = DecodeOptions.from_config(decode, f"{ckpt}: decode")
    return {"min_gray_contrast": float(trained.min_gray_contrast), "order_repair": bool(trained.order_repair)}


def _phase(scan: Path, depth: bool = False, **options) -> tuple[np.ndarray, dict, np.ndarray | None]:
    """``(phase (H, W) rad, NaN where no point; summary; depth (H, W) mm or None)`` of ``reconstruct``
    with ``options`` over its defaults (``depth``: triangulate too)."""
    decode = options.pop("decode_fields", None)
    cfg = load_config(scan=str(scan), out="unused", depth="auto" if depth else False, **options)
    if decode:
        cfg = OmegaConf.merge(cfg, {"decode": decode})
    rec = reconstruct(cfg)
    return rec.phase, rec.summary, rec.depth


def depth_quality(depth: np.ndarray | None, truth: np.ndarray | None, mask: np.ndarray) -> dict:
    """``depth_mae`` (mm) and ``depth_ssim`` of ``depth (H, W)`` (NaN where no point) against ``truth (H, W)``
    on ``mask``, with the test split's metrics (``DepthMAE``, ``DepthSSIM``); empty without either map."""
    if depth is None or truth is None:
        return {}
    import torch

    from src.models.metrics import DepthMAE, DepthSSIM

    pred, ref, region = (torch.from_numpy(np.asarray(a))[None] for a in (depth, truth, mask))
    out = {}
    for key, metric in (("depth_mae", DepthMAE()), ("depth_ssim", DepthSSIM())):
        metric.update(pred, ref, region.bool())
        out[key] = float(metric.compute())
    return out


def _quality(phase: np.ndarray, depth: np.ndarray | None, data, mask: np.ndarray) -> dict:
    """``point_quality`` with ``coverage`` (accurate + wrong: the object pixels with a point) and, with
    ``depth``, ``depth_quality``."""
    quality = point_quality(phase, data.truth["phase"], mask)
    quality["coverage"] = quality["accurate"] + quality["wrong"]
    if depth is not None:
        quality.update(depth_quality(depth, data.truth.get("depth"), mask))
    return quality


def measure_scan(scan: str | Path, ckpt: str | Path, options: SuiteOptions = SuiteOptions(),
                 gray_rule: dict | None = None) -> dict:
    """The metrics of one scan folder (module docstring) as ``{"<method>/<metric>": value, "scan", "size"}``.

    ``gray_rule``: ``checkpoint_gray_rule(ckpt)``, computed here when not given.
    """
    scan = Path(scan)
    data = read_scan(scan)
    if "phase" not in data.truth:
        raise SuiteError(f"{scan / 'scan.yaml'}: no truth phase; a suite scan needs truth (truth/phase.npy)")
    if options.sequence is not None and options.sequence not in data.phase_shift:
        raise SuiteError(f"{scan / 'scan.yaml'}: has no {options.sequence} (has {sorted(data.phase_shift)})")
    truth = data.truth["phase"]
    mask = data.truth.get("mask", np.ones(truth.shape, bool)).astype(bool)
    gray_rule = checkpoint_gray_rule(ckpt) if gray_rule is None else gray_rule
    h, w = truth.shape
    row: dict = {"scan": str(scan), "size": f"{h}x{w}"}
    level = (data.full_scale - 1.0) / data.full_scale  # one code below full scale, as reconstruct's default
    unclipped = ~saturation_mask(data.phase_shift["ps3"].float(), level).numpy() if "ps3" in data.phase_shift else None
    # the model first: a scan it cannot serve (ScanPeriodRefused) is refused before any classic decode
    started = time.perf_counter()
    restored, summary, depth = _phase(scan, options.depth, ckpt=str(ckpt), sequence=options.sequence,
                                      device=options.device, **dict(options.model))
    row[f"{MODEL}/seconds"] = time.perf_counter() - started
    row.update({f"{MODEL}/{k}": v for k, v in _quality(restored, depth, data, mask).items()})
    classic3 = None
    for seq in options.classic:
        if seq not in data.phase_shift:
            continue
        phase, classic_summary, depth = _phase(scan, options.depth, sequence=seq, fuse_exposures=False,
                                               decode=options.classic_decode, decode_fields=gray_rule, refine="none")
        row.update({f"{seq}/{k}": v for k, v in _quality(phase, depth, data, mask).items()})
        if seq == "ps3":
            classic3 = phase
            # what the default restorer keeps as captured (do_no_harm.keep_reliable): all but clipped or dark
            kept = reliable_pixels(data.phase_shift["ps3"].float(), classic_summary["options"]["min_modulation"],
                                   level, classic_summary["options"]["full_scale"]).numpy()
    if options.refined_classic and classic3 is not None:  # what the refinement alone gives (no network)
        refined, _, depth = _phase(scan, options.depth, sequence="ps3", fuse_exposures=False,
                                   decode=options.classic_decode, decode_fields=gray_rule)
        row.update({f"{REFINED_CLASSIC}/{k}": v for k, v in _quality(refined, depth, data, mask).items()})
        row[f"{REFINED_CLASSIC}/retention_unclipped"] = retention(refined, classic3, truth, mask, region=unclipped)
    if classic3 is not None:  # the kept pixels' phase as the model's run left it (refined, agreed)
        row[f"{MODEL}/ceiling"] = keep_classic_ceiling(restored, truth, mask, ~kept)
        row[f"{MODEL}/retention"] = retention(restored, classic3, truth, mask)
        row[f"{MODEL}/retention_unclipped"] = retention(restored, classic3, truth, mask, region=unclipped)
    period = summary.get("camera_period") or {}
    row[f"{MODEL}/period_px"] = float(period.get("measured_px", math.nan))
    row[f"{MODEL}/zoom"] = float(period.get("zoom", math.nan))
    # nets without the fringe output head have no confidence rule (summary: confidence_floor None)
    if options.unsure and summary["options"].get("confidence_floor") is not None:
        ungated, _, _ = _phase(scan, ckpt=str(ckpt), sequence=options.sequence, device=options.device,
                               confidence_floor=0.0, **dict(options.model))
        sep = confidence_separation(ungated, restored, truth, mask)
        row[f"{MODEL}/unsure_precision"], row[f"{MODEL}/unsure_recall"] = sep["unsure_precision"], sep["unsure_recall"]
        row[f"{MODEL}/left_out"] = float(sep["left_out"])
    return row


# ----------------------------------------------------------------------------- one suite


def suite_means(rows: list[dict]) -> dict[str, dict[str, float]]:
    """``{method: {metric: mean over the scans}}`` (NaN values left out; NaN when none is finite)."""
    keys = sorted({k for r in rows for k in r if "/" in k})
    means: dict[str, dict[str, float]] = {}
    for key in keys:
        values = [float(r[key]) for r in rows if key in r and r[key] is not None and math.isfinite(float(r[key]))]
        method, metric = key.split("/", 1)
        means.setdefault(method, {})[metric] = float(np.mean(values)) if values else math.nan
    return means


def _value(means: Mapping, method: str, metric: str) -> float:
    return float(means.get(method, {}).get(metric, math.nan))


def floor_checks(means: Mapping[str, Mapping[str, float]]) -> dict[str, bool | None]:
    """The issue's floors on a suite's means (``FLOOR_CHECKS``); ``None`` where a check does not apply
    (no ps4 in the suite; (b) where classic 3-step decodes >= 85 % of the object accurately)."""
    model_acc, model_wrong = _value(means, MODEL, "accurate"), _value(means, MODEL, "wrong")
    ps3_acc, ps3_wrong, ps4_acc = _value(means, "ps3", "accurate"), _value(means, "ps3", "wrong"), _value(means, "ps4", "accurate")
    kept = _value(means, MODEL, "retention_unclipped")  # the pixels "neither clipped nor dark"

    def check(ok: bool, *values: float) -> bool | None:
        return None if any(math.isnan(v) for v in values) else bool(ok)

    return {
        "a_vs_ps4": check(model_acc >= ps4_acc, model_acc, ps4_acc),
        "b_where_lost": None if math.isnan(ps3_acc) or ps3_acc >= LOST_OBJECT
        else check(model_acc >= ps3_acc + GAIN_WHERE_LOST, model_acc),
        "c_wrong": check(model_wrong <= ps3_wrong, model_wrong, ps3_wrong),
        "d_retention": check(kept >= RETENTION_FLOOR, kept),
    }


FLOOR_CHECKS = {  # check key -> (table title, what it asks)
    "a_vs_ps4": ("(a) acc >= ps4", "model accurate >= classic 4-step accurate"),
    "b_where_lost": ("(b) +10 where lost", "where classic 3-step accurate < 85 %: model accurate >= classic 3-step + 10 points"),
    "c_wrong": ("(c) wrong <= ps3", "model wrong <= classic 3-step wrong"),
    "d_retention": ("(d) retention unclipped >= 99.5", "of the pixels with no clipped frame that classic 3-step "
                    "decodes right, the model keeps >= 99.5 % right (dark pixels, B < 1.5, make no classic point; "
                    "the retention over every pixel is in its own column)"),
}


def evaluate_suite(name: str, folder: str | Path, ckpt: str | Path, options: SuiteOptions = SuiteOptions(),
                   log: Callable[[str], None] = lambda _: None) -> SuiteResult:
    """Every scan of suite ``name`` at ``folder`` (``suite_scans``), their means and the floor checks; the
    scans the checkpoint cannot serve (``ScanPeriodRefused``) are refused, with the reason, and in no mean."""
    scans = suite_scans(folder)
    if not scans:
        raise SuiteError(f"suites.{name}: {folder} holds no scan folder (*/scan.yaml)")
    gray_rule = checkpoint_gray_rule(ckpt)
    rows, refused = [], []
    for k, scan in enumerate(scans):
        try:
            rows.append(measure_scan(scan, ckpt, options, gray_rule))
            log(f"suite {name}: {k + 1}/{len(scans)} {scan.name}")
        except ScanPeriodRefused as err:
            h, w = err.size
            refused.append({"scan": str(scan), "size": f"{h}x{w}", "reason": str(err)})
            log(f"suite {name}: {k + 1}/{len(scans)} {scan.name} refused: {err}")
    means = suite_means(rows)
    return SuiteResult(name, str(folder), rows, means, floor_checks(means), refused)


def evaluate_suites(suites: Mapping[str, str | Path], ckpt: str | Path, options: SuiteOptions = SuiteOptions(),
                    log: Callable[[str], None] = lambda _: None) -> list[SuiteResult]:
    """``evaluate_suite`` of every ``{name: folder}``; every folder is checked for scans before any is evaluated."""
    for name, folder in suites.items():
        if not suite_scans(folder):
            raise SuiteError(f"suites.{name}: {folder} holds no scan folder (*/scan.yaml)")
    return [evaluate_suite(name, folder, ckpt, options, log) for name, folder in suites.items()]


# ----------------------------------------------------------------------------- table, files, metrics

# (method, metric, title, scale, format): the table's columns after suite, sizes and scans
COLUMNS = (
    (MODEL, "period_px", "period px", 1, "{:.1f}"),
    (MODEL, "zoom", "zoom", 1, "{:.2f}"),
    (MODEL, "accurate", "model accurate %", 100, "{:.1f}"),
    (MODEL, "wrong", "model wrong %", 100, "{:.2f}"),
    (MODEL, "retention", "model retention %", 100, "{:.2f}"),
    (MODEL, "retention_unclipped", "model retention unclipped %", 100, "{:.2f}"),
    (MODEL, "ceiling", "keep-classic ceiling %", 100, "{:.1f}"),
    (MODEL, "mae_rad", "model AAE rad", 1, "{:.3f}"),
    (MODEL, "seconds", "model s/scan", 1, "{:.1f}"),
    ("ps3", "accurate", "ps3 accurate %", 100, "{:.1f}"),
    ("ps3", "wrong", "ps3 wrong %", 100, "{:.2f}"),
    ("ps3", "mae_rad", "ps3 AAE rad", 1, "{:.3f}"),
    (REFINED_CLASSIC, "accurate", "ps3 + fit accurate %", 100, "{:.1f}"),
    (REFINED_CLASSIC, "wrong", "ps3 + fit wrong %", 100, "{:.2f}"),
    (REFINED_CLASSIC, "retention_unclipped", "ps3 + fit retention unclipped %", 100, "{:.2f}"),
    ("ps4", "accurate", "ps4 accurate %", 100, "{:.1f}"),
    ("ps4", "wrong", "ps4 wrong %", 100, "{:.2f}"),
    ("ps4", "mae_rad", "ps4 AAE rad", 1, "{:.3f}"),
    ("ps12", "accurate", "ps12 accurate %", 100, "{:.1f}"),
    ("ps12", "wrong", "ps12 wrong %", 100, "{:.2f}"),
    ("ps12", "mae_rad", "ps12 AAE rad", 1, "{:.3f}"),
    (MODEL, "unsure_precision", "unsure precision %", 100, "{:.1f}"),
    (MODEL, "unsure_recall", "unsure recall %", 100, "{:.1f}"),
)


def _cell(value: float, scale: float, fmt: str) -> str:
    return "-" if value is None or math.isnan(value) else fmt.format(value * scale)


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else "PASS" if ok else "FAIL"


def suite_table(results: list[SuiteResult]) -> tuple[list[str], list[list[str]]]:
    """Header and text rows, one row per suite: the ``COLUMNS`` means and the ``FLOOR_CHECKS`` verdicts."""
    header = ["suite", "size", "scans", "refused"] + [c[2] for c in COLUMNS] + [title for title, _ in FLOOR_CHECKS.values()]
    rows = []
    for res in results:
        cells = [res.name, res.sizes, str(len(res.rows)), str(len(res.refused))]
        cells += [_cell(_value(res.means, m, k), scale, fmt) for m, k, _, scale, fmt in COLUMNS]
        cells += [_verdict(res.checks.get(key)) for key in FLOOR_CHECKS]
        rows.append(cells)
    return header, rows


def print_suite_table(results: list[SuiteResult], title: str) -> None:
    """The table with rich (plain text when not a terminal)."""
    from rich.console import Console
    from rich.table import Table

    header, rows = suite_table(results)
    table = Table(title=title)
    for i, name in enumerate(header):  # the suite and its sizes unbroken; the titles wrap
        table.add_column(name, justify="left" if i < 2 else "right", no_wrap=i < 2)
    for row in rows:
        table.add_row(*row)
    Console(width=max(160, 11 * len(header))).print(table)


def suite_metric_key(suite: str, *parts: str) -> str:
    """The logged name of a suite value: ``test_suite/<suite>/<method>/<metric>`` for a mean,
    ``test_suite/<suite>/floor/<check>``, ``test_suite/<suite>/scans`` (``suite_metrics``)."""
    # "test_": mlflow ui sorts chart sections by name, so the suites sit beside test_pipeline, before train
    return "/".join(("test_suite", suite, *parts))


def suite_metrics(results: list[SuiteResult]) -> dict[str, float]:
    """``{"test_suite/<name>/<method>/<metric>": mean}`` (fractions, rad, s as in the module docstring) and
    ``test_suite/<name>/floor/<check>``: 1.0 pass, 0.0 fail (left out where a check does not apply)."""
    metrics = {}
    for res in results:
        for method, values in res.means.items():
            metrics.update({suite_metric_key(res.name, method, k): v for k, v in values.items()})
        metrics.update({suite_metric_key(res.name, "floor", k): float(ok) for k, ok in res.checks.items() if ok is not None})
        metrics[suite_metric_key(res.name, "scans")] = float(len(res.rows))
        metrics[suite_metric_key(res.name, "refused")] = float(len(res.refused))
    return metrics


def _csv(results: list[SuiteResult]) -> str:
    """One line per suite: name, folder, sizes, scans, refused, every mean ``<method>/<metric>`` and every check."""
    keys = sorted({f"{m}/{k}" for res in results for m, values in res.means.items() for k in values})
    rows = [[res.name, res.folder, res.sizes, len(res.rows), len(res.refused),
             *(_value(res.means, *key.split("/", 1)) for key in keys),
             *(_verdict(res.checks.get(k)) for k in FLOOR_CHECKS)] for res in results]
    return csv_text(["suite", "folder", "size", "scans", "refused", *keys, *(f"floor/{k}" for k in FLOOR_CHECKS)], rows)


def _plain(value):
    """``value`` with NaN floats as None (strict JSON)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_suite_results(out: str | Path, results: list[SuiteResult], note: str = "",
                        options: SuiteOptions | None = None) -> list[Path]:
    """``suites.md`` (``note``, the table, the floor checks' wording and the refused scans with their
    reasons), ``suites.csv`` (one line per suite) and ``suites.json`` (the ``options`` measured with,
    means, checks, every scan's row and every refusal) in the folder ``out``, each written atomically;
    an existing file is never overwritten."""
    out = Path(out)
    header, rows = suite_table(results)
    legend = "\n".join(f"- {title}: {what}" for title, what in FLOOR_CHECKS.values())
    md = (f"{note}\n\n" if note else "") + markdown_table(header, rows) + "\nFloor checks (on the suite means):\n\n" + legend + "\n"
    refusals = [f"- {res.name}: {r['scan']}: {r['reason']}" for res in results for r in res.refused]
    if refusals:
        md += "\nRefused scans (the checkpoint cannot serve them; in no mean):\n\n" + "\n".join(refusals) + "\n"
    payload = _plain({"note": note, "options": asdict(options) if options is not None else None,
                      "suites": [asdict(res) | {"sizes": res.sizes} for res in results],
                      "floor_checks": {k: what for k, (_, what) in FLOOR_CHECKS.items()}})
    return [atomic_write_text(out / "suites.md", md), atomic_write_text(out / "suites.csv", _csv(results)),
            atomic_write_text(out / "suites.json", json.dumps(payload, indent=1, allow_nan=False) + "\n")]
