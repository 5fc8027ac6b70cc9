"""Reconstruct one scan: decode, optional restoration, triangulation, evaluation and the output files.

The library behind ``python -m src.reconstruct`` (options: docs/reconstruct.md):
``reconstruct(cfg)`` computes a ``Reconstruction`` from a scan folder without
writing anything, ``write_reconstruction(folder, rec)`` writes its files. Decoding
follows ``cfg.decode`` (a ``DecodeOptions``, conf/decode/); coverage and accuracy are
``src.models.functional``'s (docs/scan_format.md "Coverage and accuracy": a reference
point is accurate when its phase is within 0.1 rad of the reference, inclusive).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Mapping
from typing import Any, Iterator

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from PIL import Image

from src.models.functional import accurate_coverage, coverage, phase_aae
from src.simulate.config import ConfigError as KeyCheckError, build_dataclass
from src.structured_light.decode import (
    DecodeOptions,
    DecodeResult,
    decode_sequence,
    saturation_mask,
)
from src.structured_light.exposure import fuse_exposures
from src.structured_light.phase_refine import PhaseRefineOptions
from src.structured_light.io import (
    Capture,
    Scan,
    read_scan,
    write_image,
    write_ply,
)
from src.utils.config import ConfigError, load_group_config
from src.utils.numbers import is_number
from src.utils.output_dirs import marker_fields

from .do_no_harm import NoiseBound, kept_modulation, refine_kept_phase
from .period_scale import CLIPPED_SHARE
from .restorer import CheckpointError, FringeRestorer, ScanPeriodError

CONFIG_DIR = Path(__file__).resolve().parents[2] / "conf"
STAGES = ("read", "decode", "triangulate", "write")
TOOL = "reconstruct"
MARKER = "summary.json"  # holds marker_fields(TOOL): overwrite=true recognises a previous output by it


class ReconstructError(ValueError):
    """A bad option or an input the reconstruction cannot use; the message says which."""


class ScanPeriodRefused(ReconstructError):
    """The checkpoint cannot serve the scan: its camera fringe period cannot be measured or brought into
    the trained range (``restorer.ScanPeriodError``); the message names the checkpoint and both periods.
    ``size``: the scan's ``(H, W)``, camera pixels."""

    def __init__(self, message: str, size: tuple[int, int]) -> None:
        super().__init__(message)
        self.size = size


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


GROUPS = ("decode", "refine")  # conf/ groups reconstruct composes


def load_config(**overrides: Any) -> DictConfig:
    """conf/reconstruct.yaml (without the hydra block) merged with ``overrides``: the options
    ``reconstruct`` takes, at ``python -m src.reconstruct``'s defaults unless overridden.

    ``decode`` and ``refine`` compose like Hydra's groups: a name (``decode="strict"``,
    ``refine="none"``) picks a ``conf/<group>/`` option, a mapping overrides fields of the default one.
    """
    cfg = OmegaConf.load(CONFIG_DIR / "reconstruct.yaml")
    cfg.pop("hydra", None)
    groups = {k: v for entry in cfg.pop("defaults", []) if not isinstance(entry, str) for k, v in entry.items()}
    for group in GROUPS:
        chosen = overrides.pop(group, None)
        try:
            cfg[group] = load_group_config(CONFIG_DIR, group, chosen if isinstance(chosen, str) else groups[group])
        except ConfigError as err:
            raise ReconstructError(str(err)) from None
        if chosen is not None and not isinstance(chosen, str):
            overrides[group] = chosen
    return OmegaConf.merge(cfg, OmegaConf.create(overrides))


def refine_options(cfg: DictConfig) -> PhaseRefineOptions | None:
    """``cfg.refine`` as ``PhaseRefineOptions`` (None: off); ``ReconstructError`` naming the key."""
    value = cfg.get("refine")
    try:
        return PhaseRefineOptions.from_config(OmegaConf.to_container(value) if OmegaConf.is_config(value) else value)
    except (TypeError, ValueError) as err:
        raise ReconstructError(str(err)) from None


