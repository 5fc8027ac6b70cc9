"""Fuzz test of the scan reader: every mutation of a valid scan folder reads, or is a one-line ScanFormatError.

Each example copies a small valid scan (shared 12/3-step frames, 4-step, Gray code with
inverse and complementary, white, black, one extra exposure, calibration, truth) and
mutates it: scan.yaml keys, types and values, its YAML text, calibration.yaml, the files
themselves (deleted, truncated, garbage, other size, bit depth or mode, a folder, a FIFO,
symlinks in, out, dangling or looping, unicode names). :func:`read_scan` must then return
a Scan or raise :class:`ScanFormatError` with a one-line message, never anything else, and
the folder (and the file outside it that links may point to) must be byte-for-byte as before.

Runs derandomised (the same examples every run) with no example database, so CI is
reproducible and nothing is written into the repository.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir
from PIL import Image

from src.structured_light.decode import decode_sequence
from src.structured_light.example import example_rig
from src.structured_light.io import (
    Exposure,
    PhaseShiftSpec,
    Projector,
    Scan,
    ScanFormatError,
    read_scan,
    write_scan,
)
from src.structured_light.patterns import complementary_intensity, gray_code_intensity, phase_shift_intensity

# No example database (settings below), and Hypothesis's other caches go to the temp folder,
# so a run leaves nothing in the working tree.
set_hypothesis_home_dir(Path(tempfile.gettempdir()) / "shinyscan-hypothesis")

H, W = 6, 10
PERIOD, BITS = 40, 5

FUZZ = settings(max_examples=100, deadline=None, derandomize=True, database=None, print_blob=False,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])


def _scan() -> Scan:
    x = (torch.linspace(5, 1270, W, dtype=torch.float64) + 3 * torch.arange(H, dtype=torch.float64)[:, None])

    def capture(gain: float) -> dict:
        def img(p):
            return (0.05 + 0.8 * gain * p).clamp(0, 1).float()

        return {"phase_shift": {"ps12": img(phase_shift_intensity(x, 12, PERIOD)),
                                "ps4": img(phase_shift_intensity(x, 4, PERIOD))},
                "gray": img(gray_code_intensity(x, BITS, PERIOD)),
                "gray_inverse": img(gray_code_intensity(x, BITS, PERIOD, inverse=True)),
                "complementary": img(complementary_intensity(x, BITS, PERIOD)),
                "white": img(torch.ones(H, W, dtype=torch.float64)),
                "black": img(torch.zeros(H, W, dtype=torch.float64))}

    return Scan(
        **capture(1.0),
        projector=Projector(width=1280, height=720, axis="x"),
        sequences={"ps12": PhaseShiftSpec(period=PERIOD, files=[f"{i:02d}.png" for i in range(12)]),
                   "ps4": PhaseShiftSpec(period=PERIOD)},
        calibration=example_rig(W, H),
        exposures=[Exposure(time=0.25, prefix="e/", **capture(0.25))],
        truth={"phase": (2 * math.pi * x / PERIOD).float().numpy(), "depth": np.full((H, W), 400.0, np.float32),
               "mask": np.ones((H, W), bool)},
    )


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    folder = write_scan(tmp_path_factory.mktemp("fuzz") / "scan", _scan())
    meta = yaml.safe_load((folder / "scan.yaml").read_text())
    meta["phase_shift"]["ps3"] = {"steps": 3, "period": PERIOD, "files": ["00.png", "04.png", "08.png"]}
    (folder / "scan.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    read_scan(folder)  # the unmutated scan is valid
    return folder


# ----------------------------------------------------------------------------- what a mutation may use

NAMES = ["00.png", "04.png", "ps4_01.png", "gc_00.png", "gci_02.png", "gc_comp.png", "white.png", "black.png",
         "e/ps4_00.png", "scan.yaml", "calibration.yaml", "truth_phase.npy", "truth_mask.png", "../outside.png",
         "/etc/hostname", ".", "..", "e", "e/", "./white.png", "e/../white.png", "nope.png", "wh\nite.png",
         "bl\x00ack.png", "\ud800.png", "ünïcødé.png", "画像.png", ""]
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 70), st.integers(min_value=2**63, max_value=10**400),
    st.integers(max_value=-(2**63)), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(NAMES + ["x", "y", "z", 1.0, 0.25, -math.pi, 3, 4, 12, 40, 1280, 720]),
    st.text(max_size=12),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                       st.dictionaries(st.one_of(st.text(max_size=8), SCALARS),
                                                                       inner, max_size=4)), max_leaves=12)
KEYS = st.one_of(st.sampled_from(["format", "projector", "phase_shift", "gray_code", "white", "black", "calibration",
                                  "exposures", "truth", "steps", "period", "offset", "files", "bits",
                                  "inverse_files", "complementary", "time", "prefix", "width", "height", "axis",
                                  "phase", "depth", "mask", "K", "dist", "size", "R", "T"]),
                 st.text(max_size=8), st.integers(), st.none())


def _plausible(value: Any) -> st.SearchStrategy:
    if isinstance(value, bool) or value is None:
        return VALUES
    if isinstance(value, int):
        return st.one_of(st.integers(value - 3, 2 * value + 3),
                         st.sampled_from([0, 1, 2, 3, 4, 12, 30, 31, 40, 2**64, 10**400, -(10**400)]))
    if isinstance(value, float):
        return st.one_of(st.floats(-2 * abs(value) - 1, 2 * abs(value) + 1),
                         st.sampled_from([value, -value, 0.0, 10**400, 2**64]),
                         st.floats(allow_nan=True, allow_infinity=True))
    if isinstance(value, str):
        return st.one_of(st.sampled_from(NAMES), st.text(max_size=12), st.just(value.upper()), st.just(value + "/"))
    if isinstance(value, list) and value:
        return st.one_of(st.permutations(value), st.just(value[:-1]), st.just(value + value[-1:]))
    return VALUES


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path into a parsed YAML tree (mapping keys and list indices)."""
    found = [prefix] if prefix else []
    if isinstance(node, dict):
        for key, value in node.items():
            found += _paths(value, prefix + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found += _paths(value, prefix + (i,))
    return found


def _parent(tree: Any, path: tuple) -> Any:
    for key in path[:-1]:
        tree = tree[key]
    return tree


def _mutate_tree(data: st.DataObject, tree: dict) -> None:
    """One structural change: delete, replace, insert or rename at a random path."""
    paths = sorted(_paths(tree), key=len, reverse=True)  # leaves first: hypothesis favours early choices
    action = data.draw(st.sampled_from(["tweak", "set", "delete", "add", "rename", "copy"]))
    if action == "add" or not paths:
        containers = [()] + [p for p in paths if isinstance(_parent(tree, p + (None,)), (dict, list))]
        node = _parent(tree, data.draw(st.sampled_from(containers)) + (None,))
        if isinstance(node, dict):
            node[data.draw(KEYS)] = data.draw(VALUES)
        else:
            node.insert(data.draw(st.integers(0, len(node))), data.draw(VALUES))
        return
    path = data.draw(st.sampled_from(paths))
    parent = _parent(tree, path)
    if action == "tweak":  # a plausible value of the same kind, so the reader gets further
        parent[path[-1]] = data.draw(_plausible(parent[path[-1]]))
    elif action == "delete":
        del parent[path[-1]]
    elif action == "set":
        parent[path[-1]] = data.draw(VALUES)
    elif action == "rename" and isinstance(parent, dict):
        parent[data.draw(KEYS)] = parent.pop(path[-1])
    else:  # copy another node's value here: a file name, a whole sequence, a number from elsewhere
        source = data.draw(st.sampled_from(paths))
        value = _parent(tree, source)[source[-1]]
        parent[path[-1]] = yaml.safe_load(yaml.safe_dump(value))


def _dump(tree: Any) -> str:
    return yaml.safe_dump(tree, sort_keys=False, allow_unicode=True)


def _image(mode: str, size: tuple[int, int]) -> Image.Image:
    if mode == "I;16":
        return Image.fromarray(np.full(size[::-1], 1000, np.uint16))
    if mode == "F":
        return Image.fromarray(np.full(size[::-1], 0.5, np.float32))
    return Image.new(mode, size)


def _mutate_file(data: st.DataObject, folder: Path) -> None:
    """One change to a file of the scan (or to a file the YAML names that does not exist yet)."""
    existing = sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))
    name = data.draw(st.sampled_from(existing + NAMES[:13] + ["new.png", "ünïcødé.png"]))
    path = folder / name
    if name in ("..", "", ".") or not path.resolve().is_relative_to(folder.resolve()) or path.is_dir():
        return
    action = data.draw(st.sampled_from(["delete", "truncate", "garbage", "empty", "resize", "depth", "mode",
                                        "folder", "fifo", "link", "rename", "npy", "copy"]))
    if action in ("delete", "folder", "fifo", "link") or path.is_symlink():
        if path.is_symlink() or path.is_file():
            path.unlink()
    path.parent.mkdir(parents=True, exist_ok=True)
    if action == "truncate" and path.is_file():
        raw = path.read_bytes()
        path.write_bytes(raw[: data.draw(st.integers(0, max(0, len(raw) - 1)))])
    elif action == "garbage":
        path.write_bytes(data.draw(st.binary(max_size=300)))
    elif action == "empty":
        path.write_bytes(b"")
    elif action == "resize":
        size = (data.draw(st.integers(1, W + 2)), data.draw(st.integers(1, H + 2)))
        _image("L", size).save(path, format="PNG")
    elif action == "depth":
        _image("I;16", (W, H)).save(path, format=data.draw(st.sampled_from(["PNG", "TIFF"])))
    elif action == "mode":
        mode = data.draw(st.sampled_from(["RGB", "RGBA", "P", "1", "LA", "F", "I", "CMYK"]))
        fmt = data.draw(st.sampled_from(["PNG", "TIFF", "BMP"]))
        try:
            _image(mode, (W, H)).save(path, format=fmt)
        except (OSError, KeyError, ValueError):  # a mode the format cannot hold
            _image(mode, (W, H)).save(path, format="TIFF")
    elif action == "folder":
        path.mkdir()
    elif action == "fifo":
        os.mkfifo(path)
    elif action == "link":
        target = data.draw(st.sampled_from([name, "nowhere.png", "../outside.png", "white.png", "e/ps4_00.png",
                                            "/etc/hostname", "/dev/zero", ".", "e", "../" + folder.name + "/gc_00.png"]))
        path.symlink_to(target)
    elif action == "rename" and path.is_file():
        path.rename(folder / data.draw(st.sampled_from(["ünïcødé.png", "画像.png", "sp ace.png", "new.png"])))
    elif action == "npy":
        array = data.draw(st.sampled_from([np.zeros((H, W), np.float64), np.zeros((H, W), np.int32),
                                           np.zeros((W, H), np.float32), np.zeros((H, W, 2), np.float32),
                                           np.array([{"a": 1}], dtype=object)]))
        with open(path, "wb") as handle:
            np.save(handle, array, allow_pickle=True)
    elif action == "copy" and existing:
        source = folder / data.draw(st.sampled_from(existing))
        if source.is_file() and not source.is_symlink():
            path.write_bytes(source.read_bytes())


