"""Decode one scan folder into phase, validity, depth and a point cloud.

    python -m src.reconstruct scan=DIR out=DIR [sequence=ps4] [min_modulation=1.5]
        [saturation_aware=true] [fuse_exposures=false] [ckpt=PATH] [overwrite=true]

Reads the scan strictly (``src.structured_light.io.read_scan``), optionally fuses
its exposures per pixel (ME baseline) or restores its fringes with a checkpoint,
decodes Gray code + phase shift with the core, triangulates when the scan is
calibrated, and writes everything through a temporary folder that is renamed
to ``out`` at the end. Bad input: a one-line message, exit code 2, nothing
written. Options, outputs and ``summary.json``: docs/reconstruct.md.
"""

from __future__ import annotations

import json
import math
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from PIL import Image

from src.structured_light.decode import (
    DecodeResult,
    decode_sequence,
    saturation_mask,
)
from src.structured_light.exposure import fuse_exposures
from src.structured_light.io import (
    Capture,
    Scan,
    ScanFormatError,
    atomic_directory,
    check_output_dir,
    read_scan,
    write_image,
    write_ply,
)

CONFIG_DIR = Path(__file__).resolve().parent.parent / "conf"
ACCURATE_TOL = 0.1  # rad: SCAN_FORMAT "Coverage": accurate points lie within 0.1 rad of the reference
EIGHT_BIT = 255.0  # thresholds are in 8-bit grey levels whatever the file depth (SCAN_FORMAT)
STAGES = ("read", "decode", "triangulate", "write")


class ReconstructError(ValueError):
    """A bad option or an input the reconstruction cannot use; the message says which."""


@dataclass
class Reconstruction:
    """Everything ``run`` computed, ``(H, W)`` maps as numpy arrays."""

    phase: np.ndarray
    modulation: np.ndarray
    valid: np.ndarray  # a point was made (calibrated) / a phase was decoded (uncalibrated)
    summary: dict
    depth: np.ndarray | None = None
    points: np.ndarray | None = None  # (M, 3) mm, camera frame, row-major over valid pixels
    intensity: np.ndarray | None = None  # (M,)
    confidence: np.ndarray | None = None  # (H, W) restorer confidence
    restored: dict[str, np.ndarray] = field(default_factory=dict)  # file name -> (H, W)
    exposure_time: np.ndarray | None = None  # (H, W) time of the exposure each pixel used


# ----------------------------------------------------------------------------- config


def load_config(**overrides: Any) -> DictConfig:
    """conf/reconstruct.yaml (without the hydra block) merged with ``overrides``, as ``run`` expects."""
    cfg = OmegaConf.load(CONFIG_DIR / "reconstruct.yaml")
    for key in ("hydra", "defaults"):
        cfg.pop(key, None)
    return OmegaConf.merge(cfg, OmegaConf.create(overrides))


def _option(cfg: DictConfig, key: str) -> Any:
    if OmegaConf.is_missing(cfg, key):
        raise ReconstructError(f"{key}=... is required (python -m src.reconstruct scan=DIR out=DIR)")
    return cfg[key]


def _check_options(cfg: DictConfig) -> None:
    known = set(load_config())
    unknown = sorted(set(cfg) - known)
    if unknown:
        raise ReconstructError(f"unknown option(s) {unknown}; known: {sorted(known)}")
    mod = cfg.min_modulation
    if isinstance(mod, bool) or not isinstance(mod, (int, float)) or not math.isfinite(mod) or mod < 0:
        raise ReconstructError(f"min_modulation: expected a grey level >= 0, got {mod!r}")
    if cfg.get("depth", "auto") not in ("auto", True, False):
        raise ReconstructError(f"depth: expected auto, true or false, got {cfg.depth!r}")
    level = cfg.saturation_level
    if level is not None and (isinstance(level, bool) or not isinstance(level, (int, float)) or not 0 < level <= 1):
        raise ReconstructError(f"saturation_level: expected a fraction of full scale in (0, 1], got {level!r}")
    contrast = cfg.min_gray_contrast
    if contrast is not None and (isinstance(contrast, bool) or not isinstance(contrast, (int, float)) or not math.isfinite(contrast) or contrast < 0):
        raise ReconstructError(f"min_gray_contrast: expected a grey level >= 0 (0 = off) or null, got {contrast!r}")
    if cfg.order_repair not in (None, True, False):
        raise ReconstructError(f"order_repair: expected true, false or null, got {cfg.order_repair!r}")
    for key in ("saturation_aware", "overwrite"):
        if not isinstance(cfg[key], bool):
            raise ReconstructError(f"{key}: expected true or false, got {cfg[key]!r}")
    if cfg.fuse_exposures not in (None, True, False):
        raise ReconstructError(f"fuse_exposures: expected true, false or null, got {cfg.fuse_exposures!r}")
    keep = cfg.get("keep_reliable")
    if keep is not None and (isinstance(keep, bool) or not isinstance(keep, (int, float)) or not math.isfinite(keep) or keep < 0):
        raise ReconstructError(f"keep_reliable: expected a grey level >= 0 or null (off), got {keep!r}")
    if cfg.progress not in ("auto", True, False):
        raise ReconstructError(f"progress: expected auto, true or false, got {cfg.progress!r}")


