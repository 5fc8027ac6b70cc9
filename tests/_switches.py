"""Running code with one compiled kernel switched off (its torch reference), for the kernel tests."""
from __future__ import annotations

from typing import Any, Callable


def with_kernel_off(set_native: Callable[[bool], bool], fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` with ``set_native(False)`` in effect; the previous setting comes back after."""
    previous = set_native(False)
    try:
        return fn(*args, **kwargs)
    finally:
        set_native(previous)
