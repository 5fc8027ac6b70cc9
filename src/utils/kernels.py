"""The optional compiled CPU kernels behind one registry, and checked calls into them.

``setup.py`` builds five plain C extensions (no torch headers); the torch code beside
each is the reference, and every kernel is optional. Each is one :class:`Kernel` entry
of :data:`KERNELS`:

- ``available()``: built at install time and not switched off, by
  ``set_enabled(False)`` or by its environment variable set to ``0`` (read once, at import);
- ``accepts(*tensors)``: available, and the tensors are ones a kernel can take (the one
  on/off predicate every wrapper asks);
- ``function(name, *args)``: a :class:`KernelFunction`, the declarative signature of one
  C entry point.

The C functions read raw buffer addresses, so a swapped or mis-shaped argument would
corrupt memory silently. A :class:`KernelFunction` is called with keyword arguments
only; it checks every tensor's dtype, device, shape and memory layout against the
signature, binds the named sizes (``"B"``, ``"H"``...) consistently across arguments,
and derives the counts and strides the C side receives from the tensors themselves, so
a wrong call raises a ``TypeError``/``ValueError`` naming the argument before any
address passes.
"""

from __future__ import annotations

import importlib
import math
import os
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Callable, Iterator, Sequence, Union

import torch
from torch import Tensor

from .numbers import is_int, is_number

__all__ = ["Buffer", "Const", "Dim", "Float", "Floats", "Int", "IsDtype", "KERNELS", "Kernel", "KernelFunction",
           "KernelRegistry", "Size", "Stride", "Threads"]

Size = Union[int, str]  # a fixed size, or a name bound across the arguments of one call ("*": any)


@dataclass(frozen=True)
class Buffer:
    """A tensor argument: its address passes (0 where ``optional`` and None).

    Args:
        name: the keyword the caller passes.
        dtype: the dtype (or dtypes) the C side reads.
        shape: one entry per dimension: an int, a size name bound across the call, or ``"*"``.
        dense_from: dimensions from this one on must be laid out densely (C order; size-1
            dimensions ignored); the strides of the dimensions before it pass as :class:`Stride`.
        optional: None is allowed (address 0).
    """

    name: str
    dtype: torch.dtype | tuple[torch.dtype, ...]
    shape: tuple[Size, ...]
    dense_from: int = 0
    optional: bool = False


@dataclass(frozen=True)
class Stride:
    """The element stride of dimension ``dim`` of buffer ``of`` (0 where that buffer is None)."""

    of: str
    dim: int


@dataclass(frozen=True)
class Dim:
    """The product of bound size names (e.g. ``Dim("H", "W")``: pixels per plane)."""

    names: tuple[str, ...]

    def __init__(self, *names: str) -> None:
        object.__setattr__(self, "names", names)


@dataclass(frozen=True)
class Int:
    """An integer the caller passes, within ``[low, high]`` (None: unbounded)."""

    name: str
    low: int | None = None
    high: int | None = None


@dataclass(frozen=True)
class Float:
    """A float the caller passes."""

    name: str


@dataclass(frozen=True)
class Floats:
    """A tuple of floats (or ints with ``integer``) whose length is ``length`` (an int, a size name or a
    :class:`Dim`; None: any)."""

    name: str
    length: Size | Dim | None = None
    per: int = 1
    integer: bool = False


@dataclass(frozen=True)
class Size:
    """The size of dimension ``dim`` of buffer ``of`` (0 where that buffer is None)."""

    of: str
    dim: int


@dataclass(frozen=True)
class Const:
    """A fixed value the C signature has in this place (e.g. a mode one wrapper never changes)."""

    value: int | float


@dataclass(frozen=True)
class IsDtype:
    """1 where buffer ``of`` has dtype ``dtype``, else 0 (a kernel that writes either of two dtypes)."""

    of: str
    dtype: torch.dtype


@dataclass(frozen=True)
class Threads:
    """``torch.get_num_threads()``: the kernel's worker count."""


Spec = Union[Buffer, Stride, Size, Const, Dim, IsDtype, Int, Float, Floats, Threads]


def _dense(t: Tensor, first: int) -> bool:
    """Dimensions ``first..`` of ``t`` laid out densely in C order (size-1 dimensions may have any stride)."""
    expected = 1
    for size, stride in zip(reversed(t.shape[first:]), reversed(t.stride()[first:])):
        if size != 1 and stride != expected:
            return False
        expected *= size
    return True


