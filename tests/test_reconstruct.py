"""`python -m src.reconstruct` end to end, its refusals, and multi-exposure fusion."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from plyfile import PlyData

from src.reconstruct import ReconstructError, load_config, run
from src.structured_light.example import render_example
from src.structured_light.exposure import select_exposure
from src.structured_light.io import PhaseShiftSpec, ScanFormatError, write_scan
from src.structured_light.patterns import phase_shift_intensity
from tests.test_io import BAD_SCANS, ramp_scan

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "data" / "examples" / "shiny_bump"
EXAMPLE_HDR = REPO / "data" / "examples" / "shiny_bump_hdr"


def reconstruct(scan: Path, out: Path, **options) -> dict:
    return run(load_config(scan=str(scan), out=str(out), **options))


@pytest.fixture(scope="module")
def example_result(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("example") / "out"
    return out, reconstruct(EXAMPLE, out, decode="strict")


def test_example_scan_end_to_end(example_result) -> None:
    out, summary = example_result
    assert sorted(p.name for p in out.iterdir()) == [
        "depth.npy", "modulation.npy", "phase.npy", "points.ply", "summary.json", "valid.png"]
    assert json.loads((out / "summary.json").read_text()) == summary
    assert summary["sequence"] == "ps4" and summary["gray_threshold"] == "inverse" and summary["complementary"]
    ev = summary["evaluation"]
    # The highlights saturate ~9 % of the board: ps4 loses them, everything else is within noise.
    assert 0.80 < ev["coverage"] < 0.92, ev
    assert ev["coverage"] - ev["accurate_coverage"] < 0.01, ev
    assert ev["phase_mae_rad"] < 0.02 and ev["depth_mae_mm"] < 0.1, ev

    phase, valid = np.load(out / "phase.npy"), np.asarray(Image.open(out / "valid.png")) == 255
    depth = np.load(out / "depth.npy")
    assert phase.dtype == np.float32 and phase.shape == (256, 320)
    assert (np.isfinite(phase) == valid).all() and (np.isfinite(depth) == valid).all()
    assert valid.sum() == summary["counts"]["points"]
    truth_depth = np.load(EXAMPLE / "truth_depth.npy")
    error = np.abs(depth - truth_depth)[valid & np.isfinite(truth_depth)]
    # mm; the few outliers are B ~ 1.5-3 grey-level pixels on the bump's dark side
    assert np.percentile(error, 99) < 0.5 and (error > 2).mean() < 0.002

    vertex = PlyData.read(str(out / "points.ply"))["vertex"]
    assert vertex.count == summary["counts"]["points"]
    assert [p.name for p in vertex.properties] == ["x", "y", "z", "intensity"]
    np.testing.assert_allclose(vertex["z"], depth[valid], rtol=1e-6)


def test_example_lost_points_are_the_saturated_ones(example_result) -> None:
    out, summary = example_result
    valid = np.asarray(Image.open(out / "valid.png")) == 255
    truth = np.load(EXAMPLE / "truth_phase.npy")
    frames = np.stack([np.asarray(Image.open(EXAMPLE / f"ps4_{i:02d}.png")) for i in range(4)])
    saturated = frames.max(0) >= 254
    lost = np.isfinite(truth) & ~valid
    assert lost.sum() > 0.08 * np.isfinite(truth).sum()
    assert (lost & saturated).sum() > 0.95 * lost.sum()
    assert summary["counts"]["saturated"] == saturated.sum()


def test_saturation_aware_default_and_ps3_on_the_example(example_result, tmp_path: Path) -> None:
    plain = example_result[1]["evaluation"]
    default = reconstruct(EXAMPLE, tmp_path / "aware")
    assert default["options"]["saturated"] == "fit" and example_result[1]["options"]["saturated"] == "drop"
    aware = default["evaluation"]
    assert aware["accurate_coverage"] > plain["accurate_coverage"] + 0.05, (aware, plain)
    ps3 = reconstruct(EXAMPLE, tmp_path / "ps3", sequence="ps3", decode="strict")
    assert ps3["steps"] == 3 and 0.80 < ps3["evaluation"]["coverage"] < 0.92


def test_exposure_fusion_recovers_the_highlights(tmp_path: Path) -> None:
    # The plain rule, where a single exposure loses every clipped pixel.
    fused = reconstruct(EXAMPLE_HDR, tmp_path / "fused", decode="strict")
    single = reconstruct(EXAMPLE_HDR, tmp_path / "single", fuse_exposures=False, decode="strict")
    assert fused["exposures"]["fused"] and not single["exposures"]["fused"]
    assert fused["evaluation"]["accurate_coverage"] > 0.98
    assert fused["evaluation"]["accurate_coverage"] > single["evaluation"]["accurate_coverage"] + 0.08
    assert fused["evaluation"]["phase_mae_rad"] < 0.02
    times = np.load(tmp_path / "fused" / "exposure_time.npy")
    assert sorted(np.unique(times).tolist()) == [0.25, 1.0]
    assert fused["exposures"]["pixels"] == {"1": int((times == 1).sum()), "0.25": int((times == 0.25).sum())}
    frames = np.stack([np.asarray(Image.open(EXAMPLE_HDR / f"ps4_{i:02d}.png")) for i in range(4)])
    np.testing.assert_array_equal(times == 0.25, frames.max(0) >= 254)  # only where the long one saturates
    assert not (tmp_path / "single" / "exposure_time.npy").exists()


def test_select_exposure_takes_the_brightest_unsaturated() -> None:
    level = 254 / 255
    # pixel 0: all fine -> longest (index 1, time 2); pixel 1: longest saturated -> time 1;
    # pixel 2: all saturated -> shortest (index 2, time 0.5)
    frames = torch.tensor([[[[0.5, 1.0, 1.0]]], [[[0.6, 1.0, 1.0]]], [[[0.2, 0.3, 1.0]]]]).expand(3, 3, 1, 3)
    frames = frames.clone()
    frames[0, :, 0, 1] = 0.9  # time 1 is unsaturated at pixel 1
    chosen = select_exposure(frames, [1.0, 2.0, 0.5], level)
    assert chosen.tolist() == [[1, 0, 2]]


def test_offset_minus_pi_decodes_like_its_offset_zero_twin(tmp_path: Path) -> None:
    # Noise-free twins: for 4 steps a -pi offset only permutes the frames, so the plain decode is
    # identical; for 3 steps the frames differ, only quantisation and saturation differ.
    results = {}
    for name, offset in (("zero", 0.0), ("minus_pi", -math.pi)):
        write_scan(tmp_path / name, render_example(96, 80, sequences=("ps4", "ps3"), offset=offset, noise=0.0))
        for sequence in ("ps4", "ps3"):
            out = tmp_path / f"{name}_{sequence}"
            summary = reconstruct(tmp_path / name, out, sequence=sequence, decode="strict")
            assert summary["offset"] == offset
            results[name, sequence] = summary["evaluation"], np.load(out / "phase.npy")
    np.testing.assert_array_equal(results["zero", "ps4"][1], results["minus_pi", "ps4"][1])
    assert results["zero", "ps4"][0]["accurate_coverage"] > 0.8
    (ev0, phase0), (ev1, phase1) = results["zero", "ps3"], results["minus_pi", "ps3"]
    assert abs(ev0["accurate_coverage"] - ev1["accurate_coverage"]) < 0.005 and ev1["accurate_coverage"] > 0.8
    assert abs(ev0["phase_mae_rad"] - ev1["phase_mae_rad"]) < 0.001
    both = np.isfinite(phase0) & np.isfinite(phase1)
    assert np.median(np.abs(phase0 - phase1)[both]) < 1e-3


def test_background_threshold_uses_the_first_sequence(tmp_path: Path) -> None:
    scan = ramp_scan()
    scan.gray_inverse = scan.white = scan.black = None
    # ps3 (listed second) gets a background of 0.72, above the Gray code's white stripes (0.7):
    # thresholding against its own background would read every bit as 0.
    scan.phase_shift["ps3"] = 0.62 + (scan.phase_shift["ps3"] - 0.1) / 0.6 * 0.2
    write_scan(tmp_path / "scan", scan)
    for sequence in ("ps3", "ps4"):  # ps4 is listed first
        summary = reconstruct(tmp_path / "scan", tmp_path / sequence, sequence=sequence)
        assert summary["gray_threshold"] == "background" and summary["calibrated"] is False
        assert summary["evaluation"]["accurate_coverage"] == 1.0
    assert not (tmp_path / "ps3" / "points.ply").exists() and not (tmp_path / "ps3" / "depth.npy").exists()


def test_ps12_is_the_reference_without_truth(tmp_path: Path) -> None:
    scan = ramp_scan()
    scan.truth = {}
    x = (torch.arange(40, dtype=torch.float64) * 4 + 0.5 + 0.05 * torch.arange(24, dtype=torch.float64)[:, None])
    scan.phase_shift["ps12"] = (0.1 + 0.6 * phase_shift_intensity(x, 12, 10)).float()
    scan.sequences["ps12"] = PhaseShiftSpec(period=10)
    write_scan(tmp_path / "scan", scan)
    ev = reconstruct(tmp_path / "scan", tmp_path / "out")["evaluation"]
    assert ev["reference"].startswith("ps12") and ev["reference_points"] == 24 * 40
    assert ev["accurate_coverage"] == 1.0 and ev["phase_mae_rad"] < 0.01


def test_refuses_non_empty_out_and_overwrite_swaps(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old result")
    with pytest.raises(ReconstructError, match="not empty"):
        reconstruct(EXAMPLE_HDR, out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    # overwrite replaces only a previous reconstruct output (its summary.json says so), never other data
    with pytest.raises(ReconstructError, match="replaces only a previous reconstruct output"):
        reconstruct(EXAMPLE_HDR, out, overwrite=True)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    (out / "keep.txt").unlink()
    reconstruct(EXAMPLE_HDR, out)
    (out / "extra.txt").write_text("written into a previous result")
    reconstruct(EXAMPLE_HDR, out, overwrite=True)
    assert (out / "summary.json").is_file() and not (out / "extra.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temp or old folder left
    empty = tmp_path / "empty"
    empty.mkdir()
    reconstruct(EXAMPLE_HDR, empty)  # an empty folder is fine
    assert (empty / "phase.npy").is_file()


@pytest.mark.parametrize("case", ["colour image", "too few gray bits", "truncated image", "steps < 3",
                                  "file count != steps", "unknown format version", "no scan.yaml"])
def test_bad_input_writes_nothing(tmp_path: Path, case: str) -> None:
    write_scan(tmp_path / "scan", ramp_scan())
    corrupt, message = BAD_SCANS[case]
    corrupt(tmp_path / "scan")
    with pytest.raises(ScanFormatError, match=message):
        reconstruct(tmp_path / "scan", tmp_path / "results" / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan"]


def test_evaluation_counts_a_point_at_the_tolerance_as_accurate() -> None:
    from src.models.reconstruction import evaluate

    at_tolerance = np.array([[0.0, 0.1, 0.3, math.nan]])  # 0.1 - 0.0 == 0.1 exactly: the Coverage metric's tie rule
    summary = evaluate(at_tolerance, np.isfinite(at_tolerance), np.ones((1, 4), bool), np.zeros((1, 4)))
    assert summary["accurate_coverage"] == 0.5 and summary["coverage"] == 0.75
    assert summary["phase_mae_rad"] == pytest.approx(0.4 / 3)


@pytest.mark.parametrize("options,message", [
    ({"sequence": "ps12"}, r"sequence=ps12: not in .*scan\.yaml \(has \['ps3', 'ps4'\]\)"),
    ({"decode": {"min_modulation": -1}}, r"decode\.min_modulation"),
    ({"decode": {"saturation_level": 2.0}}, r"decode\.saturation_level"),
    ({"decode": {"saturation_aware": True}}, r"decode\.saturation_aware: unknown decode option"),
    ({"decode": "nope"}, r"decode=nope: .*choose one of \['paper', 'saturation_aware', 'strict', 'training'\]"),
    ({"fuse_exposures": True}, "lists no exposures"),
    ({"surprise": 1}, r"unknown option\(s\) \['surprise'\]"),
])
def test_bad_options_write_nothing(tmp_path: Path, options: dict, message: str) -> None:
    write_scan(tmp_path / "scan", ramp_scan())
    with pytest.raises(ReconstructError, match=message):
        reconstruct(tmp_path / "scan", tmp_path / "out", **options)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan"]


def test_calibration_that_contradicts_the_images_is_refused(tmp_path: Path) -> None:
    write_scan(tmp_path / "scan", render_example(64, 48, sequences=("ps4",)))
    text = (tmp_path / "scan" / "calibration.yaml").read_text().replace("size: [64, 48]", "size: [64, 50]")
    (tmp_path / "scan" / "calibration.yaml").write_text(text)
    with pytest.raises(ScanFormatError, match=r"calibration\.yaml: camera\.size \[64, 50\] differs from the images"):
        reconstruct(tmp_path / "scan", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_depth_option_needs_a_calibration_when_asked_for(tmp_path: Path) -> None:
    write_scan(tmp_path / "scan", render_example(64, 48, sequences=("ps4",)))
    meta = tmp_path / "scan" / "scan.yaml"
    reconstruct(tmp_path / "scan", tmp_path / "depth", depth=True)
    assert (tmp_path / "depth" / "depth.npy").exists()
    phase_only = reconstruct(tmp_path / "scan", tmp_path / "phase_only", depth=False)
    assert not (tmp_path / "phase_only" / "depth.npy").exists() and (tmp_path / "phase_only" / "phase.npy").exists()
    assert phase_only["calibrated"] is True
    meta.write_text("".join(line for line in meta.read_text().splitlines(keepends=True) if not line.startswith("calibration:")))
    with pytest.raises(ReconstructError, match=r"depth=true: .*scan\.yaml names no calibration.*src\.calibrate"):
        reconstruct(tmp_path / "scan", tmp_path / "out", depth=True)
    assert not (tmp_path / "out").exists()
    reconstruct(tmp_path / "scan", tmp_path / "auto")                 # auto: phase only, no error
    assert not (tmp_path / "auto" / "depth.npy").exists()
    with pytest.raises(ReconstructError, match="depth: expected auto, true or false"):
        reconstruct(tmp_path / "scan", tmp_path / "bad", depth="yes")


def test_command_line(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "src.reconstruct", f"scan={EXAMPLE_HDR}", f"out={tmp_path / 'out'}"]
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("reconstruct: ") and "coverage" in done.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no .hydra/, outputs/ or log files
    again = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and again.stdout == ""
    assert again.stderr.count("\n") == 1 and "not empty" in again.stderr and "Traceback" not in again.stderr


def test_missing_scan_folder(tmp_path: Path) -> None:
    with pytest.raises(ScanFormatError, match="scan folder not found"):
        reconstruct(tmp_path / "missing", tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def classic3_refined_and_plain(tmp_path_factory) -> tuple[dict, np.ndarray, dict, np.ndarray]:
    """The example's classic 3-step decode with the default refinement and with none: (summary, phase) each."""
    root = tmp_path_factory.mktemp("refine")
    refined = reconstruct(EXAMPLE, root / "a", decode="paper", sequence="ps3", fuse_exposures=False)
    plain = reconstruct(EXAMPLE, root / "b", decode="paper", sequence="ps3", fuse_exposures=False, refine="none")
    return refined, np.load(root / "a" / "phase.npy"), plain, np.load(root / "b" / "phase.npy")