def option(cfg: DictConfig, key: str) -> Any:
    """``cfg[key]``; a ``ReconstructError`` naming the key when it is still ``???``."""
    if OmegaConf.is_missing(cfg, key):
        raise ReconstructError(f"{key}=... is required (python -m src.reconstruct scan=DIR out=DIR)")
    return cfg[key]


def _choose_sequence(scan: Scan, name: str | None) -> str:
    if name is None:
        return "ps4" if "ps4" in scan.phase_shift else next(iter(scan.phase_shift))
    if name not in scan.phase_shift:
        raise ReconstructError(f"sequence={name}: not in {scan.path / 'scan.yaml'} (has {sorted(scan.phase_shift)})")
    return name


# ----------------------------------------------------------------------------- progress


class Stages:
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

    def __enter__(self) -> "Stages":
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


def progress_enabled(setting: Any) -> bool:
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
    """docs/scan_format.md order: inverse images, else (white + black) / 2, else the background A."""
    if capture.gray_inverse is not None:
        return "inverse"
    if capture.white is not None and capture.black is not None:
        return "white_black"
    return "background"


def decode_capture(capture: Capture, scan: Scan, sequence: str, frames: torch.Tensor,
                   options: DecodeOptions) -> DecodeResult:
    """Decode ``frames (N, H, W)`` of ``sequence`` with the capture's Gray code -> ``(1, H, W)`` maps."""
    spec = scan.sequences[sequence]
    first = next(iter(scan.phase_shift))
    batch = lambda t: None if t is None else t.unsqueeze(0)  # noqa: E731
    return decode_sequence(
        batch(frames), batch(capture.gray), period=spec.period, offset=spec.offset,
        inverse=batch(capture.gray_inverse), complementary=batch(capture.complementary),
        white=batch(capture.white), black=batch(capture.black), coded_width=scan.projector.coded_width,
        # docs/scan_format.md thresholds Gray bits against the *first* sequence's background
        background_frames=None if sequence == first else batch(capture.phase_shift[first]),
        options=options,
    )


def _refine(cfg: DictConfig, restorer, captured: torch.Tensor, phase: torch.Tensor, options: DecodeOptions,
            model_phase=None) -> tuple[torch.Tensor, tuple[PhaseRefineOptions, dict] | None]:
    """``phase (H, W)`` after ``cfg.refine`` on the pixels whose phase is the capture's own
    (``do_no_harm.refine_kept_phase``): unclipped, modulation >= the decode's ``min_modulation`` and, with a
    model, >= its ``keep_reliable`` (which keeps their captured frames). With a model whose output reaches
    those pixels (``keep_reliable=null`` or ``harm_bound``) nothing is refined: their phase is not the capture's.
    ``model_phase()``: the phase ``(H, W)`` of the net's own output, the agreement rule's second estimate
    (asked for only when ``refine.agree_gap`` is set)."""
    refine = refine_options(cfg)
    if refine is None:
        return phase, None
    floor = kept_modulation(options.min_modulation, restorer is not None, getattr(restorer, "keep_reliable", None),
                            getattr(restorer, "harm_bound", None) is not None)
    if floor is None:
        return phase, (refine, {"refined": 0, "noise_scale": None, "harmonic_error": None,
                                "skipped": "the model's output reaches every pixel"})
    other = model_phase() if model_phase is not None and refine.agree_gap is not None else None
    out = refine_kept_phase(phase, captured, floor, refine, options.saturation_level, options.full_scale, other)
    harmonic = None if out.harmonic is None else {
        "steps": int(captured.shape[0]), "sin": out.harmonic[0], "cos": out.harmonic[1],
        "amplitude_rad": math.hypot(*out.harmonic)}
    return out.phase, (refine, {"refined": int(out.refined.sum()), "agreed": int(out.agreed.sum()),
                                "noise_scale": out.noise_scale, "harmonic_error": harmonic})


def _decode_options(cfg: DictConfig, restorer, level: float) -> DecodeOptions:
    """``cfg.decode`` at the scan's saturation ``level``; with a model and ``ckpt_gray_rule``, its
    Gray rule is the checkpoint's (what its metrics were measured with)."""
    options = DecodeOptions.from_config(cfg.decode, "decode").replace(saturation_level=level)
    if restorer is not None and cfg.ckpt_gray_rule:
        trained = DecodeOptions.from_config(restorer.hparams.get("decode"), f"{cfg.ckpt}: decode")
        options = options.replace(min_gray_contrast=trained.min_gray_contrast, order_repair=trained.order_repair)
    return options


