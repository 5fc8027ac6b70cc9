"""Structured-light physics core: patterns, decoding, geometry (torch, batched, any device)."""

from .decode import *  # noqa: F401,F403  (names listed in decode.__all__)
from .decode import __all__ as _decode_all
from .geometry import *  # noqa: F401,F403
from .geometry import __all__ as _geometry_all
from .patterns import *  # noqa: F401,F403
from .patterns import __all__ as _patterns_all

__all__ = [*_patterns_all, *_decode_all, *_geometry_all]
