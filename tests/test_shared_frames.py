"""A 12-step capture whose 3- and 4-step sequences reuse its frames, read and reconstructed end to end."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from src.reconstruct import load_config, run
from src.structured_light.example import render_example
from src.structured_light.io import PhaseShiftSpec, read_scan, write_scan

SUBSETS = {"ps3": [0, 4, 8], "ps4": [0, 3, 6, 9]}  # frame i of N steps = frame 12 i / N of the 12-step capture


def _checksum(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        digest.update(str(path.relative_to(folder)).encode())
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()


@pytest.fixture(scope="module")
def scans(tmp_path_factory) -> tuple[Path, Path]:
    """(shared, separate): the same frames, once listed as the 12-step capture's files, once copied per sequence."""
    root = tmp_path_factory.mktemp("shared")
    scan = render_example(96, 80, sequences=("ps12",))
    scan.sequences["ps12"] = PhaseShiftSpec(period=40, files=[f"{i:02d}.bmp" for i in range(12)])
    shared = write_scan(root / "shared", scan, image_format="bmp")
    meta = yaml.safe_load((shared / "scan.yaml").read_text())
    for name, frames in SUBSETS.items():
        meta["phase_shift"][name] = {"steps": len(frames), "period": 40, "files": [f"{i:02d}.bmp" for i in frames]}
    (shared / "scan.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))

    separate = Path(shutil.copytree(shared, root / "separate"))
    for name, frames in SUBSETS.items():
        copies = [f"{name}_{k:02d}.bmp" for k in range(len(frames))]
        for i, copy in zip(frames, copies):
            shutil.copyfile(separate / f"{i:02d}.bmp", separate / copy)
        meta["phase_shift"][name]["files"] = copies
    (separate / "scan.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return shared, separate


@pytest.mark.parametrize("sequence", ["ps3", "ps4", "ps12"])
def test_shared_frames_reconstruct_like_separate_files(scans, tmp_path: Path, sequence: str) -> None:
    shared, separate = scans
    before = _checksum(shared)
    summary = run(load_config(scan=str(shared), out=str(tmp_path / "shared"), sequence=sequence))
    alone = run(load_config(scan=str(separate), out=str(tmp_path / "separate"), sequence=sequence))
    assert _checksum(shared) == before  # the input is never written
    assert summary["steps"] == int(sequence[2:])
    np.testing.assert_array_equal(np.load(tmp_path / "shared" / "phase.npy"), np.load(tmp_path / "separate" / "phase.npy"))
    assert summary["evaluation"] == alone["evaluation"] and summary["evaluation"]["accurate_coverage"] > 0.5


def test_shared_scan_reads_each_frame_of_the_capture(scans) -> None:
    scan = read_scan(scans[0])
    for name, frames in SUBSETS.items():
        assert (scan.phase_shift[name].numpy() == scan.phase_shift["ps12"][frames].numpy()).all()