def _choose_sequence(scan: Scan, name: str | None) -> str:
    if name is None:
        return "ps4" if "ps4" in scan.phase_shift else next(iter(scan.phase_shift))
    if name not in scan.phase_shift:
        raise ReconstructError(f"sequence={name}: not in {scan.path / 'scan.yaml'} (has {sorted(scan.phase_shift)})")
    return name


# ----------------------------------------------------------------------------- progress


class _Stages:
    """Rich progress over the four stages, with the time each took."""

    def __init__(self, enabled: bool):
        self.seconds: dict[str, float] = {}
        self._progress = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(TextColumn("reconstruct: {task.description:<12}"), BarColumn(),
                                      TimeElapsedColumn(), console=Console(stderr=True), transient=True)
            self._task = self._progress.add_task("read", total=len(STAGES))

    def __enter__(self) -> "_Stages":
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.stop()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if self._progress is not None:
            self._progress.update(self._task, description=name)
        start = time.perf_counter()
        yield
        self.seconds[name] = round(self.seconds.get(name, 0.0) + time.perf_counter() - start, 4)
        if self._progress is not None:
            self._progress.advance(self._task)


def _progress_enabled(setting: Any) -> bool:
    if setting == "auto":
        return sys.stderr.isatty()
    return bool(setting)


# ----------------------------------------------------------------------------- decoding


def _saturation_level(scan: Scan, level: float | None) -> float:
    # One code value below full scale: 254/255 for 8-bit files, 65534/65535 for 16-bit.
    return float(level) if level is not None else (scan.full_scale - 1.0) / scan.full_scale


def _select_capture(scan: Scan, sequence: str, fuse: bool, level: float) -> tuple[Capture, np.ndarray | None, dict]:
    """The capture to decode: the main one, or the per-pixel fusion of all exposures."""
    if not fuse:
        return scan, None, {"fused": False, "times": [1.0] + [e.time for e in scan.exposures]}
    captures = [scan, *scan.exposures]
    times = [1.0] + [e.time for e in scan.exposures]
    fused, chosen = fuse_exposures(captures, times, sequence, level)
    pixels = {f"{t:g}": int((chosen == e).sum()) for e, t in enumerate(times)}
    return fused, np.asarray(times, np.float32)[chosen.numpy()], {"fused": True, "times": times, "pixels": pixels}


def _threshold_mode(capture: Capture) -> str:
    """SCAN_FORMAT order: inverse images, else (white + black) / 2, else the background A."""
    if capture.gray_inverse is not None:
        return "inverse"
    if capture.white is not None and capture.black is not None:
        return "white_black"
    return "background"


