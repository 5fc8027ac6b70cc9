"""Scan folder reader/writer, calibration.yaml and PLY I/O (src/structured_light/io.py)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from PIL import Image
from plyfile import PlyData

from src.structured_light.io import (
    Exposure,
    PhaseShiftSpec,
    Projector,
    Scan,
    ScanFormatError,
    read_image,
    read_scan,
    write_image,
    write_scan,
)
from src.structured_light.patterns import (
    complementary_intensity,
    gray_code_intensity,
    phase_shift_intensity,
)
from src.structured_light.ply import write_ply

H, W = 24, 40
PERIOD, BITS, PROJ_W = 10, 4, 160


def ramp_scan(bit_depth: int = 8, exposures: bool = False, offset: float = 0.0) -> Scan:
    """A camera looking at a projector ramp x = 4 * column (+ a small row term), no calibration."""
    cols = torch.arange(W, dtype=torch.float64)
    x = (cols * 4 + 0.5 + 0.05 * torch.arange(H, dtype=torch.float64)[:, None]).expand(H, W)

    def capture(gain: float) -> dict:
        def img(p):
            return (0.1 + 0.6 * gain * p).clamp(0, 1).float()

        return {
            "phase_shift": {
                "ps4": img(phase_shift_intensity(x, 4, PERIOD, offset)),
                "ps3": img(phase_shift_intensity(x, 3, PERIOD, offset)),
            },
            "gray": img(gray_code_intensity(x, BITS, PERIOD)),
            "gray_inverse": img(gray_code_intensity(x, BITS, PERIOD, inverse=True)),
            "complementary": img(complementary_intensity(x, BITS, PERIOD)),
            "white": img(torch.ones(H, W, dtype=torch.float64)),
            "black": img(torch.zeros(H, W, dtype=torch.float64)),
        }

    truth_phase = (2 * math.pi * x / PERIOD).float().numpy()
    return Scan(
        **capture(1.0),
        projector=Projector(width=PROJ_W, height=90, axis="x"),
        sequences={"ps4": PhaseShiftSpec(period=PERIOD, offset=offset), "ps3": PhaseShiftSpec(period=PERIOD, offset=offset)},
        exposures=[Exposure(time=0.5, prefix="e050/", **capture(0.5))] if exposures else [],
        truth={"phase": truth_phase, "mask": np.ones((H, W), bool)},
        bit_depth=bit_depth,
    )


@pytest.fixture
def scan_dir(tmp_path: Path) -> Path:
    return write_scan(tmp_path / "scan", ramp_scan())


def edit_yaml(directory: Path, change) -> None:
    meta = yaml.safe_load((directory / "scan.yaml").read_text())
    change(meta)
    (directory / "scan.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("bit_depth,fmt", [(8, "png"), (16, "png"), (16, "tiff"), (8, "bmp")])
def test_write_read_round_trip(tmp_path: Path, bit_depth: int, fmt: str) -> None:
    scan = ramp_scan(bit_depth=bit_depth, exposures=True)
    write_scan(tmp_path / "s", scan, image_format=fmt)
    back = read_scan(tmp_path / "s")
    full = 2**bit_depth - 1
    assert back.bit_depth == bit_depth and back.full_scale == full
    assert back.projector == scan.projector and back.bits == BITS
    assert back.sequences["ps4"].period == PERIOD and back.sequences["ps4"].files[0].endswith("." + fmt)
    for name in ("ps4", "ps3"):
        assert back.phase_shift[name].dtype == torch.float32
        torch.testing.assert_close(back.phase_shift[name], scan.phase_shift[name], atol=0.5 / full, rtol=0)
    for kind in ("gray", "gray_inverse", "complementary", "white", "black"):
        torch.testing.assert_close(getattr(back, kind), getattr(scan, kind), atol=0.5 / full, rtol=0)
    assert len(back.exposures) == 1 and back.exposures[0].time == 0.5 and back.exposures[0].prefix == "e050/"
    torch.testing.assert_close(back.exposures[0].gray, scan.exposures[0].gray, atol=0.5 / full, rtol=0)
    np.testing.assert_array_equal(back.truth["phase"], scan.truth["phase"])
    assert back.truth["mask"].dtype == bool and back.truth["mask"].all()
    # quantised values survive a second round exactly
    write_scan(tmp_path / "again", back, image_format=fmt)
    assert torch.equal(read_scan(tmp_path / "again").phase_shift["ps4"], back.phase_shift["ps4"])


def test_read_image_full_scale_16_bit(tmp_path: Path) -> None:
    codes = np.array([[0, 1, 65535], [32768, 4095, 100]], dtype=np.uint16)
    Image.fromarray(codes).save(tmp_path / "a.png")
    image, depth = read_image(tmp_path / "a.png")
    assert depth == 16 and image.dtype == np.float32
    np.testing.assert_allclose(image, codes / 65535.0, rtol=1e-6)


def test_write_scan_refuses_non_empty_and_leaves_no_temp(tmp_path: Path, scan_dir: Path) -> None:
    before = sorted(p.name for p in scan_dir.iterdir())
    with pytest.raises(FileExistsError, match="not empty"):
        write_scan(scan_dir, ramp_scan())
    assert sorted(p.name for p in scan_dir.iterdir()) == before
    assert [p.name for p in tmp_path.iterdir()] == ["scan"]


def test_write_scan_invalid_scan_publishes_nothing(tmp_path: Path) -> None:
    scan = ramp_scan()
    scan.sequences["ps4"].period = 5  # 5 * 2**4 < 160: the re-read check refuses it
    with pytest.raises(ScanFormatError, match="gray_code.bits"):
        write_scan(tmp_path / "out" / "s", scan)
    assert list(tmp_path.iterdir()) == []


def test_write_scan_overwrite_replaces(tmp_path: Path, scan_dir: Path) -> None:
    scan = ramp_scan()
    scan.white = torch.full((H, W), 0.5)
    write_scan(scan_dir, scan, overwrite=True)
    assert torch.allclose(read_scan(scan_dir).white, torch.full((H, W), 0.5), atol=1 / 255)
    assert [p.name for p in tmp_path.iterdir()] == ["scan"]


def test_write_scan_removes_what_a_killed_writer_left(tmp_path: Path) -> None:
    """A writer killed mid-write leaves a named temporary folder; the next write of that folder removes it,
    and leaves the temporaries of a writer that is still running alone."""
    import subprocess
    import sys

    out = tmp_path / "s"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    stale = tmp_path / f".s.scan-tmp-{dead_pid}-0badc0de"
    stale.mkdir()
    (stale / "white.png").write_bytes(b"half written")
    alive = tmp_path / f".s.scan-tmp-{os.getpid()}-00000000"
    alive.mkdir()
    write_scan(out, ramp_scan())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([alive.name, "s"])
    assert read_scan(out).white.shape == (H, W)


def test_ply_binary_little_endian_readable(tmp_path: Path) -> None:
    points = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32) * 100
    write_ply(tmp_path / "p.ply", points, intensity=np.linspace(0, 1, 50), confidence=np.full(50, 0.25))
    header = (tmp_path / "p.ply").read_bytes()[:200]
    assert header.startswith(b"ply\nformat binary_little_endian 1.0\nelement vertex 50\nproperty float x\n")
    ply = PlyData.read(str(tmp_path / "p.ply"))
    vertex = ply["vertex"]
    assert [p.name for p in vertex.properties] == ["x", "y", "z", "intensity", "confidence"]
    np.testing.assert_array_equal(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1), points)
    np.testing.assert_allclose(vertex["confidence"], 0.25)
    trimesh = pytest.importorskip("trimesh")  # an independent reader
    assert trimesh.load(tmp_path / "p.ply").vertices.shape == (50, 3)


def test_ply_refuses_nan_and_bad_shapes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="NaN"):
        write_ply(tmp_path / "p.ply", np.array([[0, 0, np.nan]]))
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        write_ply(tmp_path / "p.ply", np.zeros((4, 2)))
    with pytest.raises(ValueError, match="confidence has 3 values"):
        write_ply(tmp_path / "p.ply", np.zeros((4, 3)), confidence=np.zeros(3))
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- bad scans


def _colour(d: Path) -> None:
    Image.new("RGB", (W, H), (10, 20, 30)).save(d / "ps4_01.png")


def _truncate(d: Path) -> None:
    data = (d / "gc_02.png").read_bytes()
    (d / "gc_02.png").write_bytes(data[: len(data) // 2])


def _resize(d: Path) -> None:
    Image.new("L", (W + 1, H)).save(d / "white.png")


def _mixed_depth(d: Path) -> None:
    Image.fromarray(np.zeros((H, W), np.uint16)).save(d / "black.png")


def _relink(d: Path, name: str, target: str) -> None:
    (d / name).unlink()
    (d / name).symlink_to(target)


def _link_outside(d: Path) -> None:
    (d.parent / "outside.png").write_bytes((d / "white.png").read_bytes())
    _relink(d, "white.png", "../outside.png")


def _folder_for(d: Path, name: str) -> None:
    (d / name).unlink()
    (d / name).mkdir()


def _npz_truth(d: Path) -> None:
    with open(d / "truth_phase.npy", "wb") as handle:  # an .npz archive under the .npy name
        np.savez(handle, phase=np.zeros((H, W), np.float32))


def _set_ps_file(sequence: str, index: int, name: str):
    return lambda d: edit_yaml(d, lambda m: m["phase_shift"][sequence]["files"].__setitem__(index, name))


SHARING = r"entries may share a file only when they are frames of the same phase-shift pattern \(same period, offset and shift\), but "

BAD_SCANS = {
    "no scan.yaml": (lambda d: (d / "scan.yaml").unlink(), r"scan\.yaml not found"),
    "missing file": (lambda d: (d / "ps3_02.png").unlink(), r"ps3_02\.png: phase_shift\.ps3\.files\[2\]: file not found"),
    "different sizes": (_resize, r"white\.png: white: image size 41x24 differs"),
    "colour image": (_colour, r"ps4_01\.png: phase_shift\.ps4\.files\[1\]: image mode 'RGB'"),
    "truncated image": (_truncate, r"gc_02\.png: gray_code\.files\[2\]: cannot read image \(image file is truncated"),
    "mixed bit depth": (_mixed_depth, r"black\.png: black: 16-bit image, but .* is 8-bit"),
    "too few gray bits": (
        lambda d: edit_yaml(d, lambda m: (m["gray_code"].update(bits=3), m["gray_code"]["files"].pop(),
                                          m["gray_code"]["inverse_files"].pop())),
        r"scan\.yaml: gray_code\.bits: 3 bits x period 10 .* < coded width 160 \(projector\.width\)",
    ),
    "steps < 3": (
        lambda d: edit_yaml(d, lambda m: m["phase_shift"]["ps3"].update(steps=2, files=m["phase_shift"]["ps3"]["files"][:2])),
        r"scan\.yaml: phase_shift\.ps3\.steps: must be >= 3",
    ),
    "file count != steps": (
        lambda d: edit_yaml(d, lambda m: m["phase_shift"]["ps4"]["files"].pop()),
        r"scan\.yaml: phase_shift\.ps4\.files: lists 3 file\(s\) but steps is 4",
    ),
    "unknown format version": (lambda d: edit_yaml(d, lambda m: m.update(format=2)),
                               r"scan\.yaml: format: unknown format version 2"),
    "unknown key": (lambda d: edit_yaml(d, lambda m: m.update(calibraton="c.yaml")),
                    r"scan\.yaml: unknown key\(s\) \['calibraton'\]"),
    "missing required key": (lambda d: edit_yaml(d, lambda m: m.pop("gray_code")),
                             r"scan\.yaml: gray_code: required key is missing"),
    "file outside the folder": (lambda d: edit_yaml(d, lambda m: m.update(white="../white.png")),
                                r"scan\.yaml: white: file '\.\./white\.png' must be inside"),
    "same file twice": (lambda d: edit_yaml(d, lambda m: m.update(black="white.png")),
                        r"scan\.yaml: black: file 'white\.png' is also listed as white"),
    "non-finite period": (lambda d: edit_yaml(d, lambda m: m["phase_shift"]["ps4"].update(period=float("nan"))),
                          r"scan\.yaml: phase_shift\.ps4\.period: must be finite"),
    "bad axis": (lambda d: edit_yaml(d, lambda m: m["projector"].update(axis="z")),
                 r"scan\.yaml: projector\.axis: expected 'x' or 'y'"),
    "truth of another shape": (lambda d: np.save(d / "truth_phase.npy", np.zeros((H, W + 2), np.float32)),
                               r"truth_phase\.npy: truth\.phase: expected a float array of shape \(24, 40\)"),
    "exposure time of the main capture": (
        lambda d: edit_yaml(d, lambda m: m.update(exposures=[{"time": 1.0, "prefix": "e/"}])),
        r"scan\.yaml: exposures\[0\]\.time: time 1\.0 is the main capture's",
    ),
    "gray bits beyond the supported range": (
        lambda d: edit_yaml(d, lambda m: m["gray_code"].update(bits=40, files=[f"g{i:02d}.png" for i in range(40)])),
        r"scan\.yaml: gray_code\.bits: expected an integer number of Gray-code bits in \[1, 30\], got 40",
    ),
    "symlink loop": (lambda d: _relink(d, "ps4_01.png", "ps4_01.png"),
                     r"ps4_01\.png: phase_shift\.ps4\.files\[1\]: symlink loop"),
    "broken symlink": (lambda d: _relink(d, "gc_01.png", "gone.png"),
                       r"gc_01\.png: gray_code\.files\[1\]: broken symlink \(points to 'gone\.png', which does not exist\)"),
    "folder instead of an image": (lambda d: _folder_for(d, "black.png"), r"black\.png: black: is a folder, not a file"),
    "first image of another size": (
        lambda d: Image.new("L", (W + 1, H)).save(d / "ps4_00.png"),
        r"ps4_00\.png: phase_shift\.ps4\.files\[0\]: image size 41x24 differs from the majority's 40x24 "
        r"\(17 image\(s\), e\.g\. ps4_01\.png\)",
    ),
    "first image of another bit depth": (
        lambda d: Image.fromarray(np.zeros((H, W), np.uint16)).save(d / "ps4_00.png"),
        r"ps4_00\.png: phase_shift\.ps4\.files\[0\]: 16-bit image, but the scan's majority \(17 image\(s\), "
        r"e\.g\. ps4_01\.png\) is 8-bit",
    ),
    "symlink out of the folder": (_link_outside, r"white\.png: white: resolves to .*outside\.png, outside the scan folder"),
    "symlink to another listed file": (
        lambda d: _relink(d, "black.png", "white.png"),
        r"scan\.yaml: black: file 'black\.png' is the same file as 'white\.png' \(symlinks resolved\), listed as "
        r"white; .* but white and black are not phase-shift frames",
    ),
    "shared frame of another shift": (
        _set_ps_file("ps3", 1, "ps4_01.png"),
        r"scan\.yaml: phase_shift\.ps3\.files\[1\]: file 'ps4_01\.png' is also listed as phase_shift\.ps4\.files\[1\]; "
        + SHARING + r"the shift differs \(2\*pi\*1/4 and 2\*pi\*1/3\)",
    ),
    "shared frame of another period": (
        lambda d: edit_yaml(d, lambda m: (m["phase_shift"]["ps4"].update(steps=3, files=m["phase_shift"]["ps3"]["files"]),
                                          m["phase_shift"]["ps3"].update(period=20))),
        r"scan\.yaml: phase_shift\.ps3\.files\[0\]: file 'ps3_00\.png' is also listed as phase_shift\.ps4\.files\[0\]; "
        + SHARING + r"the period differs \(10 and 20\)",
    ),
    "gray image listed as a fringe": (
        _set_ps_file("ps3", 0, "gc_00.png"),
        r"scan\.yaml: gray_code\.files\[0\]: file 'gc_00\.png' is also listed as phase_shift\.ps3\.files\[0\]; "
        + SHARING + r"gray_code\.files\[0\] is not a phase-shift frame",
    ),
    "integer beyond float range": (
        lambda d: edit_yaml(d, lambda m: m["phase_shift"]["ps4"].update(period=10**400)),
        r"scan\.yaml: phase_shift\.ps4\.period: must be finite, got 10+\.\.\.0+$",
    ),
    "npz archive as truth": (_npz_truth, r"truth_phase\.npy: truth\.phase: expected a \.npy array, got an \.npz archive"),
    "exposure files missing": (
        lambda d: edit_yaml(d, lambda m: m.update(exposures=[{"time": 0.5, "prefix": "e050/"}])),
        r"e050/ps\d_00\.png: phase_shift\.ps\d\.files\[0\]: file not found",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_SCANS))
def test_bad_scan_is_refused_naming_file_and_key(scan_dir: Path, case: str) -> None:
    corrupt, message = BAD_SCANS[case]
    corrupt(scan_dir)
    with pytest.raises(ScanFormatError, match=message) as info:
        read_scan(scan_dir)
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)


def test_write_image_refuses_16_bit_bmp_and_nan(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="BMP"):
        write_image(tmp_path / "a.bmp", np.zeros((2, 2)), 16)
    with pytest.raises(ValueError, match="NaN"):
        write_image(tmp_path / "a.png", np.full((2, 2), np.nan))


# ----------------------------------------------------------------------------- calibration


def test_calibration_round_trip(tmp_path: Path) -> None:
    from src.structured_light.calibration_io import read_calibration, write_calibration
    from src.structured_light.example import example_rig

    rig = example_rig(64, 48)
    write_calibration(tmp_path / "calibration.yaml", rig)
    back = read_calibration(tmp_path / "calibration.yaml")
    for a, b in ((rig.camera, back.camera), (rig.projector, back.projector)):
        assert torch.equal(a.K, b.K) and torch.equal(a.dist, b.dist) and a.size == b.size
    assert torch.equal(rig.R, back.R) and torch.equal(rig.T, back.T)
    text = (tmp_path / "calibration.yaml").read_text()
    assert yaml.safe_load(text)["camera"]["size"] == [64, 48] and "-0.0," not in text


def _set(path: str, value):
    def change(calib: dict) -> None:
        node = calib
        *parents, last = path.split(".")
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[int(last) if isinstance(node, list) else last] = value

    return change


BAD_CALIBRATIONS = {
    "non-finite K": (_set("camera.K.0.0", float("nan")), r"camera\.K: contains NaN or inf"),
    "singular K": (_set("projector.K.1.1", 0.0), r"projector\.K: singular or not an intrinsic matrix"),
    "non-finite dist": (_set("camera.dist.1", float("inf")), r"camera\.dist: contains NaN or inf"),
    "short dist": (_set("camera.dist", [0.1, 0.0, 0.0]), r"camera\.dist: expected shape \[5\]"),
    "R not a rotation": (_set("R.0.0", 2.0), r"R: not a rotation matrix"),
    "R a reflection": (_set("R", [[1, 0, 0], [0, 1, 0], [0, 0, -1]]), r"R: not a rotation matrix"),
    "zero baseline": (_set("T", [0.0, 0.0, 0.0]), r"T: zero baseline"),
    "missing key": (lambda c: c.pop("T"), r"expected keys camera, projector, R, T"),
    "bad size": (_set("camera.size", [64.5, 48]), r"camera\.size: expected \[width, height\]"),
    "size contradicts the images": (_set("camera.size", [64, 50]), r"camera\.size \[64, 50\] differs from the images"),
    "size contradicts scan.yaml": (_set("projector.size", [1280, 800]),
                                   r"projector\.size \[1280, 800\] differs from scan\.yaml projector"),
}


@pytest.fixture(scope="module")
def calibrated_scan(tmp_path_factory) -> Path:
    from src.structured_light.example import render_example

    return write_scan(tmp_path_factory.mktemp("calibrated") / "scan", render_example(64, 48, sequences=("ps4",)))


@pytest.mark.parametrize("case", sorted(BAD_CALIBRATIONS))
def test_bad_calibration_is_refused(tmp_path: Path, calibrated_scan: Path, case: str) -> None:
    import shutil

    scan_dir = Path(shutil.copytree(calibrated_scan, tmp_path / "scan"))
    change, message = BAD_CALIBRATIONS[case]
    calib = yaml.safe_load((scan_dir / "calibration.yaml").read_text())
    change(calib)
    (scan_dir / "calibration.yaml").write_text(yaml.safe_dump(calib))
    with pytest.raises(ScanFormatError, match=r"calibration\.yaml: " + message):
        read_scan(scan_dir)


def test_calibrated_scan_reads_a_rig(calibrated_scan: Path) -> None:
    scan = read_scan(calibrated_scan)
    assert scan.calibration.camera.size == (64, 48) and scan.calibration.projector.size == (1280, 720)
    assert set(scan.truth) == {"phase", "depth", "mask"} and scan.truth["depth"].dtype == np.float32


# ----------------------------------------------------------------------------- shared frames, symlinks, sizes


def _ps12_scan_dir(tmp_path: Path) -> Path:
    """ramp_scan's folder with a 12-step sequence whose frames 0,4,8 and 0,3,6,9 are also ps3's and ps4's files."""
    scan = ramp_scan()
    x = (torch.arange(W, dtype=torch.float64) * 4 + 0.5 + 0.05 * torch.arange(H, dtype=torch.float64)[:, None])
    scan.phase_shift = {"ps12": (0.1 + 0.6 * phase_shift_intensity(x, 12, PERIOD)).float()}
    scan.sequences = {"ps12": PhaseShiftSpec(period=PERIOD, files=[f"{i:02d}.png" for i in range(12)])}
    directory = write_scan(tmp_path / "scan", scan)
    edit_yaml(directory, lambda m: m["phase_shift"].update(
        ps3={"steps": 3, "period": PERIOD, "files": ["00.png", "04.png", "08.png"]},
        ps4={"steps": 4, "period": PERIOD, "offset": 0.0, "files": ["00.png", "03.png", "06.png", "09.png"]}))
    return directory


