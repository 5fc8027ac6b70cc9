"""Keep the memory a render frees for the next render (glibc malloc), instead of handing it back to the OS.

A 256x256 scene allocates some 30 MB of temporaries (patterns, radiance maps,
frames) and frees them again. glibc serves blocks of 128 kB and more with a
fresh ``mmap`` and returns them with ``munmap``, so every scene faults all of
those pages in anew, zero-filled by the kernel: about 4500 page faults per scene,
15-25 ms on the small VM the twin is benchmarked on, a quarter of a scene's cost
(``benchmarks/simulate.py``). :func:`retain_freed_memory` raises the mmap
threshold and the trim threshold so freed blocks stay in the heap and are reused
without a fault. It changes no result, only where memory comes from; the process
keeps its peak heap (a few hundred MB for the twin) until it exits.

On by default for CPU renders (``TwinRenderer``), once per process; off with
``SHINYSCAN_RETAIN_HEAP=0``. Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import os
import sys

__all__ = ["retain_freed_memory"]

_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3  # glibc's mallopt parameters
_MMAP_THRESHOLD = 64 << 20  # blocks below this come from the heap (a render's largest buffer is ~20 MB)
_TRIM_THRESHOLD = 1 << 30  # free heap kept before returning any to the OS
_TOP_PAD = 64 << 20  # heap growth per extension

_state: bool | None = None


def retain_freed_memory() -> bool:
    """Tune glibc malloc to reuse freed memory (see module docstring); True when it is in effect.

    Idempotent; ``SHINYSCAN_RETAIN_HEAP=0`` leaves malloc as it is.
    """
    global _state
    if _state is not None:
        return _state
    _state = False
    if os.environ.get("SHINYSCAN_RETAIN_HEAP", "1") == "0" or not sys.platform.startswith("linux"):
        return _state
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return _state
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    _state = all(mallopt(param, value) == 1 for param, value in (
        (_M_MMAP_THRESHOLD, _MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, _TRIM_THRESHOLD), (_M_TOP_PAD, _TOP_PAD)))
    return _state