def harm_bound(cfg: DictConfig) -> NoiseBound | None:
    """``NoiseBound`` of the ``harm_bound`` option (null: reliable pixels keep their captured frames);
    ``ValueError`` naming the key for anything else than null or a mapping of its fields."""
    value = cfg.get("harm_bound")
    if value is None:
        return None
    if not isinstance(value, Mapping) and not OmegaConf.is_dict(value):
        raise ValueError(f"harm_bound: expected null or a mapping of {sorted(NoiseBound.__dataclass_fields__)}, "
                         f"got {value!r}")
    data = dict(OmegaConf.to_container(value) if OmegaConf.is_dict(value) else value)
    try:  # the config builder's key and type checks, then NoiseBound's ranges
        return build_dataclass(NoiseBound, data, "harm_bound")
    except KeyCheckError:
        raise  # names harm_bound.<key> already
    except ValueError as err:
        raise ValueError(f"harm_bound: {err}") from None


def clipped_share(cfg: DictConfig) -> float | None:
    """``cfg.clipped_share``: null, or the share in [0, 1) of a shrunk sample's footprint above which it is
    clipped (``period_scale.shrink_frames``); ``ReconstructError`` naming the key for anything else."""
    value = cfg.get("clipped_share", CLIPPED_SHARE)
    if value is None:
        return None
    if not is_number(value) or not 0.0 <= float(value) < 1.0:
        raise ReconstructError(f"clipped_share: expected null or a share in [0, 1), got {value!r}")
    return float(value)


def shrink_period(cfg: DictConfig) -> float | None:
    """``cfg.shrink_period``: null, or a camera period > 0 px (checked against the trained range once the
    checkpoint is read); ``ReconstructError`` naming the key for anything else."""
    value = cfg.get("shrink_period")
    if value is None:
        return None
    if not is_number(value) or not math.isfinite(float(value)) or float(value) <= 0:
        raise ReconstructError(f"shrink_period: expected null or a camera period > 0 px, got {value!r}")
    return float(value)


def _load_restorer(ckpt: str, device: str | None, confidence_floor: float | None = None, self_ensemble: bool = False,
                   order_ensemble: bool = False, keep_reliable: float | None = 1.5, keep_fittable: bool = False,
                   bound: NoiseBound | None = None, shrink_clipped_share: float | None = CLIPPED_SHARE,
                   shrink_to: float | None = None):
    """The checkpoint's ``FringeRestorer`` (with ``confidence_floor`` overriding its gate, and the
    ``clipped_share`` and period ``shrink_to`` of its shrink to the trained period); errors name the file."""
    try:
        restorer = FringeRestorer.from_checkpoint(ckpt, device=device, self_ensemble=self_ensemble,
                                                  order_ensemble=order_ensemble, keep_reliable=keep_reliable,
                                                  keep_fittable=keep_fittable, harm_bound=bound)
        if confidence_floor is not None:
            restorer.confidence_floor = float(confidence_floor)
        restorer.clipped_share = shrink_clipped_share
        if shrink_to is not None and not restorer.camera_period.contains(shrink_to):
            raise ReconstructError(f"shrink_period={shrink_to:g}: expected a camera period inside the range "
                                   f"{ckpt} was trained on, {restorer.camera_period}")
        restorer.shrink_period = shrink_to
        return restorer
    except CheckpointError as err:
        raise ReconstructError(f"ckpt: {err}") from None