class KernelFunction:
    """One C entry point of a kernel with its argument signature; call it with keyword arguments.

    Args:
        kernel: the registry entry the function belongs to.
        name: the C function's name in the extension module.
        args: the positional C arguments, in order (:class:`Buffer`, :class:`Stride`, :class:`Size`,
            :class:`Const`, :class:`Dim`, :class:`IsDtype`, :class:`Int`, :class:`Float`, :class:`Floats`,
            :class:`Threads`).
    """

    def __init__(self, kernel: "Kernel", name: str, args: Sequence[Spec]) -> None:
        self.kernel, self.name, self.args = kernel, name, tuple(args)
        self._keywords = {a.name for a in self.args if isinstance(a, (Buffer, Int, Float, Floats))}

    @property
    def label(self) -> str:
        return f"{self.kernel.name}.{self.name}"

    def check(self, **kwargs: Any) -> tuple[list[Any], dict[str, int]]:
        """The C arguments of a call, after every check; also the bound sizes. Raises on a wrong call."""
        unknown, missing = set(kwargs) - self._keywords, self._keywords - set(kwargs)
        if unknown or missing:
            raise TypeError(f"{self.label}: unexpected arguments {sorted(unknown)}, missing {sorted(missing)}")
        sizes: dict[str, int] = {}
        buffers = {a.name: self._check_buffer(a, kwargs[a.name], sizes) for a in self.args if isinstance(a, Buffer)}
        return [self._value(a, kwargs, buffers, sizes) for a in self.args], sizes

    def __call__(self, **kwargs: Any) -> Any:
        """Check the arguments, then run the C function (the kernel must be available)."""
        values, _ = self.check(**kwargs)
        module = self.kernel.require()
        return getattr(module, self.name)(*values)

    def _check_buffer(self, spec: Buffer, t: Any, sizes: dict[str, int]) -> Tensor | None:
        where = f"{self.label}: {spec.name}"
        if t is None:
            if not spec.optional:
                raise TypeError(f"{where} is required, got None")
            return None
        if not isinstance(t, Tensor):
            raise TypeError(f"{where} must be a tensor, got {type(t).__name__}")
        dtypes = spec.dtype if isinstance(spec.dtype, tuple) else (spec.dtype,)
        if t.dtype not in dtypes:
            raise TypeError(f"{where} must be {' or '.join(str(d) for d in dtypes)}, got {t.dtype}")
        if not t.is_cpu:
            raise ValueError(f"{where} must be on the CPU, got {t.device}")
        if t.ndim != len(spec.shape):
            raise ValueError(f"{where} must be {self._shape(spec)}, got {tuple(t.shape)}")
        for size, want in zip(t.shape, spec.shape):
            if want == "*":
                continue
            bound = want if isinstance(want, int) else sizes.setdefault(want, size)
            if size != bound:
                raise ValueError(f"{where} must be {self._shape(spec)} with {self._bound(sizes)}, got {tuple(t.shape)}")
        if not (t.is_contiguous() if spec.dense_from == 0 else _dense(t, spec.dense_from)):
            layout = "contiguous" if spec.dense_from == 0 else f"contiguous from dimension {spec.dense_from}"
            raise ValueError(f"{where} must be {layout}, got strides {t.stride()} for shape {tuple(t.shape)}")
        if t.requires_grad and torch.is_grad_enabled():
            raise ValueError(f"{where} needs a gradient, which the kernel cannot give")
        if t.is_neg():  # a lazily negated view: its buffer holds the values un-negated
            raise ValueError(f"{where} is a negated view; resolve it first (.resolve_neg())")
        return t

    def _value(self, spec: Spec, kwargs: dict, buffers: dict[str, Tensor | None], sizes: dict[str, int]) -> Any:
        if isinstance(spec, Buffer):
            t = buffers[spec.name]
            return 0 if t is None or t.numel() == 0 else t.data_ptr()
        if isinstance(spec, Stride):
            t = buffers[spec.of]
            return 0 if t is None else t.stride(spec.dim)
        if isinstance(spec, Size):
            t = buffers[spec.of]
            return 0 if t is None else t.shape[spec.dim]
        if isinstance(spec, Const):
            return spec.value
        if isinstance(spec, Dim):
            return math.prod(self._size(n, sizes) for n in spec.names)
        if isinstance(spec, IsDtype):
            t = buffers[spec.of]
            return int(t is not None and t.dtype == spec.dtype)
        if isinstance(spec, Threads):
            return torch.get_num_threads()
        value = kwargs[spec.name]
        if isinstance(spec, Int):
            if not is_int(value):
                raise TypeError(f"{self.label}: {spec.name} must be an int, got {type(value).__name__}")
            if (spec.low is not None and value < spec.low) or (spec.high is not None and value > spec.high):
                raise ValueError(f"{self.label}: {spec.name} must lie in [{spec.low}, {spec.high}], got {value}")
            return value
        if isinstance(spec, Float):
            if not is_number(value):
                raise TypeError(f"{self.label}: {spec.name} must be a float, got {type(value).__name__}")
            return float(value)
        values = tuple(int(v) if spec.integer else float(v) for v in value)
        if spec.length is not None:
            want = spec.length if isinstance(spec.length, int) else (
                math.prod(self._size(n, sizes) for n in spec.length.names) if isinstance(spec.length, Dim)
                else self._size(spec.length, sizes))
            if len(values) != want * spec.per:
                raise ValueError(f"{self.label}: {spec.name} must hold {want * spec.per} values, got {len(values)}")
        return values

    def _size(self, name: str, sizes: dict[str, int]) -> int:
        if name not in sizes:
            raise ValueError(f"{self.label}: size {name!r} is bound by no buffer of this call (optional ones None?)")
        return sizes[name]

    @staticmethod
    def _shape(spec: Buffer) -> str:
        return "(" + ", ".join(str(s) for s in spec.shape) + ")"

    @staticmethod
    def _bound(sizes: dict[str, int]) -> str:
        return ", ".join(f"{k}={v}" for k, v in sizes.items()) or "no size bound yet"


