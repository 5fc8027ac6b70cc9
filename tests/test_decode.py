"""Decoding: round trips through the pattern code, numpy references, saturation, gradients."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from src.structured_light import (
    DecodeOptions,
    absolute_phase,
    background,
    complementary_intensity,
    complementary_order,
    decode_sequence,
    fringe_order,
    gray_bits,
    gray_code_intensity,
    gray_threshold,
    modulation,
    phase_shift_intensity,
    phase_terms,
    phase_usable,
    saturation_aware_fit,
    saturation_aware_phase,
    saturation_mask,
    valid_mask,
    wrapped_phase,
)

TWO_PI = 2 * math.pi


def coordinate_map(period: float, bits: int, h: int = 12, w: int = 16, seed: int = 0) -> torch.Tensor:
    """(1, h, w) float64 projector coordinates over the whole coded range, period edges included."""
    gen = torch.Generator().manual_seed(seed)
    span = period * 2**bits
    x = torch.rand(h * w, generator=gen, dtype=torch.float64) * span
    orders = torch.randint(0, 2**bits, (h * w,), generator=gen).double()
    # A third of the pixels sit on or within a hair of period edges and half periods.
    edge = orders * period + torch.tensor([0.0, 1e-9, -1e-9, 0.5 * period, 1e-7])[torch.arange(h * w) % 5]
    x = torch.where(torch.arange(h * w) % 3 == 0, edge, x).clamp(0, span - 1e-9)
    return x.reshape(1, h, w)


def render(x, steps, period, bits, offset=0.0, a=0.2, b=0.6):
    """Noise-free, unsaturated captures of a scan: I = a + b * pattern."""
    return dict(
        ps=a + b * phase_shift_intensity(x, steps, period, offset),
        gray=a + b * gray_code_intensity(x, bits, period),
        inverse=a + b * gray_code_intensity(x, bits, period, inverse=True),
        comp=a + b * complementary_intensity(x, bits, period),
        white=torch.full_like(x, a + b)[:, None],
        black=torch.full_like(x, a)[:, None],
    )


def np_wrapped_and_modulation(frames: np.ndarray):
    """Plain numpy formulas of docs/scan_format.md, float64."""
    n = frames.shape[-3]
    d = 2 * np.pi * np.arange(n) / n
    s = np.tensordot(np.sin(d), frames, axes=([0], [-3]))
    c = np.tensordot(np.cos(d), frames, axes=([0], [-3]))
    return np.mod(np.arctan2(-s, c), 2 * np.pi), 2 / n * np.sqrt(s**2 + c**2)


# ----------------------------------------------------------------------------- round trips
@settings(max_examples=25, deadline=None)
@given(
    steps=st.integers(3, 12),
    period=st.sampled_from([6.0, 8.0, 12.5, 16.0, 33.0, 40.0]),
    offset=st.floats(-math.pi, math.pi),
    bits=st.integers(2, 7),
    seed=st.integers(0, 2**16),
)
def test_round_trip_with_complementary_is_exact_everywhere(steps, period, offset, bits, seed):
    x = coordinate_map(period, bits, seed=seed)
    cap = render(x, steps, period, bits, offset)
    for mode, kwargs in [
        ("inverse", dict(inverse=cap["inverse"])),
        ("white_black", dict(white=cap["white"], black=cap["black"])),
        ("background", {}),
    ]:
        res = decode_sequence(cap["ps"], cap["gray"], period=period, offset=offset, complementary=cap["comp"], options=DecodeOptions(threshold=mode), **kwargs)
        assert res.valid.all(), mode
        torch.testing.assert_close(res.phase, TWO_PI * x / period, atol=1e-4, rtol=0, msg=mode)
        torch.testing.assert_close(res.projector_x, x, atol=1e-4 * period, rtol=0)


@settings(max_examples=20, deadline=None)
@given(
    steps=st.integers(3, 12),
    period=st.sampled_from([6.0, 9.0, 20.0, 40.0]),
    offset=st.floats(-math.pi, math.pi),
    bits=st.integers(1, 7),
    seed=st.integers(0, 2**16),
)
def test_round_trip_without_complementary_away_from_period_edges(steps, period, offset, bits, seed):
    gen = torch.Generator().manual_seed(seed)
    order = torch.randint(0, 2**bits, (1, 10, 10), generator=gen).double()
    frac = 0.01 + 0.98 * torch.rand(1, 10, 10, generator=gen, dtype=torch.float64)
    x = (order + frac) * period
    cap = render(x, steps, period, bits, offset)
    res = decode_sequence(cap["ps"], cap["gray"], period=period, offset=offset)
    torch.testing.assert_close(res.phase, TWO_PI * x / period, atol=1e-4, rtol=0)
    assert torch.equal(res.order, order.long())


def test_offset_minus_pi_decodes_like_its_offset_zero_twin():
    period, bits = 16.0, 5
    x = coordinate_map(period, bits, 20, 24)
    zero = render(x, 4, period, bits, 0.0)
    shifted = render(x, 4, period, bits, -math.pi)
    assert not torch.allclose(zero["ps"], shifted["ps"])
    r0 = decode_sequence(zero["ps"], zero["gray"], period=period, complementary=zero["comp"])
    r1 = decode_sequence(shifted["ps"], shifted["gray"], period=period, offset=-math.pi, complementary=shifted["comp"])
    torch.testing.assert_close(r1.phase, r0.phase, atol=1e-9, rtol=0)
    torch.testing.assert_close(r0.phase, TWO_PI * x / period, atol=1e-9, rtol=0)


def test_uint8_scan_decodes_like_its_float_copy():
    period, bits = 20.0, 6
    x = coordinate_map(period, bits, 40, 48, seed=3)
    cap = render(x, 4, period, bits, 0.0, a=0.1, b=0.8)
    q = {k: (v * 255).round().to(torch.uint8) for k, v in cap.items()}
    f = {k: v.double() / 255 for k, v in q.items()}
    for mode in ("inverse", "white_black", "background"):
        r8 = decode_sequence(q["ps"], q["gray"], period=period, complementary=q["comp"], inverse=q["inverse"], white=q["white"], black=q["black"], options=DecodeOptions(threshold=mode))
        rf = decode_sequence(f["ps"], f["gray"], period=period, complementary=f["comp"], inverse=f["inverse"], white=f["white"], black=f["black"], options=DecodeOptions(threshold=mode))
        assert r8.phase.dtype == torch.float32
        assert torch.equal(r8.order, rf.order), mode
        assert torch.equal(r8.valid, rf.valid)
        torch.testing.assert_close(r8.phase.double(), rf.phase, atol=2e-4, rtol=0, equal_nan=True)
        torch.testing.assert_close(r8.modulation.double(), rf.modulation, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(r8.background.double(), rf.background, atol=1e-6, rtol=1e-5)
        # 8-bit quantisation costs well under 0.02 rad at this modulation.
        assert (r8.phase.double() - TWO_PI * x / period).abs().max() < 0.02


# ----------------------------------------------------------------------------- N-step pieces
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("steps", [3, 4, 5, 12])
def test_wrapped_phase_and_modulation_match_numpy(dtype, steps):
    frames = torch.rand(2, steps, 7, 9, generator=torch.Generator().manual_seed(steps), dtype=torch.float64).to(dtype)
    ref_phi, ref_b = np_wrapped_and_modulation(frames.double().numpy())
    phi = wrapped_phase(frames)
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    assert phi.dtype == dtype and phi.shape == (2, 7, 9)
    assert ((phi >= 0) & (phi < TWO_PI)).all()
    dist = np.abs(np.angle(np.exp(1j * (phi.double().numpy() - ref_phi))))
    assert dist.max() < tol * 10
    np.testing.assert_allclose(modulation(frames).double().numpy(), ref_b, atol=tol)
    np.testing.assert_allclose(background(frames).double().numpy(), frames.double().mean(1).numpy(), atol=tol)
    a, bc, bs = phase_terms(frames)
    np.testing.assert_allclose(torch.atan2(bs, bc).remainder(TWO_PI).double().numpy(), phi.double().numpy(), atol=tol * 10)
    np.testing.assert_allclose(torch.hypot(bc, bs).double().numpy(), ref_b, atol=tol)


def test_four_step_matches_paper_formula():
    frames = torch.rand(1, 4, 5, 5, dtype=torch.float64)
    i0, i1, i2, i3 = frames.unbind(1)
    paper = torch.atan2(i3 - i1, i0 - i2).remainder(TWO_PI)
    torch.testing.assert_close(wrapped_phase(frames), paper)


@pytest.mark.parametrize("offset", [0.0, -math.pi, math.pi / 2])
def test_four_step_difference_sums_equal_the_matmul(offset):
    """N = 4 sums are computed as frame differences; they must equal the weight product."""
    from src.structured_light import phase_shift

    frames = torch.randint(0, 256, (2, 4, 6, 7), generator=torch.Generator().manual_seed(3), dtype=torch.uint8)
    frames[0, :, 0, 0] = torch.tensor([200, 90, 10, 90], dtype=torch.uint8)  # I1 == I3, I0 > I2: phi + offset = 0
    fast = phase_shift._raw_terms(frames, offset)
    weights = phase_shift._step_weights(4, offset, torch.float32, frames.device)
    slow = torch.einsum("kn,bnhw->bkhw", weights, frames.float())
    torch.testing.assert_close(torch.stack(fast, 1), slow * torch.tensor([1.0, -1.0, -1.0]).view(1, 3, 1, 1), rtol=0, atol=0)
    phi = wrapped_phase(frames, offset)
    expected = torch.tensor((0.0 - offset) % TWO_PI, dtype=torch.float32)
    assert torch.isclose(phi[0, 0, 0], expected, atol=1e-6) and phi[0, 0, 0] < TWO_PI


def test_wrapped_phase_never_returns_two_pi():
    # A phase a hair below 0 rounds to 2*pi under remainder; it must come back as 0.
    x = torch.tensor([[[-1e-17, 0.0, 1e-17]]], dtype=torch.float64)
    phi = wrapped_phase(phase_shift_intensity(x, 4, 10.0))
    assert ((phi >= 0) & (phi < TWO_PI)).all()


def test_saturation_and_validity_masks():
    frames = torch.full((1, 4, 2, 3), 0.5)
    frames[0, 2, 0, 0] = 254 / 255
    frames[0, 1, 1, 1] = 253.9 / 255
    sat = saturation_mask(frames)
    assert sat.tolist() == [[[True, False, False], [False, False, False]]]
    assert torch.equal(saturation_mask((frames * 255).round().to(torch.uint8)), saturation_mask((frames * 255).round() / 255))
    mod = torch.tensor([[1.0, 1.49, 1.5, 3.0, float("nan")]]) / 255
    assert valid_mask(mod).tolist() == [[False, False, True, True, False]]
    assert valid_mask(mod, min_modulation=1.0).tolist() == [[True, True, True, True, False]]
    assert valid_mask(mod, saturated=torch.tensor([[False, False, False, True, False]])).tolist() == [[False, False, True, False, False]]
    # 16-bit full scale: 1.5 grey levels of 255 are ~385 of 65535.
    assert valid_mask(torch.tensor([380.0, 390.0]) / 65535).tolist() == [False, True]


def test_decode_sequence_masks_low_modulation_and_saturation():
    period, bits = 10.0, 3
    x = torch.linspace(0.5, 79.5, 40, dtype=torch.float64).reshape(1, 4, 10)
    cap = render(x, 4, period, bits)
    ps = cap["ps"].clone()
    ps[:, :, 0, :2] = 0.3  # every frame flat at two pixels: no modulation
    ps[:, 1, 2, 5] = 1.0  # one saturated frame at one pixel
    res = decode_sequence(ps, cap["gray"], period=period)
    assert res.modulation[0, 0, :2].abs().max() < 1e-12
    assert not res.valid[0, 0, :2].any()
    assert res.saturated[0, 2, 5] and res.saturated.sum() == 1 and not res.valid[0, 2, 5]
    assert torch.isnan(res.phase[~res.valid]).all() and torch.isfinite(res.phase[res.valid]).all()
    assert res.valid.sum() == 40 - 3


# ----------------------------------------------------------------------------- Gray code
@pytest.mark.parametrize("bits", [1, 2, 5, 8, 12])
def test_fringe_order_inverts_gray_code(bits):
    k = torch.arange(2**bits).reshape(1, 1, 1, -1)
    gray = k ^ (k >> 1)
    planes = torch.cat([((gray >> (bits - 1 - b)) & 1).bool() for b in range(bits)], dim=1)
    assert torch.equal(fringe_order(planes), k[:, 0])


def test_complementary_order_is_half_period_shifted_order():
    period, bits = 8.0, 4
    x = torch.arange(0, period * 2**bits, 0.25, dtype=torch.float64).reshape(1, 1, -1)
    planes = gray_code_intensity(x, bits, period) > 0.5
    comp = complementary_intensity(x, bits, period) > 0.5
    assert torch.equal(fringe_order(planes), torch.floor(x / period).long())
    assert torch.equal(complementary_order(planes, comp), torch.floor((x + period / 2) / period).long())


def test_absolute_phase_complementary_rule():
    wrapped = torch.tensor([0.1, 3.0, 6.2, 6.2, 0.1])
    k = torch.tensor([3, 3, 3, 2, 2])  # last two: Gray order off by one at the edges
    k2 = torch.tensor([3, 3, 4, 3, 3])
    assert torch.equal(absolute_phase(wrapped, k), wrapped + TWO_PI * k)
    expected = wrapped + TWO_PI * torch.tensor([3, 3, 3, 2, 3])
    torch.testing.assert_close(absolute_phase(wrapped, k, k2), expected)


def test_gray_bits_integer_images_against_float_reference_are_exact():
    images = torch.arange(256, dtype=torch.uint8).reshape(1, 1, 16, 16)
    ref_levels = torch.tensor([99.0, 99.5, 100.0, 254.9, 255.0, 0.0, -3.0, float("nan")])
    for level in ref_levels:
        ref = torch.full((1, 1, 16, 16), float(level)) / 255
        expected = images.double() > level.double() if not math.isnan(level) else torch.zeros_like(images, dtype=torch.bool)
        assert torch.equal(gray_bits(images, ref), expected), float(level)
    assert torch.equal(gray_bits(images, images.flip(-1)), images > images.flip(-1))


def test_gray_threshold_modes_and_errors():
    inv, white, black, bg = (torch.rand(1, 3, 4, 4), torch.rand(1, 1, 4, 4), torch.rand(1, 1, 4, 4), torch.rand(1, 4, 4))
    assert gray_threshold("auto", inverse=inv, white=white, black=black, background=bg) is inv
    torch.testing.assert_close(gray_threshold("auto", white=white, black=black, background=bg), (white + black) / 2)
    torch.testing.assert_close(gray_threshold("auto", background=bg), bg[:, None])
    w8, b8 = torch.tensor([[[[255, 7, 0]]]], dtype=torch.uint8), torch.tensor([[[[254, 0, 0]]]], dtype=torch.uint8)
    assert gray_threshold("white_black", white=w8, black=b8).tolist() == [[[[254, 3, 0]]]]
    with pytest.raises(ValueError, match="inverse"):
        gray_threshold("inverse", background=bg)
    with pytest.raises(ValueError, match="white"):
        gray_threshold("white_black", white=white)
    with pytest.raises(ValueError, match="mode"):
        gray_threshold("median", background=bg)


# ----------------------------------------------------------------------------- saturation-aware
def saturated_capture(steps=6, gain=2.0):
    """Bright fringes clipped at 1: rows lose from none to most of their frames."""
    x = torch.linspace(0, 40, 6 * 50, dtype=torch.float64).reshape(1, 6, 50)
    a = torch.linspace(0.3, 1.3, 6, dtype=torch.float64)[None, :, None].expand(1, 6, 50)
    ideal = a[:, None] + 0.5 * gain * (phase_shift_intensity(x, steps, 10.0) - 0.5)
    return x, ideal.clamp(max=1.0), ideal


def test_saturation_aware_phase_recovers_clipped_pixels():
    steps = 6
    x, frames, ideal = saturated_capture(steps)
    truth = torch.remainder(TWO_PI * x / 10.0, TWO_PI)
    clipped = frames >= 254 / 255
    n_ok = (~clipped).sum(1)
    assert (n_ok < steps).any() and (n_ok >= 3).any() and (n_ok < 3).any()
    phase, mod, n_used = saturation_aware_phase(frames)
    assert torch.equal(n_used, n_ok)
    usable = n_used >= 3
    err = torch.remainder(phase - truth + math.pi, TWO_PI) - math.pi
    assert err[usable].abs().max() < 1e-9
    assert torch.isnan(phase[~usable]).all()
    torch.testing.assert_close(mod[usable], torch.full_like(mod[usable], 2.0 / 4), rtol=1e-9, atol=0)
    plain = torch.remainder(wrapped_phase(frames) - truth + math.pi, TWO_PI) - math.pi
    partly = usable & (n_ok < steps)
    assert plain[partly].abs().max() > 0.05
    fit = saturation_aware_fit(frames)
    torch.testing.assert_close(fit.background[usable], ideal.mean(1)[usable])


def test_saturation_aware_equals_plain_without_saturation():
    frames = 0.1 + 0.8 * torch.rand(2, 5, 6, 7, dtype=torch.float64)
    phase, mod, n_used = saturation_aware_phase(frames)
    assert (n_used == 5).all()
    torch.testing.assert_close(phase, wrapped_phase(frames))
    torch.testing.assert_close(mod, modulation(frames))
    torch.testing.assert_close(saturation_aware_fit(frames).background, background(frames))


def test_decode_sequence_saturation_aware_keeps_clipped_pixels():
    period, bits = 10.0, 3
    x, frames, _ = saturated_capture(6)
    gray = gray_code_intensity(x, bits, period) * 0.6 + 0.2
    comp = complementary_intensity(x, bits, period) * 0.6 + 0.2
    inverse = gray_code_intensity(x, bits, period, inverse=True) * 0.6 + 0.2
    plain = decode_sequence(frames, gray, period=period, complementary=comp, inverse=inverse)
    aware = decode_sequence(frames, gray, period=period, complementary=comp, inverse=inverse, options=DecodeOptions(saturated="fit"))
    assert aware.valid.sum() > plain.valid.sum()
    assert torch.equal(aware.valid, aware.n_used >= 3)
    torch.testing.assert_close(aware.phase[aware.valid], (TWO_PI * x / period)[aware.valid], atol=1e-9, rtol=0)


# ----------------------------------------------------------------------------- gradients, errors, devices
def test_gradients_flow_through_phase_modulation_and_fit():
    frames = (0.2 + 0.6 * torch.rand(1, 4, 3, 3, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda f: wrapped_phase(f, offset=-math.pi), (frames,))
    assert torch.autograd.gradcheck(modulation, (frames,))
    assert torch.autograd.gradcheck(background, (frames,))
    assert torch.autograd.gradcheck(lambda f: saturation_aware_fit(f).phase, (frames,))
    x = torch.full((1, 3, 3), 13.3, dtype=torch.float64)
    cap = render(x, 4, 8.0, 3)
    ps = cap["ps"].requires_grad_()
    res = decode_sequence(ps, cap["gray"], period=8.0, complementary=cap["comp"])
    res.phase.sum().backward()
    assert torch.isfinite(ps.grad).all() and ps.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(ps_frames=torch.rand(1, 2, 4, 4)), "ps_frames.*N >= 3"),
        (dict(gray=torch.rand(1, 3, 4, 5)), "gray"),
        (dict(inverse=torch.rand(1, 2, 4, 4)), "inverse"),
        (dict(complementary=torch.rand(1, 2, 4, 4)), "complementary"),
        (dict(coded_width=1280), "coded width 1280"),
        (dict(options=DecodeOptions(threshold="white_black")), "white"),
    ],
)
def test_decode_sequence_rejects_bad_input(kwargs, match):
    args = dict(ps_frames=torch.rand(1, 4, 4, 4), gray=torch.rand(1, 3, 4, 4), period=40.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        decode_sequence(args.pop("ps_frames"), args.pop("gray"), **args)


def test_steps_below_three_name_the_tensor():
    with pytest.raises(ValueError, match="frames.*N >= 3"):
        wrapped_phase(torch.rand(1, 2, 3, 3))
    with pytest.raises(TypeError, match="frames"):
        modulation(np.zeros((1, 4, 3, 3)))


def test_unbatched_and_multi_batch_shapes():
    x = coordinate_map(8.0, 3, 5, 6)
    cap = render(x, 3, 8.0, 3)
    batched = decode_sequence(cap["ps"], cap["gray"], period=8.0, complementary=cap["comp"])
    single = decode_sequence(cap["ps"][0], cap["gray"][0], period=8.0, complementary=cap["comp"][0])
    torch.testing.assert_close(single.phase, batched.phase[0])
    two = decode_sequence(cap["ps"].expand(2, -1, -1, -1), cap["gray"].expand(2, -1, -1, -1), period=8.0)
    assert two.phase.shape == (2, 5, 6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    x = coordinate_map(16.0, 5, 32, 32)
    cap = {k: (v * 255).round().to(torch.uint8) for k, v in render(x, 4, 16.0, 5).items()}
    cpu = decode_sequence(cap["ps"], cap["gray"], period=16.0, complementary=cap["comp"])
    gpu = decode_sequence(cap["ps"].cuda(), cap["gray"].cuda(), period=16.0, complementary=cap["comp"].cuda())
    assert torch.equal(gpu.order.cpu(), cpu.order)
    torch.testing.assert_close(gpu.phase.cpu(), cpu.phase, atol=1e-4, rtol=0, equal_nan=True)


# ----------------------------------------------------------------------------- noisy data vs references
def np_decode_reference(ps, gray, comp, min_modulation=1.5):
    """Plain numpy decoding of uint8 captures in grey levels (docs/scan_format.md, background threshold)."""
    frames = ps.astype(np.float64)
    n = frames.shape[0]
    d = 2 * np.pi * np.arange(n) / n
    s = np.round(np.tensordot(np.sin(d), frames, axes=1), 9)
    c = np.round(np.tensordot(np.cos(d), frames, axes=1), 9)
    wrapped = np.mod(np.arctan2(-s, c), 2 * np.pi)
    mod = 2.0 / n * np.sqrt(s**2 + c**2)
    bg = frames.mean(axis=0)
    g = (gray > bg).astype(np.int64)
    k = np.zeros_like(g[0])
    b = np.zeros_like(g[0])
    for plane in g:
        b = b ^ plane
        k = 2 * k + b
    m = 2 * k + (b ^ (comp[0] > bg))
    k2 = (m + 1) // 2
    order = np.where(wrapped < np.pi / 2, k2, np.where(wrapped > 3 * np.pi / 2, k2 - 1, k))
    valid = (mod >= min_modulation) & ~(ps >= 254).any(axis=0)
    return wrapped + 2 * np.pi * order, order, valid


@pytest.mark.parametrize("bits", [5, 8])
def test_noisy_uint8_scan_matches_numpy_reference_and_public_pieces(bits):
    gen = torch.Generator().manual_seed(bits)
    period = 6.0
    x = torch.rand(1, 48, 64, generator=gen, dtype=torch.float64) * period * 2**bits
    gain = 0.05 + 0.6 * torch.rand(1, 48, 64, generator=gen, dtype=torch.float64)

    def capture(p):
        noisy = (0.1 + gain[:, None] * p) * 255 + 3.0 * torch.randn(p.shape, generator=gen, dtype=torch.float64)
        return noisy.round().clamp(0, 255).to(torch.uint8)

    ps = capture(phase_shift_intensity(x, 4, period))
    ps[0, 1, :4, :4] = 255  # a saturated corner
    gray = capture(gray_code_intensity(x, bits, period))
    comp = capture(complementary_intensity(x, bits, period)[:, None])
    res = decode_sequence(ps, gray, period=period, complementary=comp)
    ref_phase, ref_order, ref_valid = np_decode_reference(ps[0].numpy(), gray[0].numpy(), comp[0].numpy())
    assert torch.equal(res.valid[0], torch.from_numpy(ref_valid))
    assert 0.2 < res.valid.float().mean() < 1.0  # the mask does work here
    assert torch.equal(res.order[0], torch.from_numpy(ref_order))
    v = res.valid[0].numpy()
    np.testing.assert_allclose(res.phase[0].numpy()[v], ref_phase[v], atol=1e-4, rtol=1e-6)
    # The fused decode_sequence path equals the public building blocks.
    bits_planes = gray_bits(gray, gray_threshold("background", background=background(ps)))
    comp_bit = gray_bits(comp, gray_threshold("background", background=background(ps)))[:, 0]
    composed = absolute_phase(wrapped_phase(ps), fringe_order(bits_planes), complementary_order(bits_planes, comp_bit))
    torch.testing.assert_close(res.phase, composed.masked_fill(~res.valid, float("nan")), equal_nan=True, atol=1e-4, rtol=1e-6)


def test_background_frames_threshold_the_gray_code():
    """docs/scan_format.md: the Gray code is read against the first sequence's background."""
    period, bits = 8.0, 4
    x = coordinate_map(period, bits, 10, 12, seed=5)
    first = render(x, 4, period, bits)
    # A dim 3-step sequence whose own background (0.05 + 0.15/2) sits below every Gray image.
    dim = 0.05 + 0.15 * phase_shift_intensity(x, 3, period)
    own = decode_sequence(dim, first["gray"], period=period, complementary=first["comp"])
    assert not torch.allclose(own.phase, TWO_PI * x / period, atol=1e-4)
    fixed = decode_sequence(dim, first["gray"], period=period, complementary=first["comp"], background_frames=first["ps"])
    torch.testing.assert_close(fixed.phase, TWO_PI * x / period, atol=1e-4, rtol=0)
    q = lambda t: (t * 255).round().to(torch.uint8)  # noqa: E731
    fixed8 = decode_sequence(q(dim), q(first["gray"]), period=period, complementary=q(first["comp"]), background_frames=q(first["ps"]))
    torch.testing.assert_close(fixed8.phase.double(), TWO_PI * x / period, atol=0.03, rtol=0)
    with pytest.raises(ValueError, match="background_frames"):
        decode_sequence(dim, first["gray"], period=period, background_frames=first["ps"][..., :5])


