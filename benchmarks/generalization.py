"""A checkpoint on scan folders of other sizes and rigs than it trained on, against classic decoding.

    python benchmarks/generalization.py ckpt=PATH suite=DIR [suite=DIR ...] [passes=default,one]

Each ``suite`` is a folder of scan folders with truth (e.g. ``python -m src.generate scans=DIR n=3
split=test seed=7 size=[512,512]``; only ``*_shiny`` folders are read when the suite has them). Per
suite, the mean over its scans of: the measured camera period and the resampling the restorer chose;
accurate coverage and wrong-point share (of the object pixels, within / beyond 0.1 rad of the
truth), retention of classic 3-step's right pixels (all of them, and the unclipped ones), phase MAE over each method's own points, for the
model at ``reconstruct``'s defaults (``default``) and in one pass (``one``), beside classic 3/4/12-step
decoded with the checkpoint's Gray rule; and the precision / recall of the points the default
confidence rule leaves out as a detector of wrong points. Prints one Markdown table.
"""
from __future__ import annotations

import datetime
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from src.models.harm import confidence_separation, point_quality, retention  # noqa: E402
from src.reconstruct import load_config, reconstruct  # noqa: E402
from src.structured_light.io import read_scan  # noqa: E402

PASSES = {"default": {}, "one": {"self_ensemble": False, "order_ensemble": False}}


def _args(argv: list[str]) -> tuple[str, list[Path], list[str]]:
    ckpt, suites, passes = None, [], ["default", "one"]
    for arg in argv:
        key, _, value = arg.partition("=")
        if key == "ckpt":
            ckpt = value
        elif key == "suite":
            suites.append(Path(value))
        elif key == "passes":
            passes = value.split(",")
        else:
            raise SystemExit(f"generalization: unknown argument {arg!r} (ckpt=PATH suite=DIR ... [passes=default,one])")
    if ckpt is None or not suites:
        raise SystemExit("generalization: need ckpt=PATH and at least one suite=DIR")
    return ckpt, suites, passes


def _scans(suite: Path) -> list[Path]:
    folders = sorted(p.parent for p in suite.glob("*/scan.yaml"))
    shiny = [p for p in folders if p.name.endswith("_shiny")]
    return shiny or folders


def _phase(scan: Path, **options) -> tuple[np.ndarray, dict]:
    rec = reconstruct(load_config(scan=str(scan), out="unused", depth=False, **options))
    return rec.phase, rec.summary


def measure_scan(scan: Path, ckpt: str, passes: list[str]) -> dict:
    data = read_scan(scan)
    truth, mask = data.truth["phase"], data.truth["mask"].astype(bool)
    decode = torch.load(ckpt, map_location="cpu", weights_only=True)["hyper_parameters"].get("decode") or {}
    # classic: the strict rule (clipped pixels make no point) with the checkpoint's Gray rule
    rule = {"decode": {"saturated": "drop", "min_gray_contrast": float(decode.get("min_gray_contrast", 0.0)),
                       "order_repair": bool(decode.get("order_repair", False))}}
    row: dict = {"size": f"{data.image_size[1]}x{data.image_size[0]}"}
    clipped = (data.phase_shift["ps3"] >= 254.0 / 255.0).any(0).numpy()
    classic3 = None
    for seq in ("ps3", "ps4", "ps12"):
        if seq in data.phase_shift:
            phase, _ = _phase(scan, sequence=seq, fuse_exposures=False, **rule)  # the capture alone, as the model sees it
            row.update({f"{seq}_{k}": v for k, v in point_quality(phase, truth, mask).items()})
            classic3 = phase if seq == "ps3" else classic3
    for name in passes:
        started = time.perf_counter()
        phase, summary = _phase(scan, ckpt=ckpt, sequence="ps3", **PASSES[name])
        row[f"{name}_seconds"] = time.perf_counter() - started
        row.update({f"{name}_{k}": v for k, v in point_quality(phase, truth, mask).items()})
        row[f"{name}_retention"] = retention(phase, classic3, truth, mask)
        row[f"{name}_retention_unclipped"] = retention(phase, classic3, truth, mask, region=~clipped)
        row["period_px"], row["zoom"] = summary["camera_period"]["measured_px"], summary["camera_period"]["zoom"]
        if name == "default":
            ungated, _ = _phase(scan, ckpt=ckpt, sequence="ps3", confidence_floor=0.0, **PASSES[name])
            row.update(confidence_separation(ungated, phase, truth, mask))
    return row


def _mean(rows: list[dict], key: str) -> float:
    values = [r[key] for r in rows if key in r and np.isfinite(r[key])]
    return float(np.mean(values)) if values else float("nan")


def table(results: dict[str, list[dict]], passes: list[str]) -> str:
    head = ["suite", "scans", "period px", "zoom"]
    for name in passes:
        head += [f"{name}: accurate %", f"{name}: wrong %", f"{name}: retention %", f"{name}: retention unclipped %",
                 f"{name}: MAE rad", f"{name}: s"]
    head += ["ps3 accurate %", "ps3 wrong %", "ps3 MAE rad", "ps4 accurate %", "ps12 accurate %",
             "unsure precision %", "unsure recall %"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for suite, rows in results.items():
        cells = [f"{suite} ({rows[0]['size']})", str(len(rows)), f"{_mean(rows, 'period_px'):.1f}", f"{_mean(rows, 'zoom'):.2f}"]
        for name in passes:
            cells += [f"{100 * _mean(rows, f'{name}_accurate'):.1f}", f"{100 * _mean(rows, f'{name}_wrong'):.1f}",
                      f"{100 * _mean(rows, f'{name}_retention'):.2f}",
                      f"{100 * _mean(rows, f'{name}_retention_unclipped'):.2f}", f"{_mean(rows, f'{name}_mae_rad'):.3f}",
                      f"{_mean(rows, f'{name}_seconds'):.1f}"]
        cells += [f"{100 * _mean(rows, 'ps3_accurate'):.1f}", f"{100 * _mean(rows, 'ps3_wrong'):.1f}",
                  f"{_mean(rows, 'ps3_mae_rad'):.3f}", f"{100 * _mean(rows, 'ps4_accurate'):.1f}",
                  f"{100 * _mean(rows, 'ps12_accurate'):.1f}", f"{100 * _mean(rows, 'unsure_precision'):.1f}",
                  f"{100 * _mean(rows, 'unsure_recall'):.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    ckpt, suites, passes = _args(argv)
    print(f"command: python benchmarks/generalization.py {' '.join(argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads; "
          f"date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")
    results = {}
    for suite in suites:
        rows = [measure_scan(scan, ckpt, passes) for scan in _scans(suite)]
        if not rows:
            raise SystemExit(f"generalization: {suite} holds no scan folder (*/scan.yaml)")
        results[suite.name] = rows
        print(f"{suite.name}: {len(rows)} scans", file=sys.stderr, flush=True)
    print(table(results, passes))


if __name__ == "__main__":
    main(sys.argv[1:])