def test_phase_refinement_changes_only_dim_unclipped_pixels_and_is_recorded(classic3_refined_and_plain,
                                                                            tmp_path: Path) -> None:
    refined, a, plain, b = classic3_refined_and_plain
    assert plain["options"]["refine"] is None and "refine" not in plain
    assert refined["options"]["refine"]["radius"] == load_config().refine.radius
    changed = np.isfinite(a) & (a != b)
    assert refined["refine"]["refined"] == changed.sum() > 0
    assert (np.isfinite(a) == np.isfinite(b)).all()  # the same points, some of them surer
    frames = np.stack([np.asarray(Image.open(EXAMPLE / f"ps3_{i:02d}.png")) for i in range(3)])
    assert (frames.max(0)[changed] < 254).all()  # no clipped pixel is refined
    assert refined["evaluation"]["accurate_coverage"] >= plain["evaluation"]["accurate_coverage"]
    assert refined["evaluation"]["phase_mae_rad"] < plain["evaluation"]["phase_mae_rad"]
    with pytest.raises(ReconstructError, match=r"refine\.max_std: expected a finite number > 0"):
        reconstruct(EXAMPLE, tmp_path / "c", refine={"max_std": 0})
    assert not (tmp_path / "c").exists()


def test_the_conservative_refinement_takes_a_subset_of_the_plain_weighted_fits(classic3_refined_and_plain,
                                                                              tmp_path: Path) -> None:
    # refine=conservative: local_fit with the cross-scale test on, no agreement rule, plain 1 / sigma^2
    # weights and a tighter bound on the fit's std; without a network, its refined pixels are some of
    # those of local_fit with plain weights, with the same values
    default, _, _, c = classic3_refined_and_plain
    reconstruct(EXAMPLE, tmp_path / "a", decode="paper", sequence="ps3", fuse_exposures=False,
                refine={"weight_floor": 0.0})
    cautious = reconstruct(EXAMPLE, tmp_path / "b", decode="paper", sequence="ps3", fuse_exposures=False,
                           refine="conservative")
    options = cautious["options"]["refine"]
    assert options["check_radius"] == 3 and options["agree_gap"] is None and options["agree_precise"] is False
    assert options["weight_floor"] == 0.0 and options["max_std"] < default["options"]["refine"]["max_std"]
    assert options["radius"] == default["options"]["refine"]["radius"]  # the rest is local_fit's
    a, b = np.load(tmp_path / "a" / "phase.npy"), np.load(tmp_path / "b" / "phase.npy")
    by_default, by_cautious = np.isfinite(a) & (a != c), np.isfinite(b) & (b != c)
    assert 0 < by_cautious.sum() < by_default.sum()
    assert not (by_cautious & ~by_default).any()
    assert np.allclose(a[by_cautious], b[by_cautious], rtol=0, atol=1e-5)  # the same fits (up to float rounding)
