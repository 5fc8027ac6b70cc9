"""Scan folder reader and writer (docs/scan_format.md, format 1).

A scan folder holds the camera images of one measurement and a ``scan.yaml``
saying what each image is. :func:`read_scan` is strict: anything missing, of
the wrong size, or contradictory raises :class:`ScanFormatError` naming the
file and the key; nothing is guessed or converted.

In memory a scan is a :class:`Scan`; its images, all float32 tensors in
``[0, 1]`` of the files' full scale (``2**bit_depth - 1``):

- ``phase_shift``: ``{name: (N, H, W)}``, parameters in ``sequences[name]``
- ``gray``: ``(bits, H, W)``, most significant bit first; ``gray_inverse``
  ``(bits, H, W)`` or None; ``complementary``, ``white``, ``black``: ``(H, W)``
  or None
- ``exposures``: list of :class:`Exposure` (the same image set at another
  exposure ``time`` relative to the main capture, whose time is 1.0; file
  names carry ``prefix``)
- ``calibration``: a ``geometry.Rig`` or None
- ``truth``: ``{"phase": (H, W) float32, "depth": (H, W) float32,
  "mask": (H, W) bool}``, any subset, simulator only
- ``bit_depth``: 8 or 16; ``meta``: the parsed ``scan.yaml`` (empty when the
  scan was built in memory); ``path``: the folder it was read from.

:func:`write_scan` writes the same structure back (canonical file names
unless ``sequences[name].files`` gives them), atomically: into a temporary
sibling folder that is renamed into place once complete.
"""

from __future__ import annotations

import errno
import math
import os
import reprlib
import shutil
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
import yaml
from PIL import Image

from src.utils.numbers import is_int, is_number
from src.utils.output_dirs import discard_partial, remove_stale_temporaries, temporary_sibling

from .calibration_io import CalibrationError, read_calibration, write_calibration
from .patterns import check_gray_capacity
from .ply import write_ply

__all__ = [
    "Capture",
    "Exposure",
    "PhaseShiftSpec",
    "Projector",
    "Scan",
    "ScanFormatError",
    "atomic_directory",
    "read_calibration",
    "read_image",
    "read_scan",
    "write_calibration",
    "write_image",
    "write_ply",
    "write_scan",
]

FORMAT_VERSION = 1
SCAN_FILE = "scan.yaml"
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp")
_SHORT_REPR = reprlib.Repr()
_SHORT_REPR.maxlevel, _SHORT_REPR.maxdict, _SHORT_REPR.maxlist, _SHORT_REPR.maxstring = 3, 4, 4, 80
_SHORT_REPR.maxlong, _SHORT_REPR.maxother = 40, 80
_MODES_BY_DEPTH = {"L": 8, "I;16": 16, "I;16L": 16, "I;16B": 16, "I;16N": 16}


class ScanFormatError(ValueError):
    """A scan folder that does not follow docs/scan_format.md; the message names the file and the key.

    The message is one line: control characters from file names or YAML values are escaped.
    """

    def __init__(self, message: str):
        super().__init__("".join(c if c.isprintable() else repr(c)[1:-1] for c in str(message)))


_TOP_KEYS = {"format", "projector", "phase_shift", "gray_code", "white", "black",
             "calibration", "exposures", "truth"}


@dataclass(kw_only=True)
class Projector:
    """Projector size in pixels and the coded axis (``"x"``: fringes vary along columns)."""

    width: int
    height: int
    axis: str = "x"

    @property
    def coded_width(self) -> int:
        """Projector pixels along the coded axis."""
        return self.width if self.axis == "x" else self.height


@dataclass(kw_only=True)
class PhaseShiftSpec:
    """Parameters of one phase-shift sequence; ``files`` as listed in scan.yaml (None: canonical)."""

    period: float
    offset: float = 0.0
    files: list[str] | None = None


@dataclass(kw_only=True)
class Capture:
    """One exposure's images, float32 in [0, 1]: ps ``(N, H, W)``, gray ``(bits, H, W)``, others ``(H, W)``."""

    phase_shift: dict[str, torch.Tensor]
    gray: torch.Tensor
    gray_inverse: torch.Tensor | None = None
    complementary: torch.Tensor | None = None
    white: torch.Tensor | None = None
    black: torch.Tensor | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the camera images."""
        return tuple(self.gray.shape[-2:])


@dataclass(kw_only=True)
class Exposure(Capture):
    """The scan's images at another exposure ``time`` (relative, main capture = 1.0)."""

    time: float
    prefix: str


@dataclass(kw_only=True)
class Scan(Capture):
    """A whole scan folder in memory (see the module docstring)."""

    projector: Projector
    sequences: dict[str, PhaseShiftSpec]
    calibration: Any = None  # geometry.Rig
    exposures: list[Exposure] = field(default_factory=list)
    truth: dict[str, np.ndarray] = field(default_factory=dict)
    bit_depth: int = 8
    meta: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def bits(self) -> int:
        """Number of Gray code bits (without the complementary bit)."""
        return int(self.gray.shape[0])

    @property
    def full_scale(self) -> float:
        """Largest code value of the image files (255 or 65535)."""
        return float(2**self.bit_depth - 1)