def _restore(restorer, scan: Scan, sequence: str, frames: torch.Tensor,
             decode_phase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Restore ``frames (N, H, W)`` with the checkpoint -> ``(restored (N, H, W), confidence (H, W),
    the net's own output (N, H, W))``.

    ``decode_phase()`` gives the classic absolute phase ``(H, W)``, asked for only by
    nets trained with ``phase_input: always``.
    """
    try:
        restorer.check_scan(sequence, frames.shape[0], scan.bit_depth)
        phase = decode_phase() if restorer.phase_input == "always" else None
        out = restorer.restore_with_model(frames, phase)  # measures the camera period; may refuse it
    except ScanPeriodError as err:
        raise ScanPeriodRefused(f"ckpt: {err}", tuple(frames.shape[-2:])) from None
    except CheckpointError as err:
        raise ReconstructError(f"ckpt: {err}") from None  # the message names the file
    return out.frames.float().cpu().clamp(0, 1), out.confidence.float().cpu(), out.model.float().cpu()


# ----------------------------------------------------------------------------- evaluation


def _reference(scan: Scan, sequence: str, capture: Capture, cfg: DictConfig,
               level: float) -> tuple[np.ndarray, np.ndarray, str] | None:
    """``(reference mask, reference phase, kind)`` per docs/scan_format.md "Coverage and accuracy", or None."""
    truth = scan.truth
    if "phase" in truth:
        mask = np.isfinite(truth["phase"]) & truth.get("mask", np.ones_like(truth["phase"], bool))
        return mask, truth["phase"], "truth"
    if "ps12" in scan.phase_shift and sequence != "ps12":
        strict = DecodeOptions.from_config(cfg.decode, "decode").replace(
            min_modulation=float(cfg.reference_min_modulation), saturation_level=level, saturated="drop",
            min_gray_contrast=0.0, order_repair=False)
        ref = decode_capture(capture, scan, "ps12", capture.phase_shift["ps12"], strict)
        phase = ref.phase[0].numpy()
        return np.isfinite(phase), phase, f"ps12 (modulation >= {cfg.reference_min_modulation} grey levels)"
    return None


def evaluate(phase: np.ndarray, made: np.ndarray, ref_mask: np.ndarray, ref_phase: np.ndarray) -> dict:
    """Coverage, accurate coverage (within 0.1 rad, inclusive) and phase MAE over reference points
    (``src.models.functional``, docs/scan_format.md)."""
    n_ref = int(ref_mask.sum())
    made_ref = made & ref_mask
    error = np.abs(phase[made_ref].astype(np.float64) - ref_phase[made_ref].astype(np.float64))
    points = torch.from_numpy(np.where(made, phase, np.nan))[None]
    reference, mask = torch.from_numpy(ref_phase)[None], torch.from_numpy(ref_mask)[None]
    return {
        "reference_points": n_ref,
        "reconstructed_reference_points": int(made_ref.sum()),
        "coverage": float(coverage(points, reference, mask)) if n_ref else None,
        "accurate_coverage": float(accurate_coverage(points, reference, mask)) if n_ref else None,
        "phase_mae_rad": float(phase_aae(points, reference, mask)) if error.size else None,
        "phase_error_p95_rad": float(np.percentile(error, 95)) if error.size else None,
        "points_outside_reference": int((made & ~ref_mask).sum()),
    }


# ----------------------------------------------------------------------------- pipeline


def reconstruct(cfg: DictConfig, stages: Stages | None = None) -> Reconstruction:
    """Compute everything ``run`` writes, without writing. Raises ScanFormatError/ReconstructError."""
    stages = stages or Stages(False)
    with stages.stage("read"):
        scan = read_scan(Path(str(option(cfg, "scan"))))
        wants_depth = cfg.get("depth", "auto")
        if wants_depth is True and scan.calibration is None:
            raise ReconstructError(f"depth=true: {Path(str(scan.path)) / 'scan.yaml'} names no calibration, so there is no depth to "
                                   "triangulate. Calibrate the rig (python -m src.calibrate capture=DIR out=DIR), add "
                                   "`calibration: calibration.yaml` to scan.yaml, or pass depth=auto for phase only")
        restorer = None if cfg.ckpt is None else _load_restorer(str(cfg.ckpt), cfg.device, cfg.get("confidence_floor"),
                                                                       bool(cfg.get("self_ensemble", False)),
                                                                       bool(cfg.get("order_ensemble", False)),
                                                                       cfg.get("keep_reliable", 1.5),
                                                                       cfg.decode.get("saturated") == "fit",
                                                                       harm_bound(cfg), clipped_share(cfg),
                                                                       shrink_period(cfg))
        # with a model, default to the sequence it was trained to restore when the scan has it
        wanted = cfg.sequence
        if wanted is None and restorer is not None and restorer.sequence in scan.phase_shift:
            wanted = restorer.sequence
        sequence = _choose_sequence(scan, wanted)
        level = _saturation_level(scan, cfg.decode.saturation_level)
        fuse = cfg.fuse_exposures
        if fuse is None:
            fuse = bool(scan.exposures) and cfg.ckpt is None
        if fuse and not scan.exposures:
            raise ReconstructError(f"fuse_exposures=true but {scan.path / 'scan.yaml'} lists no exposures")
        if fuse and cfg.ckpt is not None:
            raise ReconstructError("fuse_exposures=true and ckpt=...: choose one (the model replaces exposure fusion)")
        capture, exposure_time, exposure_info = _select_capture(scan, sequence, fuse, level)

    options = _decode_options(cfg, restorer, level)
    with stages.stage("decode"):
        frames = capture.phase_shift[sequence]
        restored = confidence = classic = model_phase = None
        if restorer is not None:
            classic = decode_capture(capture, scan, sequence, frames, options)
            restored, confidence, model = _restore(restorer, scan, sequence, frames, lambda: classic.phase[0])
            frames = restored
            model_phase = lambda: decode_capture(capture, scan, sequence, model, options).phase[0]  # noqa: E731
        result = decode_capture(capture, scan, sequence, frames, options)
        phase, refinement = _refine(cfg, restorer, capture.phase_shift[sequence], result.phase[0], options,
                                    model_phase)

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
    summary = _summary(scan, cfg, sequence, options, capture, result, made_np, exposure_info)
    summary["options"]["refine"] = None if refinement is None else refinement[0].to_dict()
    if refinement is not None:
        summary["refine"] = refinement[1]
    if restorer is not None:
        summary["options"]["confidence_floor"] = restorer.confidence_floor
        summary["options"]["self_ensemble"] = restorer.self_ensemble
        summary["options"]["order_ensemble"] = restorer.order_ensemble
        summary["options"]["keep_reliable"] = restorer.keep_reliable
        summary["options"]["keep_fittable"] = restorer.keep_fittable
        summary["options"]["harm_bound"] = None if restorer.harm_bound is None else dataclasses.asdict(restorer.harm_bound)
        summary["options"]["clipped_share"] = restorer.clipped_share
        summary["options"]["shrink_period"] = restorer.shrink_period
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
                    other = decode_capture(capture, scan, name, other_frames, options)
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


def _summary(scan: Scan, cfg: DictConfig, sequence: str, options: DecodeOptions, capture: Capture,
             result: DecodeResult, made: np.ndarray, exposure_info: dict) -> dict:
    spec = scan.sequences[sequence]
    h, w = made.shape
    return {
        **marker_fields(TOOL),
        "scan": str(scan.path),
        "sequence": sequence,
        "steps": int(capture.phase_shift[sequence].shape[0]),
        "period": spec.period,
        "offset": spec.offset,
        "image_size": [h, w],
        "bit_depth": scan.bit_depth,
        "gray_bits": scan.bits,
        "gray_threshold": _threshold_mode(capture) if options.threshold == "auto" else options.threshold,
        "complementary": capture.complementary is not None,
        "calibrated": scan.calibration is not None,
        "options": {
            **options.to_dict(),
            "ckpt": None if cfg.ckpt is None else str(cfg.ckpt),
        },
        "exposures": exposure_info,
        "counts": {
            "pixels": h * w,
            "saturated": int(saturation_mask(capture.phase_shift[sequence], options.saturation_level).sum()),  # as captured
            "low_modulation": int((result.modulation[0] * options.full_scale < options.min_modulation).sum()),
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


def write_reconstruction(out: Path, rec: Reconstruction, bit_depth: int) -> None:
    """Write ``rec``'s files into the folder ``out`` (docs/reconstruct.md); ``summary.json``
    carries ``marker_fields(TOOL)``, by which ``overwrite=true`` recognises the folder."""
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
    (out / MARKER).write_text(json.dumps(rec.summary, indent=2) + "\n")