def test_sequences_share_frames_of_the_same_pattern(tmp_path: Path, monkeypatch) -> None:
    import src.structured_light.io as scan_io

    directory = _ps12_scan_dir(tmp_path)
    reads: list[str] = []
    read_image_once = scan_io.read_image
    monkeypatch.setattr(scan_io, "read_image", lambda path, key="image": (reads.append(Path(path).name),
                                                                           read_image_once(path, key))[1])
    scan = read_scan(directory)
    ps12 = scan.phase_shift["ps12"]
    assert torch.equal(scan.phase_shift["ps3"], ps12[[0, 4, 8]]) and torch.equal(scan.phase_shift["ps4"], ps12[[0, 3, 6, 9]])
    assert len(reads) == len(set(reads))  # a shared file is read once
    # written back, each shared file is written once and the folder reads the same
    back = read_scan(write_scan(tmp_path / "again", scan))
    assert sorted(back.sequences["ps3"].files) == ["00.png", "04.png", "08.png"]
    assert torch.equal(back.phase_shift["ps4"], scan.phase_shift["ps4"])
    assert not (tmp_path / "again" / "ps3_00.png").exists()


def test_shared_frames_must_agree_on_offset_and_images(tmp_path: Path) -> None:
    directory = _ps12_scan_dir(tmp_path)
    edit_yaml(directory, lambda m: m["phase_shift"]["ps4"].update(offset=-math.pi))
    with pytest.raises(ScanFormatError, match=r"phase_shift\.ps4\.files\[0\]: file '00\.png' is also listed as "
                                              r"phase_shift\.ps12\.files\[0\]; .* but the offset differs \(0 and -3\.14159\)"):
        read_scan(directory)
    scan = ramp_scan()
    scan.sequences["ps3"].files = ["a.png", "b.png", "c.png"]
    scan.sequences["ps4"].files = ["a.png", "x.png", "y.png", "z.png"]  # frame 0 of both: the same pattern ...
    scan.phase_shift["ps4"][0] += 0.1  # ... but not the same image
    with pytest.raises(ValueError, match=r"a\.png: listed for two phase-shift frames whose images differ"):
        write_scan(tmp_path / "refused", scan)
    assert not (tmp_path / "refused").exists()