# --------------------------------------------------------------------------- images


def read_image(path: str | os.PathLike, key: str = "image") -> tuple[np.ndarray, int]:
    """Read a single-channel 8- or 16-bit image -> ``((H, W) float32 in [0, 1], bit_depth)``.

    Colour, palette, bilevel, float and 32-bit images are refused, not converted;
    a truncated or corrupt file is an error. ``key`` names the scan.yaml entry.
    """
    path = Path(path)
    _check_file(path, key)
    try:
        with Image.open(path) as img:
            _check_mode(path, key, img)
            img.load()
            _check_mode(path, key, img)  # some plugins settle the mode only once the data is read
            mode = img.mode
            raw = np.asarray(img)
    except ScanFormatError:
        raise
    except Exception as err:  # noqa: BLE001 - Pillow's plugins raise many types on corrupt data
        raise ScanFormatError(f"{path}: {key}: cannot read image ({_one_line(err)})") from None
    bit_depth = _MODES_BY_DEPTH[mode]
    if raw.ndim != 2:
        raise ScanFormatError(f"{path}: {key}: expected a 2-D image, got shape {raw.shape}")
    return raw.astype(np.float32) / np.float32(2**bit_depth - 1), bit_depth


def _image_header(path: Path, key: str) -> tuple[tuple[int, int], int]:
    """``((H, W), bit_depth)`` from the file's header, without decoding the pixels."""
    _check_file(path, key)
    try:
        with Image.open(path) as img:
            _check_mode(path, key, img)
            width, height = img.size
            mode = img.mode
    except ScanFormatError:
        raise
    except Exception as err:  # noqa: BLE001 - as in read_image
        raise ScanFormatError(f"{path}: {key}: cannot read image ({_one_line(err)})") from None
    return (height, width), _MODES_BY_DEPTH[mode]


def _check_mode(path: Path, key: str, img: Image.Image) -> None:
    if img.mode not in _MODES_BY_DEPTH:
        raise ScanFormatError(
            f"{path}: {key}: image mode {img.mode!r} ({len(img.getbands())} band(s)); "
            "expected a single-channel 8- or 16-bit image (colour images are refused, convert them yourself)"
        )


def _check_file(path: Path, key: str) -> None:
    """Raise unless ``path`` is a regular file; the message says what is there instead."""
    try:
        real = os.path.realpath(path, strict=True)
    except FileNotFoundError:
        if os.path.islink(path):
            raise ScanFormatError(f"{path}: {key}: broken symlink (points to {os.readlink(path)!r}, "
                                  "which does not exist)") from None
        raise ScanFormatError(f"{path}: {key}: file not found") from None
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise ScanFormatError(f"{path}: {key}: symlink loop (too many levels of symbolic links)") from None
        if err.errno == errno.ENOTDIR:
            raise ScanFormatError(f"{path}: {key}: file not found (a folder in its path is a file)") from None
        raise ScanFormatError(f"{path}: {key}: cannot access ({err.strerror})") from None
    if os.path.isdir(real):
        raise ScanFormatError(f"{path}: {key}: is a folder, not a file")
    if not os.path.isfile(real):
        raise ScanFormatError(f"{path}: {key}: not a regular file (a device, FIFO or socket)")


def _check_inside(root_real: str, path: Path, key: str) -> None:
    """Raise unless ``path`` is a regular file that lies inside the scan folder once symlinks are resolved."""
    _check_file(path, key)
    real = os.path.realpath(path)
    if os.path.commonpath([root_real, real]) != root_real:
        raise ScanFormatError(f"{path}: {key}: resolves to {real}, outside the scan folder {root_real} "
                              "(files must be inside it, through symlinks too)")


def _short(value: Any) -> str:
    """``repr(value)`` cut short: a YAML value can be a 400-digit integer or a deeply aliased list."""
    return _SHORT_REPR.repr(value)


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def write_image(path: str | os.PathLike, image: np.ndarray | torch.Tensor, bit_depth: int = 8) -> None:
    """Write ``(H, W)`` intensities in [0, 1] as a single-channel ``bit_depth``-bit image (by suffix)."""
    Image.fromarray(_image_codes(Path(path), image, bit_depth)).save(path)