def _snapshot(root: Path) -> dict[str, Any]:
    """Type, content digest, link target and mtime of everything under ``root``, without following links."""
    state = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in dirnames + filenames:
            path = os.path.join(dirpath, name)
            info = os.lstat(path)
            if stat.S_ISLNK(info.st_mode):
                state[path] = ("link", os.readlink(path))
            elif stat.S_ISREG(info.st_mode):
                with open(path, "rb") as handle:
                    state[path] = ("file", hashlib.sha256(handle.read()).hexdigest(), info.st_mtime_ns)
            else:
                state[path] = (stat.S_IFMT(info.st_mode),)
    return state


def _check_read(folder: Path) -> None:
    before = _snapshot(folder.parent)
    try:
        scan = read_scan(folder)
    except ScanFormatError as err:
        message = str(err)
        assert message and "\n" not in message and "\r" not in message, repr(message)
    else:
        h, w = scan.image_size
        for name, frames in scan.phase_shift.items():
            assert frames.dtype == torch.float32 and frames.shape[1:] == (h, w), name
            assert frames.shape[0] == len(scan.sequences[name].files)
            assert bool(((frames >= 0) & (frames <= 1)).all())
        assert scan.gray.shape == (len(scan.meta["gray_code"]["files"]), h, w)
        assert set(scan.phase_shift) == set(scan.sequences)
        for name, frames in scan.phase_shift.items():  # what the reader accepts, the decoder takes
            spec = scan.sequences[name]
            batch = lambda t: None if t is None else t[None]  # noqa: E731
            decode_sequence(frames[None], scan.gray[None], period=spec.period, offset=spec.offset,
                            inverse=batch(scan.gray_inverse), complementary=batch(scan.complementary),
                            white=batch(scan.white), black=batch(scan.black), coded_width=scan.projector.coded_width)
    assert _snapshot(folder.parent) == before, "the reader changed the scan folder"


