"""Decode one scan folder into phase, validity, depth and a point cloud.

    python -m src.reconstruct scan=DIR out=DIR [sequence=ps4] [decode=strict] [decode.min_modulation=1.5]
        [fuse_exposures=false] [ckpt=PATH] [overwrite=true]

Parses and checks the options, then calls the library
(:mod:`src.models.reconstruction`): the scan is read strictly, optionally fused
over its exposures or restored with a checkpoint, decoded, triangulated when
calibrated, and written through a temporary folder renamed to ``out`` at the
end (:mod:`src.utils.output_dirs`). Bad input: a one-line message, exit code 2,
nothing written. Options, outputs and ``summary.json``: docs/reconstruct.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from src.models.reconstruction import (
    MARKER,
    TOOL,
    ReconstructError,
    harm_bound,
    Stages,
    load_config,
    option,
    progress_enabled,
    reconstruct,
    refine_options,
    write_reconstruction,
)
from src.structured_light.decode import DecodeOptions
from src.structured_light.io import ScanFormatError
from src.utils.cli import fail, run_hydra_cli
from src.utils.numbers import is_number
from src.utils.output_dirs import OutputPathError, check_output_dir, output_directory

def _check_options(cfg: DictConfig) -> None:
    known = set(load_config())
    unknown = sorted(set(cfg) - known)
    if unknown:
        raise ReconstructError(f"unknown option(s) {unknown}; known: {sorted(known)}")
    try:
        DecodeOptions.from_config(cfg.decode, "decode")
    except (TypeError, ValueError) as err:
        raise ReconstructError(str(err)) from None
    refine_options(cfg)  # names refine.<key>
    if cfg.get("depth", "auto") not in ("auto", True, False):
        raise ReconstructError(f"depth: expected auto, true or false, got {cfg.depth!r}")
    for key in ("ckpt_gray_rule", "overwrite"):
        if not isinstance(cfg[key], bool):
            raise ReconstructError(f"{key}: expected true or false, got {cfg[key]!r}")
    if cfg.fuse_exposures not in (None, True, False):
        raise ReconstructError(f"fuse_exposures: expected true, false or null, got {cfg.fuse_exposures!r}")
    keep = cfg.get("keep_reliable")
    if keep is not None and (not is_number(keep) or not math.isfinite(keep) or keep < 0):
        raise ReconstructError(f"keep_reliable: expected a grey level >= 0 or null (off), got {keep!r}")
    try:
        harm_bound(cfg)
    except ValueError as err:
        raise ReconstructError(str(err)) from None
    if cfg.progress not in ("auto", True, False):
        raise ReconstructError(f"progress: expected auto, true or false, got {cfg.progress!r}")
    for key in ("self_ensemble", "order_ensemble"):
        if not isinstance(cfg[key], bool):
            raise ReconstructError(f"{key}: expected true or false, got {cfg[key]!r}")
    for key in ("scan", "out"):
        if not OmegaConf.is_missing(cfg, key) and not isinstance(cfg[key], str):
            raise ReconstructError(f"{key}: expected a folder path, got {cfg[key]!r}")
    for key in ("sequence", "ckpt", "device"):
        if cfg[key] is not None and not isinstance(cfg[key], str):
            raise ReconstructError(f"{key}: expected a name or null, got {cfg[key]!r}")
    if cfg.fuse_exposures is True and cfg.ckpt is not None:
        raise ReconstructError("fuse_exposures=true and ckpt=...: choose one (the model replaces exposure fusion)")
    ref = cfg.reference_min_modulation
    if not is_number(ref) or not math.isfinite(ref) or ref < 0:
        raise ReconstructError(f"reference_min_modulation: expected a grey level >= 0, got {ref!r}")
    floor = cfg.confidence_floor
    if floor is not None and (not is_number(floor) or not 0 <= floor < 1):
        raise ReconstructError(f"confidence_floor must be in [0, 1) (a share of the ideal amplitude) or null, "
                               f"got {floor!r}")


def run(cfg: DictConfig) -> dict:
    """Reconstruct ``cfg.scan`` into ``cfg.out``; returns the summary. Raises on bad input, writing nothing."""
    _check_options(cfg)
    out = Path(str(option(cfg, "out")))
    inputs = [str(option(cfg, "scan")), cfg.ckpt]
    try:
        check_output_dir(out, TOOL, MARKER, inputs, cfg.overwrite)
        with Stages(progress_enabled(cfg.progress)) as stages:
            rec = reconstruct(cfg, stages)
            with stages.stage("write"):
                rec.summary["seconds"] = dict(stages.seconds)  # the write stage itself is not in the file
                with output_directory(out, TOOL, MARKER, inputs, overwrite=cfg.overwrite) as tmp:
                    write_reconstruction(tmp, rec, int(rec.summary["bit_depth"]))
    except OutputPathError as err:
        raise ReconstructError(str(err)) from None
    return rec.summary


@hydra.main(version_base="1.3", config_path="../conf", config_name="reconstruct")
def main(cfg: DictConfig) -> None:
    """Hydra entry point: a one-line message and exit code 2 on bad input."""
    try:
        summary = run(cfg)
    except (ScanFormatError, ReconstructError) as err:
        fail(TOOL, err)
    counts = summary["counts"]
    line = f"reconstruct: {counts['points']}/{counts['pixels']} points -> {cfg.out}"
    if "evaluation" in summary and summary["evaluation"]["coverage"] is not None:
        ev = summary["evaluation"]
        line += (f" (coverage {ev['coverage']:.3f}, accurate {ev['accurate_coverage']:.3f}, "
                 f"phase MAE {ev['phase_mae_rad']:.4f} rad vs {ev['reference']})")
    print(line)


if __name__ == "__main__":
    run_hydra_cli(TOOL, "reconstruct", main)
