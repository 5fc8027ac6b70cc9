"""Structured-light physics core: patterns, decoding, geometry (torch, batched, any device)."""

from .decode import *  # noqa: F401,F403  (names listed in decode.__all__)
from .decode import __all__ as _decode_all
from .geometry import *  # noqa: F401,F403
from .geometry import __all__ as _geometry_all
from .patterns import *  # noqa: F401,F403
from .patterns import __all__ as _patterns_all
from .exposure import fuse_exposures, select_exposure
from .io import Scan, ScanFormatError, read_calibration, read_scan, write_calibration, write_ply, write_scan

_io_all = ["Scan", "ScanFormatError", "read_scan", "write_scan", "read_calibration", "write_calibration",
           "write_ply", "fuse_exposures", "select_exposure"]
__all__ = [*_patterns_all, *_decode_all, *_geometry_all, *_io_all]