@pytest.mark.parametrize("mode", ["inverse", "white_black", "background"])
def test_blocked_cpu_path_equals_whole_map_decoding(monkeypatch, mode):
    """decode_sequence decodes large CPU maps in row blocks; force blocks on a small map."""
    from src.structured_light import decode as decode_module

    period, bits = 6.0, 5
    x = torch.rand(2, 37, 29, generator=torch.Generator().manual_seed(7), dtype=torch.float64) * period * 2**bits
    cap = {k: (v * 255).round().to(torch.uint8) for k, v in render(x, 4, period, bits, a=0.1, b=0.85).items()}
    cap["ps"][0, 2, 3:6, 4:9] = 255
    kwargs = dict(period=period, complementary=cap["comp"], inverse=cap["inverse"], white=cap["white"], black=cap["black"], options=DecodeOptions(threshold=mode))
    whole = decode_sequence(cap["ps"], cap["gray"], **kwargs)
    monkeypatch.setattr(decode_module, "_BLOCK_PIXELS", 29 * 4)  # 4-row blocks, last one partial
    blocked = decode_sequence(cap["ps"], cap["gray"], **kwargs)
    for field in ("order", "saturated", "valid"):
        assert torch.equal(getattr(blocked, field), getattr(whole, field)), field
    for field in ("phase", "wrapped", "modulation", "background"):  # atan2 may differ by 1 ulp (SIMD vs tail)
        torch.testing.assert_close(getattr(blocked, field), getattr(whole, field), equal_nan=True, rtol=1e-6, atol=1e-6, msg=field)
    assert not whole.valid.all() and whole.valid.any()
    plain = decode_sequence(cap["ps"], cap["gray"], period=period, background_frames=cap["ps"][:, :3])
    monkeypatch.setattr(decode_module, "_BLOCK_PIXELS", 1 << 18)
    torch.testing.assert_close(plain.phase, decode_sequence(cap["ps"], cap["gray"], period=period, background_frames=cap["ps"][:, :3]).phase, equal_nan=True)