def decode_capture(capture: Capture, scan: Scan, sequence: str, frames: torch.Tensor, *,
                   min_modulation: float, saturation_aware: bool, level: float,
                   min_gray_contrast: float = 0.0, order_repair: bool = False) -> DecodeResult:
    """Decode ``frames (N, H, W)`` of ``sequence`` with the capture's Gray code -> ``(1, H, W)`` maps."""
    spec = scan.sequences[sequence]
    first = next(iter(scan.phase_shift))
    batch = lambda t: None if t is None else t.unsqueeze(0)  # noqa: E731
    return decode_sequence(
        batch(frames), batch(capture.gray), period=spec.period, offset=spec.offset,
        inverse=batch(capture.gray_inverse), complementary=batch(capture.complementary),
        white=batch(capture.white), black=batch(capture.black), threshold=_threshold_mode(capture),
        min_modulation=min_modulation, full_scale=EIGHT_BIT, saturation_aware=saturation_aware,
        saturation_level=level, coded_width=scan.projector.coded_width,
        # SCAN_FORMAT thresholds Gray bits against the *first* sequence's background
        background_frames=None if sequence == first else batch(capture.phase_shift[first]),
        min_gray_contrast=min_gray_contrast, order_repair=order_repair,
    )


def _gray_rule(cfg: DictConfig, restorer) -> dict:
    """``min_gray_contrast`` / ``order_repair``: as given; null = the checkpoint's decode settings
    (what its metrics were measured with) with a model, off without one (SCAN_FORMAT's plain rule)."""
    trained = dict((restorer.hparams.get("decode") or {}) if restorer is not None else {})
    contrast = cfg.min_gray_contrast if cfg.min_gray_contrast is not None else trained.get("min_gray_contrast", 0.0)
    repair = cfg.order_repair if cfg.order_repair is not None else trained.get("order_repair", False)
    return {"min_gray_contrast": float(contrast), "order_repair": bool(repair)}


def _load_restorer(ckpt: str, device: str | None, confidence_floor: float | None = None, self_ensemble: bool = False,
                   order_ensemble: bool = False, keep_reliable: float | None = 1.5):
    """The checkpoint's ``FringeRestorer`` (with ``confidence_floor`` overriding its gate); errors name the file."""
    try:
        from src.models.restorer import CheckpointError, FringeRestorer
    except ImportError as err:
        raise ReconstructError(f"ckpt={ckpt}: the restorer (src.models.restorer) is not available: {err}") from None
    try:
        restorer = FringeRestorer.from_checkpoint(ckpt, device=device, self_ensemble=self_ensemble,
                                                  order_ensemble=order_ensemble, keep_reliable=keep_reliable)
        if confidence_floor is not None:
            restorer.confidence_floor = float(confidence_floor)
        return restorer
    except CheckpointError as err:
        raise ReconstructError(f"ckpt: {err}") from None


def _restore(restorer, scan: Scan, sequence: str, frames: torch.Tensor,
             decode_phase) -> tuple[torch.Tensor, torch.Tensor]:
    """Restore ``frames (N, H, W)`` with the checkpoint -> ``(restored (N, H, W), confidence (H, W))``.

    ``decode_phase()`` gives the classic absolute phase ``(H, W)``, asked for only by
    nets trained with ``phase_input: always``.
    """
    from src.models.restorer import CheckpointError

    try:
        restorer.check_scan(sequence, frames.shape[0], scan.bit_depth)
        phase = decode_phase() if restorer.phase_input == "always" else None
        restored, confidence = restorer.restore(frames, phase)  # measures the camera period; may refuse it
    except CheckpointError as err:
        raise ReconstructError(f"ckpt: {err}") from None  # the message names the file
    return restored.float().cpu().clamp(0, 1), confidence.float().cpu()


# ----------------------------------------------------------------------------- evaluation


def _reference(scan: Scan, sequence: str, capture: Capture, cfg: DictConfig,
               level: float) -> tuple[np.ndarray, np.ndarray, str] | None:
    """``(reference mask, reference phase, kind)`` per SCAN_FORMAT "Coverage", or None."""
    truth = scan.truth
    if "phase" in truth:
        mask = np.isfinite(truth["phase"]) & truth.get("mask", np.ones_like(truth["phase"], bool))
        return mask, truth["phase"], "truth"
    if "ps12" in scan.phase_shift and sequence != "ps12":
        ref = decode_capture(capture, scan, "ps12", capture.phase_shift["ps12"],
                             min_modulation=float(cfg.reference_min_modulation), saturation_aware=False, level=level)
        phase = ref.phase[0].numpy()
        return np.isfinite(phase), phase, f"ps12 (modulation >= {cfg.reference_min_modulation} grey levels)"
    return None


