"""On/off switch of an optional compiled CPU kernel (``setup.py`` builds them; the torch code is the reference).

Each kernel module keeps one :class:`NativeSwitch`: the kernel runs where it was
built and is not switched off, by ``switch.set(False)`` or by its environment
variable set to ``0`` (read once, at import).
"""

from __future__ import annotations

import os
from types import ModuleType

import torch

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

    def takes(self, *tensors: torch.Tensor | None) -> bool:
        """Available, and every tensor (None: absent, skipped) float32 on the CPU, non-empty (an
        empty tensor has no buffer address to pass) and needing no gradient."""
        return self.available() and all(
            t is None or (t.device.type == "cpu" and t.dtype == torch.float32 and t.numel() > 0
                          and not (t.requires_grad and torch.is_grad_enabled()))
            for t in tensors)