def _copy(base: Path, workdir: str) -> Path:
    work = Path(workdir)
    shutil.copyfile(base / "white.png", work / "outside.png")
    return Path(shutil.copytree(base, work / "scan", symlinks=True))


# ----------------------------------------------------------------------------- the fuzz tests


@FUZZ
@given(data=st.data())
def test_scan_yaml_mutations(base: Path, data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as workdir:
        folder = _copy(base, workdir)
        meta = yaml.safe_load((folder / "scan.yaml").read_text())
        for _ in range(data.draw(st.integers(1, 3))):
            _mutate_tree(data, meta)
        (folder / "scan.yaml").write_text(_dump(meta), encoding="utf-8", errors="surrogatepass")
        _check_read(folder)


@FUZZ
@given(data=st.data())
def test_file_mutations(base: Path, data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as workdir:
        folder = _copy(base, workdir)
        for _ in range(data.draw(st.integers(1, 3))):
            _mutate_file(data, folder)
        scan_yaml = folder / "scan.yaml"
        if data.draw(st.booleans()) and scan_yaml.is_file() and not scan_yaml.is_symlink():
            # and sometimes scan.yaml names the changed files differently
            try:
                meta = yaml.safe_load(scan_yaml.read_bytes())
            except yaml.YAMLError:
                meta = None
            if isinstance(meta, dict):
                _mutate_tree(data, meta)
                scan_yaml.write_text(_dump(meta), encoding="utf-8", errors="surrogatepass")
        _check_read(folder)


@FUZZ
@given(data=st.data())
def test_calibration_mutations(base: Path, data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as workdir:
        folder = _copy(base, workdir)
        calibration = yaml.safe_load((folder / "calibration.yaml").read_text())
        for _ in range(data.draw(st.integers(1, 2))):
            _mutate_tree(data, calibration)
        (folder / "calibration.yaml").write_text(_dump(calibration), encoding="utf-8", errors="surrogatepass")
        _check_read(folder)


@FUZZ
@given(data=st.data())
def test_yaml_text_mutations(base: Path, data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as workdir:
        folder = _copy(base, workdir)
        target = folder / data.draw(st.sampled_from(["scan.yaml", "calibration.yaml"]))
        text = target.read_bytes()
        action = data.draw(st.sampled_from(["cut", "insert", "replace", "bytes", "nest", "alias"]))
        at = data.draw(st.integers(0, len(text)))
        if action == "cut":
            text = text[:at]
        elif action == "insert":
            text = text[:at] + data.draw(st.text(max_size=10)).encode("utf-8", "surrogatepass") + text[at:]
        elif action == "replace":
            text = data.draw(st.text(max_size=60)).encode("utf-8", "surrogatepass")
        elif action == "bytes":
            text = text[:at] + data.draw(st.binary(min_size=1, max_size=8)) + text[at:]
        elif action == "nest":  # deeper than the YAML parser's recursion
            depth = data.draw(st.integers(10, 3000))
            text = b"format: 1\nprojector: " + b"[" * depth + b"]" * depth
        else:  # a billion-laughs value where the reader prints what it got
            text = (b"a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
                    b"c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
                    b"format: *d\n")
        target.write_bytes(text)
        _check_read(folder)