def evaluate(phase: np.ndarray, made: np.ndarray, ref_mask: np.ndarray, ref_phase: np.ndarray) -> dict:
    """Coverage, accurate coverage (within 0.1 rad) and phase MAE over reference points, SCAN_FORMAT "Coverage"."""
    n_ref = int(ref_mask.sum())
    made_ref = made & ref_mask
    error = np.abs(phase[made_ref].astype(np.float64) - ref_phase[made_ref].astype(np.float64))
    accurate = int((error < ACCURATE_TOL).sum())
    return {
        "reference_points": n_ref,
        "reconstructed_reference_points": int(made_ref.sum()),
        "coverage": made_ref.sum() / n_ref if n_ref else None,
        "accurate_coverage": accurate / n_ref if n_ref else None,
        "phase_mae_rad": float(error.mean()) if error.size else None,
        "phase_error_p95_rad": float(np.percentile(error, 95)) if error.size else None,
        "points_outside_reference": int((made & ~ref_mask).sum()),
    }


# ----------------------------------------------------------------------------- pipeline


def reconstruct(cfg: DictConfig, stages: _Stages | None = None) -> Reconstruction:
    """Compute everything ``run`` writes, without writing. Raises ScanFormatError/ReconstructError."""
    stages = stages or _Stages(False)
    with stages.stage("read"):
        scan = read_scan(Path(str(_option(cfg, "scan"))))
        wants_depth = cfg.get("depth", "auto")
        if wants_depth is True and scan.calibration is None:
            raise ReconstructError(f"depth=true: {Path(str(scan.path)) / 'scan.yaml'} names no calibration, so there is no depth to "
                                   "triangulate. Calibrate the rig (python -m src.calibrate capture=DIR out=DIR), add "
                                   "`calibration: calibration.yaml` to scan.yaml, or pass depth=auto for phase only")
        restorer = None if cfg.ckpt is None else _load_restorer(str(cfg.ckpt), cfg.device, cfg.get("confidence_floor"),
                                                                       bool(cfg.get("self_ensemble", False)),
                                                                       bool(cfg.get("order_ensemble", False)),
                                                                       cfg.get("keep_reliable", 1.5))
        # with a model, default to the sequence it was trained to restore when the scan has it
        wanted = cfg.sequence
        if wanted is None and restorer is not None and restorer.sequence in scan.phase_shift:
            wanted = restorer.sequence
        sequence = _choose_sequence(scan, wanted)
        level = _saturation_level(scan, cfg.saturation_level)
        fuse = cfg.fuse_exposures
        if fuse is None:
            fuse = bool(scan.exposures) and cfg.ckpt is None
        if fuse and not scan.exposures:
            raise ReconstructError(f"fuse_exposures=true but {scan.path / 'scan.yaml'} lists no exposures")
        if fuse and cfg.ckpt is not None:
            raise ReconstructError("fuse_exposures=true and ckpt=...: choose one (the model replaces exposure fusion)")
        capture, exposure_time, exposure_info = _select_capture(scan, sequence, fuse, level)

    gray_rule = _gray_rule(cfg, restorer)
    with stages.stage("decode"):
        frames = capture.phase_shift[sequence]
        options = {"min_modulation": float(cfg.min_modulation), "saturation_aware": cfg.saturation_aware,
                   "level": level, **gray_rule}
        restored = confidence = classic = None
        if restorer is not None:
            classic = decode_capture(capture, scan, sequence, frames, **options)
            restored, confidence = _restore(restorer, scan, sequence, frames, lambda: classic.phase[0])
            frames = restored
        result = decode_capture(capture, scan, sequence, frames, **options)
        phase = result.phase[0]

    depth = points = intensity = None
    made = torch.isfinite(phase)
    with stages.stage("triangulate"):
        if scan.calibration is not None and wants_depth is not False:
            from src.structured_light.geometry import depth_map, projector_coordinate, triangulate

            xyz = triangulate(scan.calibration, projector_coordinate(phase, scan.sequences[sequence].period)[None],
                              axis=scan.projector.axis)[0]
            made = torch.isfinite(xyz).all(-1)
            depth = depth_map(xyz[None])[0].float().masked_fill(~made, float("nan")).numpy()
            points = xyz[made].float().numpy()
            intensity = result.background[0][made].float().numpy()

    made_np = made.numpy()
    phase_np = phase.float().masked_fill(~made, float("nan")).numpy()
    summary = _summary(scan, cfg, sequence, level, capture, result, made_np, exposure_info, gray_rule)
    if restorer is not None:
        summary["options"]["confidence_floor"] = restorer.confidence_floor
        summary["options"]["self_ensemble"] = restorer.self_ensemble
        summary["options"]["order_ensemble"] = restorer.order_ensemble
        summary["options"]["keep_reliable"] = restorer.keep_reliable
        summary["camera_period"] = restorer.last_period  # measured, trained, and the resampling it chose
    reference = _reference(scan, sequence, capture, cfg, level)
    if reference is not None:
        summary["evaluation"] = {"reference": reference[2], **evaluate(phase_np, made_np, reference[0], reference[1])}
        if classic is not None:
            summary["classic_evaluation"], summary["gain_over_classic"] = _compare_with_classic(
                classic, summary["evaluation"], reference, phase_np)
            # ... and against classic decoding of the scan's other sequences (the 4-step the 3-step
            # model should beat), same validity and Gray rule, so a user sees the whole trade.
            others = {}
            for name, other_frames in capture.phase_shift.items():
                if name != sequence:
                    other = decode_capture(capture, scan, name, other_frames, **options)
                    others[name] = dict(zip(("evaluation", "gain"), _compare_with_classic(other, summary["evaluation"], reference, phase_np)))
            if others:
                summary["classic_other_sequences"] = others
        if "depth" in scan.truth and depth is not None:
            ref_depth = reference[0] & made_np & np.isfinite(scan.truth["depth"])
            err = np.abs(depth[ref_depth].astype(np.float64) - scan.truth["depth"][ref_depth])
            summary["evaluation"]["depth_mae_mm"] = float(err.mean()) if err.size else None
    names = scan.sequences[sequence].files or [f"{sequence}_{i:02d}.png" for i in range(frames.shape[0])]
    return Reconstruction(
        phase=phase_np,
        modulation=result.modulation[0].float().numpy(),
        valid=made_np,
        summary=summary,
        depth=depth,
        points=points,
        intensity=intensity,
        confidence=None if confidence is None else confidence.numpy(),
        restored={} if restored is None else dict(zip(names, restored.numpy())),
        exposure_time=exposure_time,
    )


