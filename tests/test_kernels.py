"""The registry of compiled kernels and the checked boundary of every C entry point (``src/utils/kernels.py``).

Every entry point is called with a wrong dtype, a non-contiguous tensor, a wrong shape and
swapped arguments: each must raise a Python error before any address reaches C. The
arguments are built from the declared signatures, so a new entry point is covered too.
"""
from __future__ import annotations

import itertools
import shlex
import shutil
import sysconfig
import types

import pytest
import torch

import src.simulate.heightfield  # noqa: F401  (each module registers its kernel)
import src.simulate.sensor  # noqa: F401
import src.simulate.shading  # noqa: F401
import src.simulate.shapes  # noqa: F401
import src.structured_light.decode  # noqa: F401
from src.utils.kernels import (KERNELS, Buffer, Const, Dim, Float, Floats, Int, IsDtype, KernelFunction, KernelRegistry,
                               Size, Stride, Threads)

NAMES = ("decode", "sensor", "heightfield", "shading", "shapes")
FUNCTIONS = [fn for kernel in KERNELS for fn in kernel.functions]
IDS = [f"{fn.label}-{i}" for i, fn in enumerate(FUNCTIONS)]


def _fake_registry(monkeypatch, env_value: str | None, built: bool = True) -> KernelRegistry:
    def load(name):
        if not built:
            raise ImportError(name)
        return types.ModuleType(name)

    if env_value is None:
        monkeypatch.delenv("SHINYSCAN_TEST_KERNEL", raising=False)
    else:
        monkeypatch.setenv("SHINYSCAN_TEST_KERNEL", env_value)
    return KernelRegistry(load=load)


def test_every_kernel_is_registered_once_with_its_environment_variable():
    assert sorted(k.name for k in KERNELS) == sorted(NAMES)
    assert len({k.env for k in KERNELS}) == len(NAMES)
    with pytest.raises(ValueError, match="registered already"):
        KERNELS.register("decode", "src.structured_light._decode_kernel", "SHINYSCAN_NATIVE_DECODE")
    with pytest.raises(KeyError, match="no compiled kernel 'teapot'"):
        KERNELS["teapot"]


def test_a_kernel_needs_its_module_and_reads_its_environment_variable(monkeypatch):
    assert not _fake_registry(monkeypatch, "0").register("k", "fake", "SHINYSCAN_TEST_KERNEL").available()
    kernel = _fake_registry(monkeypatch, None).register("k", "fake", "SHINYSCAN_TEST_KERNEL")
    assert kernel.available() and kernel.built
    assert kernel.set_enabled(False) is True and not kernel.available()
    with pytest.raises(RuntimeError, match="switched off"):
        kernel.require()
    assert kernel.set_enabled(True) is False and kernel.available()
    missing = _fake_registry(monkeypatch, "1", built=False).register("k", "fake", "SHINYSCAN_TEST_KERNEL")
    missing.set_enabled(True)
    assert not missing.available() and not missing.built  # not built: switching on changes nothing
    with pytest.raises(RuntimeError, match="not built"):
        missing.require()


def test_accepts_is_the_one_predicate(monkeypatch):
    kernel = _fake_registry(monkeypatch, None).register("k", "fake", "SHINYSCAN_TEST_KERNEL")
    x = torch.zeros(2, 3)
    assert kernel.accepts(x, None)
    assert not kernel.accepts(x.double())
    assert kernel.accepts(x.to(torch.uint8), dtype=torch.uint8)
    assert not kernel.accepts(torch.zeros(0, 3))  # no buffer to pass
    with torch.enable_grad():
        assert not kernel.accepts(x.requires_grad_(True))
    with torch.no_grad():
        assert kernel.accepts(x)
    kernel.set_enabled(False)
    assert not kernel.accepts(torch.zeros(2, 3))


@pytest.mark.parametrize("name", NAMES)
def test_the_install_built_the_kernel_where_a_compiler_exists(name):
    kernel = KERNELS[name]
    compiler = shlex.split(sysconfig.get_config_var("CC") or "cc")[0]
    if shutil.which(compiler) is None:
        pytest.skip(f"no C compiler ({compiler}): the kernels are optional and the torch code runs")
    assert kernel.built, (f"{kernel.module_name} was not compiled: run `pip install -e .` (or "
                          "`python setup.py build_ext --inplace`)")


@pytest.mark.parametrize("name", NAMES)
def test_every_public_switch_goes_through_the_registry(name):
    from src.simulate import heightfield, sensor, shading, shapes
    from src.structured_light import decode

    available, setter = {"decode": (decode.native_available, decode.set_native_decode),
                         "sensor": (sensor.native_available, sensor.set_native_sensor),
                         "heightfield": (heightfield.native_available, heightfield.set_native_rays),
                         "shading": (shading.native_available, shading.set_native_shading),
                         "shapes": (shapes.native_available, shapes.set_native_shapes)}[name]
    before = setter(False)
    try:
        assert not available() and not KERNELS[name].available() and not KERNELS[name].enabled
    finally:
        setter(before)
    assert KERNELS[name].enabled == before


# ----------------------------------------------------------------------------- checked boundaries


def _sizes(fn: KernelFunction) -> dict[str, int]:
    """A distinct small size for every size name of the signature (so two shapes differ unless they match)."""
    names = []
    for spec in fn.args:
        if isinstance(spec, Buffer):
            names += [s for s in spec.shape if isinstance(s, str) and s != "*" and s not in names]
    return {n: 2 + i for i, n in enumerate(names)}


def _tensor(spec: Buffer, sizes: dict[str, int]) -> torch.Tensor:
    shape = [s if isinstance(s, int) else sizes.get(s, 3) for s in spec.shape]
    dtype = spec.dtype[0] if isinstance(spec.dtype, tuple) else spec.dtype
    return torch.zeros(shape, dtype=dtype)


def _valid_call(fn: KernelFunction) -> dict:
    sizes = _sizes(fn)
    kwargs = {}
    for spec in fn.args:
        if isinstance(spec, Buffer):
            kwargs[spec.name] = _tensor(spec, sizes)
        elif isinstance(spec, Int):
            kwargs[spec.name] = spec.low if spec.low is not None else 0
        elif isinstance(spec, Float):
            kwargs[spec.name] = 1.0
        elif isinstance(spec, Floats):
            n = spec.length if isinstance(spec.length, int) else (
                0 if spec.length is None else
                sizes[spec.length] if isinstance(spec.length, str) else
                int(torch.tensor([sizes[s] for s in spec.length.names]).prod()))
            kwargs[spec.name] = (1,) * (n * spec.per) if spec.integer else (0.5,) * (n * spec.per)
        else:
            assert isinstance(spec, (Stride, Size, Const, Dim, IsDtype, Threads)), spec
    return kwargs


def _buffers(fn: KernelFunction) -> list[Buffer]:
    return [a for a in fn.args if isinstance(a, Buffer)]


@pytest.mark.parametrize("fn", FUNCTIONS, ids=IDS)
def test_a_valid_call_passes_the_checks(fn):
    values, sizes = fn.check(**_valid_call(fn))
    assert len(values) == len(fn.args)
    assert all(isinstance(v, (int, float, tuple)) for v in values)


@pytest.mark.parametrize("fn", FUNCTIONS, ids=IDS)
def test_a_wrong_dtype_raises_naming_the_argument(fn):
    for spec in _buffers(fn):
        kwargs = _valid_call(fn)
        allowed = spec.dtype if isinstance(spec.dtype, tuple) else (spec.dtype,)
        wrong = next(d for d in (torch.float64, torch.int16, torch.float32) if d not in allowed)
        kwargs[spec.name] = kwargs[spec.name].to(wrong)
        with pytest.raises(TypeError, match=f"{fn.label}: {spec.name} must be"):
            fn(**kwargs)


@pytest.mark.parametrize("fn", FUNCTIONS, ids=IDS)
def test_a_non_contiguous_tensor_raises(fn):
    for spec in _buffers(fn):
        kwargs = _valid_call(fn)
        t = kwargs[spec.name]
        # every other element of a tensor twice as long in its last dimension: same shape, strided
        strided = torch.zeros(*t.shape[:-1], 2 * t.shape[-1], dtype=t.dtype)[..., ::2]
        assert strided.shape == t.shape and not strided.is_contiguous()
        kwargs[spec.name] = strided
        with pytest.raises(ValueError, match=f"{fn.label}: {spec.name} must be contiguous"):
            fn(**kwargs)


