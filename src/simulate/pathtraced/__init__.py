"""The path-traced validation twin: the fast twin's scenes rendered by Mitsuba 3 (docs/pathtraced.md).

Optional: ``pip install -e ".[pathtraced]"``. Importing this package needs no
Mitsuba; :func:`backend.available` says whether it is installed, and
rendering without it raises :class:`backend.MitsubaMissing` naming the extra.
"""

from .backend import MitsubaMissing, available, missing_reason
from .config import METALS, PathTracedConfig

__all__ = ["METALS", "MitsubaMissing", "PathTracedConfig", "available", "missing_reason"]