def _summary(scan: Scan, cfg: DictConfig, sequence: str, level: float, capture: Capture,
             result: DecodeResult, made: np.ndarray, exposure_info: dict, gray_rule: dict | None = None) -> dict:
    spec = scan.sequences[sequence]
    h, w = made.shape
    return {
        "scan": str(scan.path),
        "sequence": sequence,
        "steps": int(capture.phase_shift[sequence].shape[0]),
        "period": spec.period,
        "offset": spec.offset,
        "image_size": [h, w],
        "bit_depth": scan.bit_depth,
        "gray_bits": scan.bits,
        "gray_threshold": _threshold_mode(capture),
        "complementary": capture.complementary is not None,
        "calibrated": scan.calibration is not None,
        "options": {
            "min_modulation": float(cfg.min_modulation),
            "saturation_aware": bool(cfg.saturation_aware),
            "saturation_level": level,
            **(gray_rule or {}),
            "ckpt": None if cfg.ckpt is None else str(cfg.ckpt),
        },
        "exposures": exposure_info,
        "counts": {
            "pixels": h * w,
            "saturated": int(saturation_mask(capture.phase_shift[sequence], level).sum()),  # as captured
            "low_modulation": int((result.modulation[0] * EIGHT_BIT < float(cfg.min_modulation)).sum()),
            "decoded": int(result.valid[0].sum()),
            "points": int(made.sum()),
        },
    }