def test_phase_usable_is_the_complement_of_the_non_phase_regions():
    """Modulation, saturation and underexposure each remove a pixel; integer frames read like their float copies."""
    x = torch.linspace(0, 40, 24, dtype=torch.float64).view(1, 4, 6)
    frames = 0.45 + 0.35 * phase_shift_intensity(x, 3, 10.0)
    frames[0, 0, 0, 0] = 1.0                               # a clipped frame
    frames[0, :, 0, 1] = 0.5                               # flat: no modulation
    dark_but_modulated = 0.015 + 0.012 * torch.cos(torch.arange(3) * TWO_PI / 3)
    frames[0, :, 0, 3] = dark_but_modulated.to(frames.dtype)  # B = 3 grey levels, brightest 7 grey levels
    q = (frames * 255).round().to(torch.uint8)
    keep = phase_usable(q)
    dropped = torch.zeros_like(keep)
    dropped[0, 0, [0, 1, 3]] = True
    assert torch.equal(keep, ~dropped)
    assert torch.equal(keep, phase_usable(q.float() / 255))
    assert phase_usable(q, underexposure=0.0)[0, 0, 3]     # only the underexposure rule dropped it
    assert phase_usable(q, saturation_level=2.0)[0, 0, 0]  # only the saturation rule dropped it


