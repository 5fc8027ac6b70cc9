"""Type checks for option values read from configs: a bool is not a number here.

Python counts ``True`` as the int ``1``, so ``isinstance(True, int)`` holds and a config's ``radius:
true`` would pass as a radius of one pixel. Every option check asks these instead.
"""
from __future__ import annotations

from typing import Any

__all__ = ["is_int", "is_number"]


def is_int(value: Any) -> bool:
    """An ``int`` that is not a ``bool``."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An ``int`` or ``float`` that is not a ``bool`` (NaN and inf included: check finiteness apart)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)