def _compare_with_classic(classic: DecodeResult, restored_eval: dict,
                          reference: tuple[np.ndarray, np.ndarray, str], restored_phase: np.ndarray) -> tuple[dict, dict]:
    """Classic decoding of the unrestored capture, and what the model changed against it.

    Classic points are the decoded pixels (the same validity rule as the restored
    decode); the gains are restored minus classic, so a positive coverage gain and a
    negative phase-error gain are improvements. Each method's phase MAE is over its
    own points, so a model that adds points in highlights is charged for them; the
    ``*_common_*`` entries compare both on the reference points both made.
    """
    phase = classic.phase[0].float().numpy()
    classic_eval = evaluate(phase, np.isfinite(phase), reference[0], reference[1])
    gain = {}
    for key in ("coverage", "accurate_coverage", "phase_mae_rad"):
        a, b = restored_eval.get(key), classic_eval.get(key)
        gain[key] = None if a is None or b is None else float(a) - float(b)
    common = reference[0] & np.isfinite(phase) & np.isfinite(restored_phase)
    model_mae = classic_mae = None
    if common.any():
        truth = reference[1][common].astype(np.float64)
        model_mae = float(np.abs(restored_phase[common] - truth).mean())
        classic_mae = float(np.abs(phase[common] - truth).mean())
    gain.update(common_points=int(common.sum()), phase_mae_common_model_rad=model_mae,
                phase_mae_common_classic_rad=classic_mae,
                phase_mae_common_rad=None if model_mae is None else model_mae - classic_mae)
    return classic_eval, gain


def _write(out: Path, rec: Reconstruction, bit_depth: int) -> None:
    np.save(out / "phase.npy", rec.phase.astype(np.float32))
    np.save(out / "modulation.npy", rec.modulation.astype(np.float32))
    Image.fromarray(rec.valid.astype(np.uint8) * 255).save(out / "valid.png")
    if rec.depth is not None:
        np.save(out / "depth.npy", rec.depth.astype(np.float32))
        confidence = None if rec.confidence is None else rec.confidence[rec.valid]
        write_ply(out / "points.ply", rec.points, intensity=rec.intensity, confidence=confidence)
    if rec.confidence is not None:
        np.save(out / "confidence.npy", rec.confidence.astype(np.float32))
    for name, image in rec.restored.items():
        (out / "restored" / name).parent.mkdir(parents=True, exist_ok=True)
        write_image(out / "restored" / name, image, bit_depth)
    if rec.exposure_time is not None:
        np.save(out / "exposure_time.npy", rec.exposure_time)
    (out / "summary.json").write_text(json.dumps(rec.summary, indent=2) + "\n")


def run(cfg: DictConfig) -> dict:
    """Reconstruct ``cfg.scan`` into ``cfg.out``; returns the summary. Raises on bad input, writing nothing."""
    _check_options(cfg)
    out = Path(str(_option(cfg, "out")))
    scan_dir = Path(str(_option(cfg, "scan")))
    try:
        check_output_dir(out, cfg.overwrite)
    except FileExistsError as err:
        raise ReconstructError(str(err)) from None
    if out.resolve() == scan_dir.resolve():
        raise ReconstructError(f"out={out}: must not be the scan folder")
    with _Stages(_progress_enabled(cfg.progress)) as stages:
        rec = reconstruct(cfg, stages)
        with stages.stage("write"):
            rec.summary["seconds"] = dict(stages.seconds)  # the write stage itself is not in the file
            try:
                with atomic_directory(out, overwrite=cfg.overwrite) as tmp:
                    _write(tmp, rec, int(rec.summary["bit_depth"]))
            except FileExistsError as err:
                raise ReconstructError(str(err)) from None
    return rec.summary


@hydra.main(version_base="1.3", config_path="../conf", config_name="reconstruct")
def main(cfg: DictConfig) -> None:
    """Hydra entry point: a one-line message and exit code 2 on bad input."""
    try:
        summary = run(cfg)
    except (ScanFormatError, ReconstructError) as err:
        print(f"reconstruct: error: {err}", file=sys.stderr)
        sys.exit(2)
    counts = summary["counts"]
    line = f"reconstruct: {counts['points']}/{counts['pixels']} points -> {cfg.out}"
    if "evaluation" in summary and summary["evaluation"]["coverage"] is not None:
        ev = summary["evaluation"]
        line += (f" (coverage {ev['coverage']:.3f}, accurate {ev['accurate_coverage']:.3f}, "
                 f"phase MAE {ev['phase_mae_rad']:.4f} rad vs {ev['reference']})")
    print(line)


if __name__ == "__main__":
    main()