@dataclass
class Kernel:
    """One compiled kernel: its extension module (None: not built) and its on/off setting.

    Args:
        name: the registry key (``"decode"``, ``"sensor"``...).
        module_name: the extension's import path.
        env: the environment variable that switches it off with ``0``.
        module: the imported extension, or None.
    """

    name: str
    module_name: str
    env: str
    module: ModuleType | None = None
    enabled: bool = True
    functions: list[KernelFunction] = field(default_factory=list)

    @property
    def built(self) -> bool:
        """The extension was built at install time (``setup.py``)."""
        return self.module is not None

    def available(self) -> bool:
        """Built and not switched off."""
        return self.module is not None and self.enabled

    def set_enabled(self, enabled: bool) -> bool:
        """Switch the kernel on or off (switching on a kernel that was not built changes nothing);
        returns the previous setting."""
        previous, self.enabled = self.enabled, bool(enabled)
        return previous

    def accepts(self, *tensors: Tensor | None, dtype: torch.dtype = torch.float32) -> bool:
        """Available, and every tensor (None: absent, skipped) is ``dtype`` on the CPU, non-empty (an
        empty tensor has no buffer) and needs no gradient. Layout is not part of it: the
        wrappers make their inputs contiguous and the signature checks it."""
        return self.available() and all(
            t is None or (t.device.type == "cpu" and t.dtype == dtype and t.numel() > 0
                          and not (t.requires_grad and torch.is_grad_enabled()))
            for t in tensors)

    def require(self) -> ModuleType:
        """The extension module; raises ``RuntimeError`` where the kernel is not available."""
        if not self.available():
            why = "switched off" if self.module is not None else "not built (setup.py build_ext needs a C compiler)"
            raise RuntimeError(f"the compiled {self.name} kernel ({self.module_name}) is {why}")
        return self.module

    def function(self, name: str, *args: Spec) -> KernelFunction:
        """Declare the signature of C function ``name``; returns the checked callable."""
        fn = KernelFunction(self, name, args)
        self.functions.append(fn)
        return fn


class KernelRegistry:
    """Every compiled kernel by name (:data:`KERNELS`)."""

    def __init__(self, load: Callable[[str], ModuleType] = importlib.import_module) -> None:
        self._kernels: dict[str, Kernel] = {}
        self._load = load

    def register(self, name: str, module_name: str, env: str) -> Kernel:
        """Import the extension ``module_name`` if it was built and add its entry (once per name)."""
        if name in self._kernels:
            raise ValueError(f"kernel {name!r} is registered already (by {self._kernels[name].module_name})")
        try:
            module = self._load(module_name)
        except ImportError:  # built by `pip install -e .` where a C compiler exists
            module = None
        kernel = Kernel(name, module_name, env, module, os.environ.get(env, "1") != "0")
        self._kernels[name] = kernel
        return kernel

    def __getitem__(self, name: str) -> Kernel:
        try:
            return self._kernels[name]
        except KeyError:
            raise KeyError(f"no compiled kernel {name!r}; registered: {sorted(self._kernels)}") from None

    def __iter__(self) -> Iterator[Kernel]:
        return iter(self._kernels.values())

    def __len__(self) -> int:
        return len(self._kernels)


KERNELS = KernelRegistry()
