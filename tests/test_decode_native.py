"""The compiled CPU decoder (``_decode_kernel.c``) against the torch path it replaces.

Both paths run on the same uint8 inputs: random frames (every tie and flat pixel the
integer arithmetic can produce) and a rendered scan. Integer outputs must be identical;
float outputs agree to a few ulp (the kernel's atan2 is a polynomial).
"""
from __future__ import annotations

import functools
import math

import pytest
import torch

from src.structured_light import decode as D
from src.structured_light import decode_sequence, gray_code_intensity, complementary_intensity, phase_shift_intensity
from tests._switches import ON_OFF, kernel_setting, require_kernel, with_kernel_off


@pytest.fixture
def torch_path():
    """``decode_sequence`` with the compiled decoder off (the test skips where the decoder is not in use)."""
    require_kernel("decode")
    return functools.partial(with_kernel_off, "decode", decode_sequence)


def _circular(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    d = (a - b).abs()
    return torch.minimum(d, 2 * math.pi - d)


def _phase_tolerance(reference) -> torch.Tensor:
    """Per-pixel bound on the wrapped-phase difference: a few ulp of atan2, plus the sums'
    own rounding (weights other than 0/+-1 are summed in another order than torch's
    matmul), which matters where the modulation is a grey level or two."""
    return 2e-6 + 6e-5 / (reference.modulation * 255).clamp_min(1e-3)


def _assert_same(native, reference, check_region_edges: bool = False, min_modulation: float = 1.5):
    assert torch.equal(native.saturated, reference.saturated), "saturated"
    # A modulation within rounding of the threshold may fall either side of it (torch's vectorised
    # sums round differently on CPUs whose kernels sum in another order, seen on AVX-512 Xeons).
    borderline = (reference.modulation * 255 - min_modulation).abs() < 1e-3
    assert torch.equal(native.valid | borderline, reference.valid | borderline), "valid"
    tolerance = _phase_tolerance(reference)
    # A flat pixel (its sums cancel) has no phase: the kernel's exact zero against torch's rounding residue.
    flat = reference.modulation * 255 < 1e-3
    order_differs = native.order != reference.order
    if check_region_edges:
        # Away from N = 4 the complementary rule compares the float phase with pi/2 and 3pi/2, and the
        # wrap puts 2pi - eps and 0 in neighbouring orders: there, and only there, the last bits of the
        # phase may pick the other order (the same absolute phase); flat pixels have no phase to order.
        w = reference.wrapped
        near = lambda angle: _circular(w, torch.full_like(w, angle)) <= tolerance  # noqa: E731
        flat = reference.modulation * 255 < 1e-3
        order_differs &= ~(near(0.5 * math.pi) | near(1.5 * math.pi) | near(0.0) | flat)
    assert not order_differs.any(), f"order differs on {int(order_differs.sum())} pixels"
    assert (_circular(native.wrapped, reference.wrapped) <= tolerance)[~flat].all()
    assert torch.allclose(native.modulation, reference.modulation, rtol=1e-6, atol=5e-7)
    assert torch.equal(native.background, reference.background)
    # at the wrap, 2pi - eps against 0 in the same order is the same tie read two ways
    at_wrap = _circular(reference.wrapped, torch.zeros_like(reference.wrapped)) <= tolerance
    both = native.valid & reference.valid & (native.order == reference.order) & ~at_wrap
    assert torch.equal(torch.isnan(native.phase), ~native.valid)
    assert ((native.phase - reference.phase).abs()[both] <= (tolerance + 3e-7 * reference.phase.abs())[both]).all()


@pytest.mark.parametrize("steps", [3, 4, 5, 12])
@pytest.mark.parametrize("offset", [0.0, -math.pi, 0.3])
@pytest.mark.parametrize("mode", ["background", "inverse", "white_black"])
def test_kernel_equals_torch_on_random_frames(torch_path, steps, offset, mode):
    gen = torch.Generator().manual_seed(steps * 100 + int(offset * 10) + len(mode))
    rand = lambda *shape: torch.randint(0, 256, shape, generator=gen, dtype=torch.uint8)  # noqa: E731
    for bits, with_comp in ((5, True), (7, True), (9, False), (9, True)):
        ps, gray = rand(2, steps, 23, 41), rand(2, bits, 23, 41)
        # A narrow range makes flat pixels, equal pairs and exact ties common.
        ps[0] = ps[0] % 4 + 100
        extra = {"inverse": dict(inverse=rand(2, bits, 23, 41)), "white_black": dict(white=rand(2, 23, 41), black=rand(2, 23, 41))}
        kwargs = dict(period=16.0, offset=offset, complementary=rand(2, 1, 23, 41) if with_comp else None, **extra.get(mode, {}))
        native = decode_sequence(ps, gray, **kwargs)
        reference = torch_path(ps, gray, **kwargs)
        _assert_same(native, reference, check_region_edges=steps != 4 or offset not in (0.0, -math.pi))


def _rendered_scan():
    """A projected 4-step + 5-bit + complementary scan with saturation, shadow and noise:
    ``(ps, gray, comp, period, truth, gain)``."""
    gen = torch.Generator().manual_seed(3)
    h, w, period, bits = 96, 160, 20.0, 5
    x = torch.linspace(0, 159.0, w).expand(h, w).double() * (1 + 0.002 * torch.arange(h).double()[:, None])
    gain = 0.3 + 0.9 * torch.rand(h, w, generator=gen, dtype=torch.float64)
    gain[:, :12] = 0.0  # shadow

    def capture(pattern):
        img = (10 + 250 * gain * pattern + torch.randn(pattern.shape, generator=gen, dtype=torch.float64) * 1.5)
        return img.round().clamp(0, 255).to(torch.uint8)

    ps = capture(phase_shift_intensity(x, 4, period))[None]
    gray = capture(gray_code_intensity(x, bits, period))[None]
    comp = capture(complementary_intensity(x, bits, period)[None])[None]
    return ps, gray, comp, period, 2 * math.pi * x / period, gain


def test_kernel_equals_torch_on_a_rendered_scan(torch_path):
    ps, gray, comp, period, _, _ = _rendered_scan()
    native = decode_sequence(ps, gray, period=period, complementary=comp)
    _assert_same(native, torch_path(ps, gray, period=period, complementary=comp))


@ON_OFF
def test_a_rendered_scan_decodes_to_its_truth(kernel_on):
    ps, gray, comp, period, truth, gain = _rendered_scan()
    with kernel_setting("decode", kernel_on):
        result = decode_sequence(ps, gray, period=period, complementary=comp)
    assert result.saturated.any() and result.valid.any() and not result.valid.all()
    lit = result.valid[0] & (gain > 0)  # shadow noise passes B >= 1.5 here and there, as it does in real scans
    assert ((result.phase[0] - truth).abs()[lit] < 0.2).float().mean() > 0.99


def test_kernel_takes_unbatched_and_non_contiguous_input(torch_path):
    gen = torch.Generator().manual_seed(5)
    ps = torch.randint(0, 256, (4, 40, 30), generator=gen, dtype=torch.uint8).transpose(-1, -2)  # (N, W, H) view
    gray = torch.randint(0, 256, (5, 40, 30), generator=gen, dtype=torch.uint8).transpose(-1, -2)
    native = decode_sequence(ps, gray, period=8.0)
    assert native.phase.shape == (30, 40)
    _assert_same(native, torch_path(ps, gray, period=8.0))


def test_float_and_gradient_input_take_the_torch_path():
    frames = torch.rand(1, 4, 8, 8, requires_grad=True)
    gray = torch.rand(1, 3, 8, 8)
    result = decode_sequence(frames, gray, period=8.0)
    result.wrapped.sum().backward()
    assert frames.grad is not None and torch.isfinite(frames.grad).all()


def test_empty_and_one_pixel_scans_decode(torch_path):
    empty = decode_sequence(torch.zeros(0, 4, 5, 6, dtype=torch.uint8), torch.zeros(0, 5, 5, 6, dtype=torch.uint8), period=8.0)
    assert empty.phase.shape == (0, 5, 6)
    gen = torch.Generator().manual_seed(9)
    ps = torch.randint(0, 256, (1, 4, 1, 1), generator=gen, dtype=torch.uint8)
    gray = torch.randint(0, 256, (1, 5, 1, 1), generator=gen, dtype=torch.uint8)
    _assert_same(decode_sequence(ps, gray, period=8.0), torch_path(ps, gray, period=8.0))