def test_decode_options_validate_and_name_the_key():
    from src.structured_light import DecodeOptions

    assert DecodeOptions.from_config(None) == DecodeOptions()
    opts = DecodeOptions.from_config({"_target_": "src.structured_light.decode_options.DecodeOptions", "min_modulation": 3})
    assert opts.min_modulation == 3.0 and isinstance(opts.min_modulation, float)
    assert DecodeOptions.from_config(opts.to_dict()) == opts
    for config, match in [
        ({"min_modulaton": 1.5}, r"model\.decode\.min_modulaton: unknown decode option"),
        ({"saturation_aware": True}, r"saturated: fit"),
        ({"saturated": "clip"}, r"model\.decode\.saturated: expected one of \('drop', 'keep', 'fit'\)"),
        ({"threshold": "otsu"}, r"model\.decode\.threshold"),
        ({"min_gray_contrast": -1}, r"model\.decode\.min_gray_contrast"),
        ({"saturation_level": 1.5}, r"model\.decode\.saturation_level.*saturated: keep"),
        ({"order_repair": "yes"}, r"model\.decode\.order_repair: expected true or false"),
        ({"_target_": "torch.nn.Identity"}, r"model\.decode\._target_"),
    ]:
        with pytest.raises(ValueError, match=match):
            DecodeOptions.from_config(config, "model.decode")
    with pytest.raises(TypeError, match="options: expected DecodeOptions"):
        decode_sequence(torch.rand(1, 4, 4, 4), torch.rand(1, 3, 4, 4), period=8.0, options={"min_modulation": 1.0})
    assert DecodeOptions().level_for(255.0) == 254 / 255 and DecodeOptions().level_for(1.0) == 254 / 255
    assert DecodeOptions().level_for(65535.0) == 65534 / 65535
    assert DecodeOptions(saturation_level=0.9).level_for(65535.0) == 0.9


@pytest.mark.parametrize("as_uint8", [False, True])
def test_saturation_rules_drop_keep_fit(as_uint8):
    """drop: a clipped frame makes no point; keep: validity by modulation alone, the frames as
    they are; fit: the unclipped frames, a point where >= 3 remain."""
    from src.structured_light import DecodeOptions

    period, bits = 8.0, 5
    x = coordinate_map(period, bits, seed=4)
    cap = render(x, 12, period, bits, 0.0)
    gain = torch.linspace(0.9, 1.8, x.shape[-1], dtype=x.dtype)
    frames = (cap["ps"] * gain).clamp(max=1.0)  # a highlight to the right clips some of the 12 frames
    if as_uint8:
        frames, gray, comp = ((t * 255).round().to(torch.uint8) for t in (frames, cap["gray"], cap["comp"]))
    else:
        gray, comp = cap["gray"], cap["comp"]
    res = {rule: decode_sequence(frames, gray, period=period, complementary=comp, options=DecodeOptions(saturated=rule))
           for rule in ("drop", "keep", "fit")}
    clipped = saturation_mask(frames)
    assert clipped.any() and not clipped.all()
    for r in res.values():
        assert torch.equal(r.saturated, clipped)  # reported whatever the rule
    assert torch.equal(res["drop"].valid, res["keep"].valid & ~clipped)
    mod_ok = modulation(frames) * 255 >= 1.5
    assert torch.equal(res["keep"].valid, mod_ok & torch.isfinite(modulation(frames)))
    torch.testing.assert_close(res["keep"].phase[res["drop"].valid], res["drop"].phase[res["drop"].valid])
    assert torch.equal(res["fit"].valid & ~clipped, res["drop"].valid)
    fitted = res["fit"].valid & clipped
    assert fitted.any() and (res["fit"].n_used[fitted] >= 3).all()
    truth = TWO_PI * x / period
    assert (res["fit"].phase[fitted] - truth[fitted]).abs().max() < 0.05
    assert (res["keep"].phase[fitted] - truth[fitted]).abs().mean() > (res["fit"].phase[fitted] - truth[fitted]).abs().mean()
    no_comp = decode_sequence(frames, gray, period=period, complementary=comp, options=DecodeOptions(complementary=False))
    plain = decode_sequence(frames, gray, period=period)
    assert torch.equal(no_comp.order, plain.order)
