"""Mitsuba 3 as an optional backend: import, variant choice, a clear error where it is missing.

``auto`` picks ``llvm_ad_rgb`` where its JIT works on this machine (it needs a
libLLVM Mitsuba accepts, e.g. Debian's ``libllvm19``) and ``scalar_rgb``
otherwise, which needs no system library. A broken LLVM can abort the whole
process inside the JIT, so the LLVM variant is tried once in a child process
and the answer is kept for the process (``SHINYSCAN_MITSUBA_VARIANT`` forces
one).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

__all__ = ["MitsubaMissing", "available", "load", "missing_reason"]

_PROBE = ("import mitsuba as mi; mi.set_variant('llvm_ad_rgb'); "
          "s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'path'}, "
          "'sensor': {'type': 'perspective', 'film': {'type': 'hdrfilm', 'width': 4, 'height': 4}}, "
          "'e': {'type': 'constant'}, 'b': {'type': 'sphere', 'center': [0, 0, 3]}}); "
          "import numpy; numpy.array(mi.render(s, spp=1))")


class MitsubaMissing(RuntimeError):
    """Mitsuba 3 is not installed; the message says how to install it."""


def missing_reason() -> str | None:
    """None when Mitsuba imports, else why not and how to install it."""
    try:
        import mitsuba  # noqa: F401
    except ImportError as err:
        return f"the path-traced twin needs Mitsuba 3: pip install -e \".[pathtraced]\" ({err})"
    return None


def available() -> bool:
    """Whether Mitsuba 3 imports."""
    return missing_reason() is None


@functools.lru_cache(maxsize=1)
def _llvm_works() -> bool:
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def load(variant: str = "auto"):
    """The ``mitsuba`` module with ``variant`` set (``auto``: see module docstring)."""
    reason = missing_reason()
    if reason is not None:
        raise MitsubaMissing(reason)
    import mitsuba as mi

    variant = os.environ.get("SHINYSCAN_MITSUBA_VARIANT", variant)
    if variant == "auto":
        variant = "llvm_ad_rgb" if "llvm_ad_rgb" in mi.variants() and _llvm_works() else "scalar_rgb"
    if variant not in mi.variants():
        raise ValueError(f"pathtraced.variant: {variant!r} is not a Mitsuba variant here; expected auto or one of "
                         f"{mi.variants()}")
    if not variant.endswith("_rgb"):
        raise ValueError(f"pathtraced.variant: {variant!r}: the twin packs three patterns into the RGB channels, so "
                         "it needs an *_rgb variant")
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi
