"""On/off switch of an optional compiled CPU kernel (``setup.py`` builds them; the torch code is the reference).

Each kernel module keeps one :class:`NativeSwitch`: the kernel runs where it was
built and is not switched off, by ``switch.set(False)`` or by its environment
variable set to ``0`` (read once, at import).
"""

from __future__ import annotations

import os
from types import ModuleType

__all__ = ["NativeSwitch"]


class NativeSwitch:
    """Whether one compiled kernel is in use.

    Args:
        kernel: the imported extension module, or None when it was not built.
        env: the environment variable that switches it off with ``0``.
    """

    def __init__(self, kernel: ModuleType | None, env: str) -> None:
        self.kernel, self.env = kernel, env
        self.enabled = os.environ.get(env, "1") != "0"

    def available(self) -> bool:
        """Built at install time and not switched off."""
        return self.kernel is not None and self.enabled

    def set(self, enabled: bool) -> bool:
        """Switch the kernel on or off; returns the previous setting."""
        previous, self.enabled = self.enabled, bool(enabled)
        return previous