def _tied(fn: KernelFunction) -> set[str]:
    """The size names a call binds in more than one place (one buffer alone sets a free size)."""
    uses = [s for a in _buffers(fn) for s in a.shape if isinstance(s, str)]
    uses += [a.length for a in fn.args if isinstance(a, Floats) and isinstance(a.length, str)]
    return {s for s in uses if uses.count(s) > 1}


@pytest.mark.parametrize("fn", FUNCTIONS, ids=IDS)
def test_a_wrong_shape_raises(fn):
    tied = _tied(fn)
    for spec in _buffers(fn):
        for dim, size in enumerate(spec.shape):
            if isinstance(size, str) and size not in tied:
                continue
            kwargs = _valid_call(fn)
            t = kwargs[spec.name]
            shape = list(t.shape)
            shape[dim] += 1
            kwargs[spec.name] = torch.zeros(shape, dtype=t.dtype)
            with pytest.raises(ValueError, match=f"{fn.label}: "):
                fn(**kwargs)
        kwargs = _valid_call(fn)
        kwargs[spec.name] = kwargs[spec.name][None]  # one dimension too many
        with pytest.raises(ValueError, match=f"{fn.label}: {spec.name} must be"):
            fn(**kwargs)


@pytest.mark.parametrize("fn", FUNCTIONS, ids=IDS)
def test_swapped_arguments_raise(fn):
    """Two tensors of different dtype or shape swapped: refused (two of one dtype and shape are as safe either way)."""
    sizes = _sizes(fn)
    for a, b in itertools.combinations(_buffers(fn), 2):
        kwargs = _valid_call(fn)
        ta, tb = kwargs[a.name], kwargs[b.name]
        if ta.dtype == tb.dtype and ta.shape == tb.shape:
            continue
        kwargs[a.name], kwargs[b.name] = tb, ta
        with pytest.raises((TypeError, ValueError), match=fn.label):
            fn(**kwargs)
    assert sizes is not None


@pytest.mark.parametrize("fn", FUNCTIONS, ids=IDS)
def test_positional_unknown_and_missing_arguments_raise(fn):
    kwargs = _valid_call(fn)
    with pytest.raises(TypeError):
        fn(*kwargs.values())
    with pytest.raises(TypeError, match="unexpected arguments"):
        fn(**kwargs, bogus=1)
    first = next(iter(kwargs))
    with pytest.raises(TypeError, match=f"missing \\['{first}'\\]"):
        fn(**{k: v for k, v in kwargs.items() if k != first})


@pytest.mark.parametrize("fn", [f for f in FUNCTIONS if any(isinstance(a, (Int, Floats)) for a in f.args)],
                         ids=lambda f: f.label)
def test_counts_out_of_range_or_of_the_wrong_length_raise(fn):
    for spec in fn.args:
        kwargs = _valid_call(fn)
        if isinstance(spec, Int) and (spec.low is not None or spec.high is not None):
            kwargs[spec.name] = spec.low - 1 if spec.low is not None else spec.high + 1
            with pytest.raises(ValueError, match=f"{spec.name} must lie in"):
                fn(**kwargs)
        elif isinstance(spec, Int):
            kwargs[spec.name] = 1.5
            with pytest.raises(TypeError, match=f"{spec.name} must be an int"):
                fn(**kwargs)
        elif isinstance(spec, Floats) and spec.length is not None:
            kwargs[spec.name] = tuple(kwargs[spec.name]) + (0.0,)
            with pytest.raises(ValueError, match=f"{spec.name} must hold"):
                fn(**kwargs)


def test_the_public_wrappers_refuse_a_wrong_call_before_the_kernel():
    from src.simulate import sensor
    from src.simulate.config import SimConfig

    cam = SimConfig().camera
    E = torch.rand(2, 3, 8, 10)
    s, a = torch.rand(2, 1, 8, 10), torch.rand(2, 1, 8, 10)
    with pytest.raises(ValueError, match=r"sensor.form_frames: s must be \(B, 1, H, W\)"):  # emitted and s swapped
        sensor.form_frames_native(torch.empty_like(E), E, a, s, None, cam.gain, cam)
    with pytest.raises(TypeError, match="emitted must be torch.float32, got torch.float64"):
        sensor.form_frames_native(torch.empty_like(E), s, a, E.double(), None, cam.gain, cam)
