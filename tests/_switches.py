"""The compiled kernels in tests: skip where one is not in use, run code with one switched off.

A test that compares a kernel with its torch reference asks :func:`require_kernel` first: where
the kernel was not built (no C compiler at install) or is switched off by its environment
variable, it skips with that reason instead of comparing the torch code with itself.
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Callable, Iterator

import pytest

from src.utils.kernels import KERNELS, Kernel

# Parameters of a test that runs with a kernel on and off (``kernel_setting``).
ON_OFF = pytest.mark.parametrize("kernel_on", [True, False], ids=["compiled", "torch"])


def require_kernel(name: str) -> Kernel:
    """The registry entry of kernel ``name``; skips the test where the kernel is not in use."""
    kernel = KERNELS[name]
    if not kernel.built:
        pytest.skip(f"the compiled {name} kernel ({kernel.module_name}) was not built (setup.py build_ext needs a C "
                    "compiler)")
    if not kernel.available():
        pytest.skip(f"the compiled {name} kernel is switched off ({kernel.env}=0)")
    return kernel


@contextmanager
def kernel_setting(name: str, enabled: bool) -> Iterator[Kernel]:
    """Kernel ``name`` switched on (skipping where it is not in use) or off for the block."""
    kernel = require_kernel(name) if enabled else KERNELS[name]
    previous = kernel.set_enabled(enabled)
    try:
        yield kernel
    finally:
        kernel.set_enabled(previous)


def with_kernel_off(name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` with kernel ``name`` switched off; the previous setting comes back after."""
    with kernel_setting(name, False):
        return fn(*args, **kwargs)
