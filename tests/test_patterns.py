"""Projector patterns against a plain numpy reference of the definitions in docs/scan_format.md."""

import math

import numpy as np
import pytest
import torch

from src.structured_light import (
    black_pattern,
    check_gray_capacity,
    complementary_intensity,
    complementary_pattern,
    gray_code_intensity,
    gray_code_patterns,
    phase_shift_intensity,
    phase_shift_patterns,
    white_pattern,
)


def np_gray_bits(order: np.ndarray, bits: int) -> np.ndarray:
    gray = order ^ (order >> 1)
    return np.stack([(gray >> (bits - 1 - b)) & 1 for b in range(bits)])


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("steps,offset", [(3, 0.0), (4, -math.pi), (7, 0.3)])
def test_phase_shift_patterns_match_formula(axis, steps, offset):
    w, h, period = 37, 23, 9.5
    pats = phase_shift_patterns(w, h, steps, period, offset, axis, dtype=torch.float64)
    assert pats.shape == (steps, h, w)
    coord = np.arange(w)[None, :] if axis == "x" else np.arange(h)[:, None]
    for i in range(steps):
        ref = 0.5 + 0.5 * np.cos(2 * np.pi * coord / period + offset + 2 * np.pi * i / steps)
        np.testing.assert_allclose(pats[i].numpy(), np.broadcast_to(ref, (h, w)), atol=1e-12)
    # Constant across the other axis.
    other = 0 if axis == "x" else 1
    assert torch.equal(pats, pats.narrow(other + 1, 0, 1).expand_as(pats))


@pytest.mark.parametrize("axis", ["x", "y"])
def test_gray_code_patterns_encode_fringe_order(axis):
    w, h, period, bits = 160, 96, 10, 4
    size = w if axis == "x" else h
    pats = gray_code_patterns(w, h, bits, period, axis)
    inv = gray_code_patterns(w, h, bits, period, axis, inverse=True)
    assert pats.shape == (bits, h, w) and pats.dtype == torch.float32
    line = pats[:, 0, :] if axis == "x" else pats[:, :, 0]
    ref = np_gray_bits(np.arange(size) // period, bits)
    np.testing.assert_array_equal(line.numpy(), ref)
    assert torch.equal(inv, 1 - pats)
    # Gray property: neighbouring periods differ in exactly one bit.
    per_order = ref[:, ::period]
    assert (np.abs(np.diff(per_order, axis=1)).sum(axis=0) == 1).all()


def test_complementary_pattern_is_lsb_of_half_period_gray_code():
    w, h, period, bits = 128, 4, 8, 4
    comp = complementary_pattern(w, h, bits, period)
    assert comp.shape == (h, w)
    half = (2 * np.arange(w)) // period
    ref = np_gray_bits(half, bits + 1)[-1]
    np.testing.assert_array_equal(comp[0].numpy(), ref)
    # Its transitions sit mid-period, where the other bits' transitions do not.
    edges = np.nonzero(np.diff(ref))[0] + 1
    assert (edges % period == period // 2).all()
    assert torch.equal(complementary_pattern(w, h, bits, period, inverse=True), 1 - comp)


def test_intensity_functions_sample_the_projector_images():
    w, h, period, bits = 64, 8, 4, 4
    u = torch.arange(w, dtype=torch.float64).expand(1, 3, w)  # camera map of projector columns
    torch.testing.assert_close(
        phase_shift_intensity(u, 5, period, 0.7)[0, :, 0],
        phase_shift_patterns(w, h, 5, period, 0.7, dtype=torch.float64)[:, 0],
    )
    assert torch.equal(gray_code_intensity(u, bits, period)[0, :, 1], gray_code_patterns(w, h, bits, period, dtype=torch.float64)[:, 0])
    assert torch.equal(complementary_intensity(u, bits, period)[0, 2], complementary_pattern(w, h, bits, period, dtype=torch.float64)[0])


def test_intensity_shapes_and_nan_propagation():
    x = torch.full((2, 5, 6), 13.0)
    x[0, 1, 2] = float("nan")
    ps = phase_shift_intensity(x, 4, 8.0)
    gc = gray_code_intensity(x, 3, 8.0, inverse=True)
    cp = complementary_intensity(x, 3, 8.0)
    assert ps.shape == (2, 4, 5, 6) and gc.shape == (2, 3, 5, 6) and cp.shape == (2, 5, 6)
    for t in (ps[0, :, 1, 2], gc[0, :, 1, 2], cp[0, 1, 2:3]):
        assert torch.isnan(t).all()
    assert torch.isfinite(ps[1]).all() and torch.isfinite(gc[1]).all() and torch.isfinite(cp[1]).all()
    assert ((ps >= 0) & (ps <= 1) | torch.isnan(ps)).all()


def test_white_black():
    assert torch.equal(white_pattern(5, 3), torch.ones(3, 5))
    assert torch.equal(black_pattern(5, 3, dtype=torch.float64), torch.zeros(3, 5, dtype=torch.float64))


def test_gray_capacity_errors():
    check_gray_capacity(1280, 40, 5)  # exactly enough
    with pytest.raises(ValueError, match="4 bits.*coded width 1280.*>= 5 bits"):
        check_gray_capacity(1280, 40, 4)
    with pytest.raises(ValueError, match="coded width"):
        gray_code_patterns(1280, 720, 4, 40)
    with pytest.raises(ValueError, match="coded width 720"):
        complementary_pattern(16, 720, 4, 40, axis="y")
    gray_code_patterns(16, 720, 5, 40, axis="y")  # the y axis is 720 long: fine


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda: phase_shift_patterns(8, 8, 2, 4.0), "steps"),
        (lambda: phase_shift_intensity(torch.zeros(2, 2), 2, 4.0), "steps"),
        (lambda: phase_shift_patterns(8, 8, 4, 0.0), "period"),
        (lambda: phase_shift_patterns(8, 8, 4, True), "period"),  # a bool is no period (True would be 1 px)
        (lambda: phase_shift_patterns(True, 8, 4, 4.0), "width/height"),
        (lambda: gray_code_intensity(torch.zeros(2, 2), 0, 4.0), "bits"),
        (lambda: phase_shift_patterns(8, 8, 4, 4.0, axis="z"), "axis"),
        (lambda: phase_shift_intensity(torch.zeros(3), 4, 4.0), "x"),
    ],
)
def test_bad_arguments_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()