def test_symlinks_inside_the_folder_and_dotted_names_read(scan_dir: Path) -> None:
    (scan_dir / "frames").mkdir()
    (scan_dir / "ps4_02.png").rename(scan_dir / "frames" / "f2.png")
    (scan_dir / "ps4_02.png").symlink_to("frames/f2.png")
    edit_yaml(scan_dir, lambda m: m["phase_shift"].update({"ps4.hdr": m["phase_shift"].pop("ps4")}))
    scan = read_scan(scan_dir)
    assert scan.phase_shift["ps4.hdr"].shape == (4, H, W) and set(scan.phase_shift) == {"ps3", "ps4.hdr"}


def test_size_mismatch_names_the_file_the_calibration_disowns(tmp_path: Path, calibrated_scan: Path) -> None:
    import shutil

    scan_dir = Path(shutil.copytree(calibrated_scan, tmp_path / "scan"))
    images = sorted(p for p in scan_dir.glob("*.png") if p.name != "truth_mask.png")
    for path in images:  # every image but ps4_00 at a size the calibration (64x48) disowns
        if path.name != "ps4_00.png":
            Image.open(path).resize((65, 48)).save(path)
    with pytest.raises(ScanFormatError, match=r"ps4_01\.png: phase_shift\.ps4\.files\[1\]: image size 65x48 differs "
                                              r"from 64x48, the camera\.size in the scan's calibration"):
        read_scan(scan_dir)