def _image_codes(path: Path, image: np.ndarray | torch.Tensor, bit_depth: int) -> np.ndarray:
    """The integer codes ``write_image`` stores for ``image`` at ``path`` (checks shape, values, suffix)."""
    array = _as_numpy(image).astype(np.float64)
    if array.ndim != 2:
        raise ValueError(f"{path}: image must be (H, W), got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{path}: image contains NaN or inf")
    if bit_depth not in (8, 16):
        raise ValueError(f"{path}: bit_depth must be 8 or 16, got {bit_depth}")
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"{path}: unsupported image suffix, expected one of {IMAGE_SUFFIXES}")
    if bit_depth == 16 and path.suffix.lower() == ".bmp":
        raise ValueError(f"{path}: BMP cannot hold 16-bit single-channel images; use .png or .tiff")
    full = 2**bit_depth - 1
    return np.rint(np.clip(array, 0.0, 1.0) * full).astype(np.uint8 if bit_depth == 8 else np.uint16)


def _as_numpy(value: np.ndarray | torch.Tensor) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    return np.asarray(value)


# --------------------------------------------------------------------------- yaml helpers


class _Where:
    """Names the file and key of a scan.yaml entry in error messages."""

    def __init__(self, file: Path):
        self.file = file

    def error(self, key: str, message: str) -> ScanFormatError:
        return ScanFormatError(f"{self.file}: {key}: {message}" if key else f"{self.file}: {message}")

    def mapping(self, value: Any, key: str, allowed: set[str], required: set[str] = frozenset()) -> dict:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a mapping, got {type(value).__name__}")
        unknown = sorted(str(k) for k in value if k not in allowed)
        if unknown:
            raise self.error(key, f"unknown key(s) {unknown}; allowed: {sorted(allowed)}")
        for name in sorted(required):
            if name not in value:
                raise self.error(f"{key}.{name}" if key else name, "required key is missing")
        return value

    def integer(self, value: Any, key: str, minimum: int) -> int:
        if not is_int(value):
            raise self.error(key, f"expected an integer, got {_short(value)}")
        if value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {_short(value)}")
        return value

    def number(self, value: Any, key: str, positive: bool = False) -> float:
        if not is_number(value):
            raise self.error(key, f"expected a number, got {_short(value)}")
        try:
            finite = math.isfinite(value)
        except OverflowError:  # an integer beyond float range
            finite = False
        if not finite:
            raise self.error(key, f"must be finite, got {_short(value)}")
        if positive and value <= 0:
            raise self.error(key, f"must be > 0, got {_short(value)}")
        return float(value)

    def filename(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or not value:
            raise self.error(key, f"expected a file name, got {_short(value)}")
        if "\0" in value:
            raise self.error(key, f"file name {_short(value)} contains a NUL character")
        try:
            os.fsencode(value)
        except UnicodeEncodeError:
            raise self.error(key, f"file name {_short(value)} cannot be encoded for this file system") from None
        normal = os.path.normpath(value)
        if os.path.isabs(value) or normal == ".." or normal.startswith(".." + os.sep):
            raise self.error(key, f"file {_short(value)} must be inside the scan folder")
        return value

    def filenames(self, value: Any, key: str) -> list[str]:
        if not isinstance(value, list):
            raise self.error(key, f"expected a list of file names, got {type(value).__name__}")
        return [self.filename(v, f"{key}[{i}]") for i, v in enumerate(value)]


# --------------------------------------------------------------------------- reader


def read_scan(directory: str | os.PathLike) -> Scan:
    """Read and validate a scan folder (docs/scan_format.md, format 1) -> :class:`Scan`.

    Every file must lie inside the folder once symlinks are resolved. A file may be listed
    twice only for phase-shift frames of one exposure that show the same pattern (period,
    offset and shift ``2*pi*i/N`` agree); it is read once. All image headers are checked
    before any pixels are decoded, so a size or bit-depth mismatch names the odd file.
    Raises :class:`ScanFormatError` (one line, naming the file and the key) for anything else.
    """
    root = Path(directory)
    yaml_path = root / SCAN_FILE
    if not root.is_dir():
        raise ScanFormatError(f"{root}: scan folder not found" if not root.exists()
                              else f"{root}: not a folder (a scan is a folder holding scan.yaml)")
    if not os.path.lexists(yaml_path):
        raise ScanFormatError(f"{yaml_path}: scan.yaml not found in the scan folder")
    root_real = os.path.realpath(root)
    _check_inside(root_real, yaml_path, "scan.yaml")
    try:
        meta = yaml.safe_load(yaml_path.read_bytes().decode("utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise ScanFormatError(f"{yaml_path}: not valid YAML ({_one_line(err)})") from None
    except RecursionError:
        raise ScanFormatError(f"{yaml_path}: not valid YAML (nested too deeply)") from None
    except OSError as err:
        raise ScanFormatError(f"{yaml_path}: cannot read ({err.strerror})") from None
    where = _Where(yaml_path)
    if not isinstance(meta, dict):
        raise where.error("", f"expected a mapping of keys, got {type(meta).__name__}")
    if "format" not in meta:
        raise where.error("format", "required key is missing")
    version = meta["format"]
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise where.error("format", f"unknown format version {_short(version)}; this reader knows version {FORMAT_VERSION}")
    where.mapping(meta, "", _TOP_KEYS, {"projector", "phase_shift", "gray_code"})

    projector = _parse_projector(where, meta["projector"])
    sequences = _parse_sequences(where, meta["phase_shift"])
    layout = _parse_layout(where, meta, sequences)
    _check_gray_range(where, meta["gray_code"]["bits"], sequences, projector)
    exposures_meta = _parse_exposures(where, meta.get("exposures", []))
    prefixes = [""] + [p for _, p in exposures_meta]
    shared = _check_shared_files(where, root, layout, sequences, prefixes)

    images = _ImageLoader(root, root_real, shared)
    images.check(_image_files(layout, prefixes), lambda: _declared_camera_size(where, root, root_real, meta))
    main = images.capture(layout, sequences, prefix="")
    exposures = [Exposure(time=t, prefix=p, **images.capture(layout, sequences, prefix=p)) for t, p in exposures_meta]
    calibration = _read_scan_calibration(where, root, root_real, meta, projector, images.size)
    truth = _read_truth(where, root, root_real, meta.get("truth"), images.size)
    return Scan(
        **main,
        projector=projector,
        sequences=sequences,
        calibration=calibration,
        exposures=exposures,
        truth=truth,
        bit_depth=images.bit_depth,
        meta=meta,
        path=root,
    )


def _parse_projector(where: _Where, value: Any) -> Projector:
    where.mapping(value, "projector", {"width", "height", "axis"}, {"width", "height", "axis"})
    axis = value["axis"]
    if axis not in ("x", "y"):
        raise where.error("projector.axis", f"expected 'x' or 'y', got {_short(axis)}")
    return Projector(
        width=where.integer(value["width"], "projector.width", 1),
        height=where.integer(value["height"], "projector.height", 1),
        axis=axis,
    )


def _parse_sequences(where: _Where, value: Any) -> dict[str, PhaseShiftSpec]:
    if not isinstance(value, dict) or not value:
        raise where.error("phase_shift", "expected a mapping with at least one sequence")
    sequences = {}
    for name, entry in value.items():
        key = f"phase_shift.{name}"
        if not isinstance(name, str) or not name:
            raise where.error(key, "sequence names must be non-empty strings")
        where.mapping(entry, key, {"steps", "period", "offset", "files"}, {"steps", "period", "files"})
        steps = where.integer(entry["steps"], f"{key}.steps", 3)
        files = where.filenames(entry["files"], f"{key}.files")
        if len(files) != steps:
            raise where.error(f"{key}.files", f"lists {len(files)} file(s) but steps is {steps}")
        sequences[name] = PhaseShiftSpec(
            period=where.number(entry["period"], f"{key}.period", positive=True),
            offset=where.number(entry.get("offset", 0.0), f"{key}.offset"),
            files=files,
        )
    return sequences


def _parse_layout(where: _Where, meta: dict, sequences: dict[str, PhaseShiftSpec]) -> dict[str, Any]:
    """File names of every image kind: ``{key: name or [names]}`` with the scan.yaml key as dict key."""
    gray = where.mapping(meta["gray_code"], "gray_code", {"bits", "files", "inverse_files", "complementary"},
                         {"bits", "files"})
    bits = where.integer(gray["bits"], "gray_code.bits", 1)
    try:  # the pattern code's own range (width 1, period 1 always has the capacity)
        check_gray_capacity(1, 1.0, bits)
    except ValueError as err:
        raise where.error("gray_code.bits", str(err).removeprefix("bits: ")) from None
    layout: dict[str, Any] = {_sequence_key(n): s.files for n, s in sequences.items()}
    layout["gray_code.files"] = where.filenames(gray["files"], "gray_code.files")
    if len(layout["gray_code.files"]) != bits:
        raise where.error("gray_code.files", f"lists {len(layout['gray_code.files'])} file(s) but bits is {bits}")
    if "inverse_files" in gray:
        layout["gray_code.inverse_files"] = where.filenames(gray["inverse_files"], "gray_code.inverse_files")
        if len(layout["gray_code.inverse_files"]) != bits:
            raise where.error("gray_code.inverse_files",
                              f"lists {len(layout['gray_code.inverse_files'])} file(s) but bits is {bits}")
    if "complementary" in gray:
        layout["gray_code.complementary"] = where.filename(gray["complementary"], "gray_code.complementary")
    for key in ("white", "black"):
        if key in meta:
            layout[key] = where.filename(meta[key], key)
    return layout


def _sequence_key(name: str) -> str:
    return f"phase_shift.{name}.files"


def _check_gray_range(where: _Where, bits: int, sequences: dict[str, PhaseShiftSpec], projector: Projector) -> None:
    # Orders beyond 2**bits would alias: the code must span the whole coded width.
    for name, spec in sequences.items():
        if spec.period * 2**bits < projector.coded_width:
            raise where.error(
                "gray_code.bits",
                f"{bits} bits x period {spec.period:g} (phase_shift.{name}) = {spec.period * 2**bits:g} projector "
                f"pixels < coded width {projector.coded_width} (projector.{'width' if projector.axis == 'x' else 'height'})",
            )


def _parse_exposures(where: _Where, value: Any) -> list[tuple[float, str]]:
    if not isinstance(value, list):
        raise where.error("exposures", f"expected a list, got {type(value).__name__}")
    parsed: list[tuple[float, str]] = []
    for i, entry in enumerate(value):
        key = f"exposures[{i}]"
        where.mapping(entry, key, {"time", "prefix"}, {"time", "prefix"})
        time = where.number(entry["time"], f"{key}.time", positive=True)
        prefix = entry["prefix"]
        if not isinstance(prefix, str) or not prefix:
            raise where.error(f"{key}.prefix", f"expected a non-empty string, got {_short(prefix)}")
        where.filename(prefix + "x", f"{key}.prefix")
        if time == 1.0:
            raise where.error(f"{key}.time", "time 1.0 is the main capture's; exposures are other times")
        for t, p in parsed:
            if t == time or p == prefix:
                raise where.error(key, f"duplicates another exposure (time {t:g}, prefix {p!r})")
        parsed.append((time, prefix))
    return parsed


@dataclass(frozen=True)
class _Listing:
    """One scan.yaml entry naming a file, and the pattern its image shows (phase-shift frames only)."""

    label: str
    name: str
    prefix: str
    sequence: str | None = None
    period: float = 0.0
    offset: float = 0.0
    step: int = 0
    steps: int = 1

    def differences(self, other: "_Listing") -> list[str]:
        """Why the two entries cannot share one file; empty when they show the same image."""
        if self.prefix != other.prefix:
            return [f"they belong to different exposures (prefix {other.prefix!r} and {self.prefix!r})"]
        kinds = [e.label for e in (other, self) if e.sequence is None]
        if kinds:
            return [f"{kinds[0]} is not a phase-shift frame" if len(kinds) == 1
                    else f"{' and '.join(kinds)} are not phase-shift frames"]
        why = []
        if self.period != other.period:
            why.append(f"the period differs ({other.period:g} and {self.period:g})")
        if self.offset != other.offset:
            why.append(f"the offset differs ({other.offset:g} and {self.offset:g})")
        if Fraction(self.step, self.steps) != Fraction(other.step, other.steps):
            why.append(f"the shift differs (2*pi*{other.step}/{other.steps} and 2*pi*{self.step}/{self.steps})")
        return why


def _listings(layout: dict[str, Any], sequences: dict[str, PhaseShiftSpec], prefix: str) -> Iterator[_Listing]:
    by_key = {_sequence_key(n): n for n in sequences}
    for key, names in layout.items():
        for i, name in enumerate(names if isinstance(names, list) else [names]):
            label = f"{key}[{i}]" if isinstance(names, list) else key
            if prefix:
                label = f"{label} with prefix {prefix!r}"
            sequence = by_key.get(key)
            if sequence is None:
                yield _Listing(label=label, name=prefix + name, prefix=prefix)
            else:
                spec = sequences[sequence]
                yield _Listing(label=label, name=prefix + name, prefix=prefix, sequence=sequence,
                               period=spec.period, offset=spec.offset, step=i, steps=len(names))


def _check_shared_files(where: _Where, root: Path, layout: dict[str, Any], sequences: dict[str, PhaseShiftSpec],
                        prefixes: list[str]) -> set[str]:
    """Refuse a file listed twice unless both entries show the same pattern -> the shared files' real paths.

    A long capture's sub-sequences reuse its frames (frames 0, 4, 8 of a 12-step sequence are
    a 3-step one): phase-shift frames of one exposure may share a file when period, offset and
    shift ``2*pi*i/N`` agree. Any other repeat (white = black, a Gray image as a fringe) is a
    scan.yaml mistake. Paths compare after resolving symlinks, so a link is no way around it.
    """
    seen: dict[str, _Listing] = {}
    shared: set[str] = set()
    for prefix in prefixes:
        for entry in _listings(layout, sequences, prefix):
            real = os.path.normcase(os.path.realpath(root / entry.name))
            first = seen.setdefault(real, entry)
            if first is entry:
                continue
            why = entry.differences(first)
            if why:
                if os.path.normpath(first.name) == os.path.normpath(entry.name):
                    head = f"file {entry.name!r} is also listed as {first.label}"
                else:
                    head = f"file {entry.name!r} is the same file as {first.name!r} (symlinks resolved), listed as {first.label}"
                raise where.error(entry.label, f"{head}; entries may share a file only when they are frames of the "
                                  f"same phase-shift pattern (same period, offset and shift), but {', '.join(why)}")
            shared.add(real)
    return shared


def _image_files(layout: dict[str, Any], prefixes: list[str]) -> list[tuple[str, str]]:
    """``(file name with prefix, key)`` of every image of every exposure, in scan.yaml order."""
    files = []
    for prefix in prefixes:
        for key, names in layout.items():
            if isinstance(names, list):
                files += [(prefix + n, f"{key}[{i}]") for i, n in enumerate(names)]
            else:
                files.append((prefix + names, key))
    return files


class _ImageLoader:
    """Reads the images of a scan once each, after checking that size and bit depth agree across all files."""

    def __init__(self, root: Path, root_real: str, shared: set[str]):
        self.root = root
        self.root_real = root_real
        self.shared = shared
        self.size: tuple[int, int] | None = None
        self.bit_depth: int | None = None
        self._cache: dict[str, np.ndarray] = {}

    def check(self, files: list[tuple[str, str]], declared_size: Callable[[], tuple[int, int] | None]) -> None:
        """Read every header first, so a disagreement names the odd file, not whichever came second."""
        headers = []
        for name, key in files:
            path = self.root / name
            _check_inside(self.root_real, path, key)
            headers.append((name, key, *_image_header(path, key)))
        sizes = Counter(h[2] for h in headers)
        declared = declared_size() if len(sizes) > 1 else None
        self.size = declared if declared in sizes else sizes.most_common(1)[0][0]
        for name, key, size, _ in headers:
            if size != self.size:
                if declared in sizes:
                    reference = f"{_wh(declared)}, the camera.size in the scan's calibration"
                else:
                    reference = f"the majority's {_wh(self.size)} ({_majority(headers, 2, self.size)})"
                raise ScanFormatError(f"{self.root / name}: {key}: image size {_wh(size)} differs from {reference}")
        depths = Counter(h[3] for h in headers)
        self.bit_depth = depths.most_common(1)[0][0]
        for name, key, _, depth in headers:
            if depth != self.bit_depth:
                raise ScanFormatError(f"{self.root / name}: {key}: {depth}-bit image, but the scan's majority "
                                      f"({_majority(headers, 3, self.bit_depth)}) is {self.bit_depth}-bit")

    def load(self, name: str, key: str) -> torch.Tensor:
        path = self.root / name
        real = os.path.normcase(os.path.realpath(path))
        image = self._cache.get(real)
        if image is None:
            image, depth = read_image(path, key)
            if image.shape != self.size or depth != self.bit_depth:  # the file changed after its header was read
                raise ScanFormatError(f"{path}: {key}: {depth}-bit {_wh(image.shape)} image, but its header said "
                                      f"{self.bit_depth}-bit {_wh(self.size)}")
            if real in self.shared:
                self._cache[real] = image
        return torch.from_numpy(image)

    def stack(self, names: list[str], key: str, prefix: str) -> torch.Tensor:
        return torch.stack([self.load(prefix + n, f"{key}[{i}]") for i, n in enumerate(names)])

    def capture(self, layout: dict[str, Any], sequences: dict[str, PhaseShiftSpec], prefix: str) -> dict[str, Any]:
        images: dict[str, Any] = {"phase_shift": {}}
        for name in sequences:
            key = _sequence_key(name)
            images["phase_shift"][name] = self.stack(layout[key], key, prefix)
        images["gray"] = self.stack(layout["gray_code.files"], "gray_code.files", prefix)
        if "gray_code.inverse_files" in layout:
            images["gray_inverse"] = self.stack(layout["gray_code.inverse_files"], "gray_code.inverse_files", prefix)
        for key, attr in (("gray_code.complementary", "complementary"), ("white", "white"), ("black", "black")):
            if key in layout:
                images[attr] = self.load(prefix + layout[key], key)
        return images


def _wh(size: tuple[int, ...]) -> str:
    return f"{size[1]}x{size[0]}"


def _majority(headers: list[tuple], index: int, value: Any) -> str:
    """``"N images, e.g. <first name>"`` for the files whose header field ``index`` is ``value``."""
    names = [h[0] for h in headers if h[index] == value]
    return f"{len(names)} image(s), e.g. {names[0]}"


def _calibration_path(where: _Where, root: Path, root_real: str, meta: dict) -> Path:
    path = root / where.filename(meta["calibration"], "calibration")
    _check_inside(root_real, path, "calibration")
    return path


def _load_calibration(path: Path) -> Any:
    try:
        return read_calibration(path)
    except CalibrationError as err:
        raise ScanFormatError(str(err)) from None


def _declared_camera_size(where: _Where, root: Path, root_real: str, meta: dict) -> tuple[int, int] | None:
    """``(H, W)`` the scan's calibration gives the camera, or None (no calibration, or an invalid one)."""
    if "calibration" not in meta:
        return None
    try:
        width, height = _load_calibration(_calibration_path(where, root, root_real, meta)).camera.size
    except ScanFormatError:
        return None
    return int(height), int(width)


def _read_scan_calibration(where: _Where, root: Path, root_real: str, meta: dict, projector: Projector,
                           image_size: tuple[int, int]) -> Any:
    if "calibration" not in meta:
        return None
    path = _calibration_path(where, root, root_real, meta)
    rig = _load_calibration(path)
    height, width = image_size
    cam_size = tuple(int(v) for v in rig.camera.size)
    proj_size = tuple(int(v) for v in rig.projector.size)
    if cam_size != (width, height):
        raise ScanFormatError(f"{path}: camera.size {list(cam_size)} differs from the images' size [{width}, {height}]")
    if proj_size != (projector.width, projector.height):
        raise ScanFormatError(
            f"{path}: projector.size {list(proj_size)} differs from scan.yaml projector "
            f"[{projector.width}, {projector.height}]"
        )
    return rig


def _read_truth(where: _Where, root: Path, root_real: str, value: Any,
                image_size: tuple[int, int]) -> dict[str, np.ndarray]:
    if value is None:
        return {}
    where.mapping(value, "truth", {"phase", "depth", "mask"})
    truth: dict[str, np.ndarray] = {}
    for key in ("phase", "depth"):
        if key in value:
            path = root / where.filename(value[key], f"truth.{key}")
            _check_inside(root_real, path, f"truth.{key}")
            truth[key] = _read_truth_array(path, f"truth.{key}", image_size)
    if "mask" in value:
        path = root / where.filename(value["mask"], "truth.mask")
        _check_inside(root_real, path, "truth.mask")
        mask, _ = read_image(path, "truth.mask")
        if mask.shape != image_size:
            raise ScanFormatError(f"{path}: truth.mask: shape {mask.shape} differs from the images' {image_size}")
        truth["mask"] = mask > 0.5
    return truth


def _read_truth_array(path: Path, key: str, image_size: tuple[int, int]) -> np.ndarray:
    _check_file(path, key)
    try:
        array = np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 - a corrupt .npy header makes numpy raise many types
        raise ScanFormatError(f"{path}: {key}: cannot read .npy ({_one_line(err)})") from None
    if not isinstance(array, np.ndarray):  # an .npz archive loads as a lazy NpzFile
        array.close()
        raise ScanFormatError(f"{path}: {key}: expected a .npy array, got an .npz archive")
    if array.shape != image_size or array.dtype.kind != "f":
        raise ScanFormatError(f"{path}: {key}: expected a float array of shape {image_size}, "
                              f"got {array.dtype} {array.shape}")
    return array.astype(np.float32)


# --------------------------------------------------------------------------- writer


_SCAN_WRITER = "scan"  # the tool name in write_scan's temporary folders


@contextmanager
def atomic_directory(target: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling folder that replaces ``target`` once the block completes.

    A non-empty ``target`` is refused (``FileExistsError``) unless ``overwrite``;
    then the old folder survives until the new one is complete. On an exception
    the temporary folder (and any parent folders created for it) is removed.
    """
    target = Path(os.path.abspath(target))
    check_output_dir(target, overwrite)
    created = [p for p in reversed(target.parents) if not p.exists()]
    target.parent.mkdir(parents=True, exist_ok=True)
    # Named as output_dirs names its temporaries (tool "scan", with the writer's pid), so the next
    # write of the same folder recognises and removes what a killed writer left behind.
    remove_stale_temporaries(target, _SCAN_WRITER)
    tmp = temporary_sibling(target, _SCAN_WRITER)
    tmp.mkdir()
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        _swap_into_place(tmp, target, overwrite)
    except BaseException:
        discard_partial(tmp, created)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_output_dir(target: Path, overwrite: bool) -> None:
    """Raise unless ``target`` can take a new result (absent, empty folder, or ``overwrite``)."""
    if target.exists() and not target.is_dir():
        raise FileExistsError(f"{target}: output path exists and is not a folder")
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise FileExistsError(f"{target}: output folder is not empty (pass overwrite=true to replace it)")


def _swap_into_place(tmp: Path, target: Path, overwrite: bool) -> None:
    if not target.exists():
        os.rename(tmp, target)
        return
    check_output_dir(target, overwrite)
    if not any(target.iterdir()):
        os.rmdir(target)
        os.rename(tmp, target)
        return
    old = temporary_sibling(target, _SCAN_WRITER, old=True)
    os.rename(target, old)
    os.rename(tmp, target)
    shutil.rmtree(old, ignore_errors=True)


def write_scan(directory: str | os.PathLike, scan: Scan, image_format: str = "png", overwrite: bool = False) -> Path:
    """Write ``scan`` as a scan folder (format 1) through a temporary folder; returns the folder.

    File names are canonical (``<seq>_00.png``, ``gc_00.png``, ``gci_00.png``,
    ``gc_comp.png``, ``white.png``, ``black.png``, ``truth_*.npy``), except phase-shift
    files given in ``scan.sequences[name].files``. The result is re-read with
    :func:`read_scan` before it is moved into place, so an invalid scan is never written.
    Phase-shift sequences may list the same file for frames of the same pattern (see
    :func:`read_scan`); it is written once, and refused if the frames' images differ.
    """
    suffix = "." + image_format.lower().lstrip(".")
    if suffix not in IMAGE_SUFFIXES:
        raise ValueError(f"image_format must be one of {IMAGE_SUFFIXES}, got {image_format!r}")
    meta, files = _scan_layout(scan, suffix)
    with atomic_directory(directory, overwrite=overwrite) as tmp:
        listed = Counter(n for names in files["phase_shift"].values() for n in names)
        written: dict[str, np.ndarray] = {}  # codes of the files listed more than once
        for capture, prefix in [(scan, "")] + [(e, e.prefix) for e in scan.exposures]:
            for name, image in _capture_images(capture, files):
                path = tmp / (prefix + name)
                codes = _image_codes(path, image, scan.bit_depth)
                if prefix + name in written:
                    if not np.array_equal(written[prefix + name], codes):
                        raise ValueError(f"{prefix + name}: listed for two phase-shift frames whose images differ")
                    continue
                if listed[name] > 1:
                    written[prefix + name] = codes
                path.parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(codes).save(path)
        if scan.calibration is not None:
            write_calibration(tmp / meta["calibration"], scan.calibration)
        _write_truth(tmp, scan.truth, meta.get("truth", {}))
        (tmp / SCAN_FILE).write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
        read_scan(tmp)  # refuse to publish a scan the reader would reject
    return Path(directory)


def _scan_layout(scan: Scan, suffix: str) -> tuple[dict, dict[str, Any]]:
    """scan.yaml content and ``{image kind: file name(s)}`` for ``scan``."""
    files: dict[str, Any] = {"phase_shift": {}}
    meta: dict[str, Any] = {
        "format": FORMAT_VERSION,
        "projector": {"width": scan.projector.width, "height": scan.projector.height, "axis": scan.projector.axis},
        "phase_shift": {},
    }
    for name, frames in scan.phase_shift.items():
        spec = scan.sequences[name]
        names = spec.files or [f"{name}_{i:02d}{suffix}" for i in range(frames.shape[0])]
        files["phase_shift"][name] = names
        meta["phase_shift"][name] = {"steps": int(frames.shape[0]), "period": _plain(spec.period),
                                     "offset": float(spec.offset), "files": list(names)}
    files["gray"] = [f"gc_{b:02d}{suffix}" for b in range(scan.bits)]
    meta["gray_code"] = {"bits": scan.bits, "files": files["gray"]}
    if scan.gray_inverse is not None:
        files["gray_inverse"] = [f"gci_{b:02d}{suffix}" for b in range(scan.bits)]
        meta["gray_code"]["inverse_files"] = files["gray_inverse"]
    if scan.complementary is not None:
        files["complementary"] = meta["gray_code"]["complementary"] = f"gc_comp{suffix}"
    for kind in ("white", "black"):
        if getattr(scan, kind) is not None:
            files[kind] = meta[kind] = f"{kind}{suffix}"
    if scan.calibration is not None:
        meta["calibration"] = "calibration.yaml"
    if scan.exposures:
        meta["exposures"] = [{"time": float(e.time), "prefix": e.prefix} for e in scan.exposures]
    if scan.truth:
        unknown = set(scan.truth) - {"phase", "depth", "mask"}
        if unknown:
            raise ValueError(f"scan.truth: unknown key(s) {sorted(unknown)}; allowed: phase, depth, mask")
        meta["truth"] = {k: (f"truth_{k}.npy" if k != "mask" else "truth_mask.png") for k in scan.truth}
    return meta, files


def _plain(value: float) -> int | float:
    return int(value) if float(value).is_integer() else float(value)


def _capture_images(capture: Capture, files: dict[str, Any]) -> Iterator[tuple[str, torch.Tensor]]:
    for name, frames in capture.phase_shift.items():
        if name not in files["phase_shift"]:
            raise ValueError(f"exposure sequence {name!r} is not in the main capture")
        yield from zip(files["phase_shift"][name], frames)
    if set(capture.phase_shift) != set(files["phase_shift"]):
        raise ValueError(f"exposure has sequences {sorted(capture.phase_shift)}, main capture {sorted(files['phase_shift'])}")
    yield from zip(files["gray"], capture.gray)
    for kind in ("gray_inverse", "complementary", "white", "black"):
        image = getattr(capture, kind)
        if (image is None) != (kind not in files):
            raise ValueError(f"{kind}: every exposure must carry the same image kinds as the main capture")
        if image is None:
            continue
        if kind == "gray_inverse":
            yield from zip(files[kind], image)
        else:
            yield files[kind], image


def _write_truth(tmp: Path, truth: dict[str, Any], names: dict[str, str]) -> None:
    for key, name in names.items():
        value = _as_numpy(truth[key])
        if key == "mask":
            write_image(tmp / name, value.astype(bool).astype(np.float32), 8)
        else:
            np.save(tmp / name, value.astype(np.float32))
