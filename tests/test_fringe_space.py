"""The ``fringe`` restoration head's output space, its normalised target, and the budget LR schedule."""

from __future__ import annotations

import math

import pytest
import torch

from src.models.components.blocks import RestorationOutput
from src.models.components.fringe_space import (
    FRINGE_AMPLITUDE,
    filter_harmonic,
    gate_by_amplitude,
    harmonic,
    ideal_fringes,
    neighbourhood,
    normalised_channels,
    project_to_fringes,
)
from src.models.components.mafusionnet import MAFusionNet
from src.structured_light.decode import modulation, phase_usable, wrapped_phase
from src.utils.callbacks import BudgetCosineLR


def fringes(steps: int = 3, h: int = 12, w: int = 16, a: float = 0.3, b: float = 0.2, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    phase = torch.rand(1, h, w, generator=gen, dtype=torch.float64) * 2 * math.pi
    delta = torch.arange(steps, dtype=torch.float64).view(1, steps, 1, 1) * 2 * math.pi / steps
    return a + b * torch.cos(phase[:, None] + delta), phase


@pytest.mark.parametrize("steps", [3, 4, 12])
def test_ideal_fringes_keep_the_phase_and_set_the_amplitude(steps):
    frames, phase = fringes(steps)
    keep = torch.ones_like(phase, dtype=torch.bool)
    keep[0, 0, :4] = False
    ideal = ideal_fringes(frames, keep)
    assert torch.allclose(wrapped_phase(ideal)[keep], phase[keep], atol=1e-9)
    assert torch.allclose(modulation(ideal)[keep], torch.full_like(phase[keep], FRINGE_AMPLITUDE))
    assert torch.allclose(ideal[0, :, 0, :4], torch.full_like(ideal[0, :, 0, :4], 0.5))
    # Ideal fringes are their own projection; the projection removes the background and harmonics.
    assert torch.allclose(project_to_fringes(ideal), ideal)
    distorted = frames + 0.05 * torch.cos(2 * (phase[:, None] + torch.arange(steps).view(1, -1, 1, 1) * 2 * math.pi / steps))
    if steps > 4:  # the 2nd harmonic is orthogonal to the 1st for N > 4 (N = 3, 4 alias it)
        assert torch.allclose(wrapped_phase(project_to_fringes(distorted)), phase, atol=1e-9)


def test_usable_excludes_clipped_dark_and_flat_pixels():
    frames, _ = fringes()
    frames[0, 0, 0, 0] = 1.0                 # clipped frame
    frames[0, :, 0, 1] = 0.01                # dark and flat
    frames[0, :, 0, 2] = 0.5                 # bright but flat
    keep = phase_usable(frames)
    assert not keep[0, 0, :3].any() and keep[0, 1:].all()


def test_fringe_head_starts_at_the_capture_phase_and_flattens_npr_pixels():
    frames, phase = fringes(3)
    frames = frames.float()
    frames[0, :, 2, 3] = 1.0                 # a fully clipped pixel: no phase to copy
    head = RestorationOutput(4, 3, "fringe")
    out = head(torch.randn(1, 4, 12, 16), frames)
    ok = torch.ones(12, 16, dtype=torch.bool)
    ok[2, 3] = False
    err = torch.remainder(wrapped_phase(out)[0] - phase[0].float() + math.pi, 2 * math.pi) - math.pi
    assert err[ok].abs().max() < 1e-4
    assert torch.allclose(out[0, :, 2, 3], torch.full((3,), 0.5))


def test_confidence_floor_gates_only_in_eval_mode():
    ideal = ideal_fringes(*[fringes(3)[0], torch.ones(1, 12, 16, dtype=torch.bool)])
    weak = 0.5 + 0.3 * (ideal - 0.5)          # amplitude 0.3 x the ideal one
    assert torch.allclose(gate_by_amplitude(weak, 0.5), torch.full_like(weak, 0.5))
    assert torch.allclose(gate_by_amplitude(weak, 0.2), weak)
    net = MAFusionNet(channels=3, stem_width=4, widths=[8, 8, 8, 8, 8], depths=[1, 1, 1, 1], heads=[1, 1, 1, 1],
                      phase_input="never", output="fringe", confidence_floor=0.5)
    torch.nn.init.normal_(net.output.head.weight, std=0.05)  # a "trained" head: amplitudes of every size
    x = torch.rand(2, 3, 32, 32)

    def amplitudes():
        b_cos, b_sin = harmonic(net(x))
        return torch.sqrt(b_cos**2 + b_sin**2)

    net.train()
    a_train = amplitudes()
    between = (a_train > 1e-3) & (a_train < 0.5 * FRINGE_AMPLITUDE)
    assert between.any()
    net.eval()
    a_eval = amplitudes()
    # (batch norm changes the features between modes, so compare distributions, not pixels)
    assert ((a_eval < 1e-6) | (a_eval >= 0.5 * FRINGE_AMPLITUDE - 1e-6)).all()


def test_neighbourhood_lists_each_pixels_neighbours_zero_outside():
    x = torch.arange(12.0).view(1, 1, 3, 4)
    near = neighbourhood(x, 3)
    assert near.shape == (1, 9, 3, 4)
    assert torch.equal(near[:, 4], x[:, 0])                      # centre
    assert near[0, :, 1, 1].tolist() == [0, 1, 2, 4, 5, 6, 8, 9, 10]
    assert near[0, :, 0, 0].tolist() == [0, 0, 0, 0, 0, 1, 0, 4, 5]
    with pytest.raises(ValueError, match="odd square"):
        filter_harmonic(x, x, torch.ones(1, 4, 3, 4))


def test_filter_harmonic_averages_with_per_pixel_kernels():
    b_cos, b_sin = torch.rand(2, 1, 1, 6, 7)
    box = torch.full((1, 9, 6, 7), 1 / 9)
    f_cos, _ = filter_harmonic(b_cos, b_sin, box)
    assert torch.allclose(f_cos[0, 0, 2, 3], b_cos[0, 0, 1:4, 2:5].mean())
    centre = torch.zeros(1, 9, 6, 7)
    centre[:, 4] = 1
    assert torch.equal(filter_harmonic(b_cos, b_sin, centre)[1], b_sin)


def test_kernel_head_starts_near_the_capture_phase_and_learns_to_average_noise():
    smooth_phase = torch.linspace(0, 6, 16, dtype=torch.float64).view(1, 1, 16).expand(1, 16, 16)
    delta = torch.arange(3, dtype=torch.float64).view(1, 3, 1, 1) * 2 * math.pi / 3
    clean = (0.3 + 0.03 * torch.cos(smooth_phase[:, None] + delta)).float()
    noisy = clean + 0.004 * torch.randn(clean.shape, generator=torch.Generator().manual_seed(0))
    head = RestorationOutput(4, 3, "fringe", kernel_size=5)
    features = torch.randn(1, 4, 16, 16)

    def error(out):
        err = torch.remainder(wrapped_phase(out)[0] - smooth_phase[0].float() + math.pi, 2 * math.pi) - math.pi
        return err[2:-2, 2:-2].abs().mean()

    with torch.no_grad():
        start, capture = error(head(features, noisy)), error(noisy)
    assert abs(start - capture) < 0.25 * capture        # near the identity at initialisation
    optimiser = torch.optim.Adam(head.kernel_head.parameters(), lr=0.05)
    target = ideal_fringes(clean, torch.ones(1, 16, 16, dtype=torch.bool))
    for _ in range(150):
        optimiser.zero_grad()
        ((head(features, noisy) - target) ** 2).mean().backward()
        optimiser.step()
    with torch.no_grad():
        assert error(head(features, noisy)) < 0.7 * capture   # the kernels average the noise down
    with pytest.raises(ValueError, match="kernel_size"):
        RestorationOutput(4, 3, "residual", kernel_size=5)


def test_fringe_head_needs_a_whole_stack():
    with pytest.raises(ValueError, match="whole N-step stack"):
        RestorationOutput(4, 1, "fringe")


def test_budget_cosine_factor_runs_from_one_to_the_floor():
    cb = BudgetCosineLR(floor=0.1)
    assert cb.factor(0.0) == pytest.approx(1.0)
    assert cb.factor(0.5) == pytest.approx(0.55)
    assert cb.factor(1.0) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="floor"):
        BudgetCosineLR(floor=1.5)


def test_normalised_channels_show_a_dark_fringe_like_a_bright_one():
    frames, phase = fringes(3)
    dark = 0.02 + 0.02 * (frames - frames.mean(1, keepdim=True)) / frames.std()
    bright = normalised_channels(frames)
    dim = normalised_channels(dark)
    assert bright.shape == (frames.shape[0], 4, *frames.shape[-2:])
    torch.testing.assert_close(dim[:, :3], bright[:, :3], atol=1e-6, rtol=0)  # same phase, same ideal fringe
    assert (dim[:, 3] < bright[:, 3]).all() and (dim[:, 3] > 0).all() and (bright[:, 3] <= 1).all()


def test_phase_ramp_compensation_makes_neighbours_agree_on_a_ramp():
    """``compensate_phase_ramp``: on a tilted linear phase every neighbour comes out with the centre's
    phase, so a flat 7x7 average keeps the fringe (amplitude and phase) where the plain average of the
    neighbours blurs it; on a noisy ramp the compensated average has far less phase error than the raw
    phasor. ``local_phase_step`` reads the ramp's step along x and y."""
    import math

    from src.models.components.fringe_space import compensate_phase_ramp, filter_harmonic, local_phase_step

    y, x = torch.meshgrid(torch.arange(40.0), torch.arange(48.0), indexing="ij")
    phi = 2 * math.pi * x / 11.0 + 0.15 * y + 0.4
    b_cos, b_sin = (0.4 * torch.cos(phi))[None, None], (0.4 * torch.sin(phi))[None, None]
    step_x_cos, step_x_sin, step_y_cos, step_y_sin = local_phase_step(b_cos, b_sin, 7)
    inner = (slice(None), slice(None), slice(4, -4), slice(4, -4))
    assert torch.allclose(torch.atan2(step_x_sin, step_x_cos)[inner], torch.full_like(phi, 2 * math.pi / 11)[None, None][inner], atol=1e-5)
    assert torch.allclose(torch.atan2(step_y_sin, step_y_cos)[inner], torch.full_like(phi, 0.15)[None, None][inner], atol=1e-5)
    n_cos, n_sin = compensate_phase_ramp(b_cos, b_sin, 7)
    wrapped = torch.remainder(torch.atan2(n_sin, n_cos) - phi + math.pi, 2 * math.pi) - math.pi
    assert wrapped[inner].abs().max() < 1e-4

    def wrap(d):
        return torch.remainder(d + math.pi, 2 * math.pi) - math.pi

    weights = torch.softmax(torch.randn(1, 49, 40, 48, generator=torch.Generator().manual_seed(2)), 1)
    fused = filter_harmonic(b_cos, b_sin, weights, compensate=True)       # the row-wise form of the same sum
    assert torch.allclose(fused[0], (n_cos * weights).sum(1, keepdim=True), atol=1e-6)
    assert torch.allclose(fused[1], (n_sin * weights).sum(1, keepdim=True), atol=1e-6)

    flat = torch.full((1, 49, 40, 48), 1.0 / 49)
    plain_cos, plain_sin = filter_harmonic(b_cos, b_sin, flat)
    comp_cos, comp_sin = filter_harmonic(b_cos, b_sin, flat, compensate=True)
    assert torch.hypot(comp_cos, comp_sin)[inner].min() > 0.399           # the fringe survives the average
    assert torch.hypot(plain_cos, plain_sin)[inner].max() < 0.2          # averaged across the fringes, it fades
    torch.manual_seed(0)
    noisy_cos = b_cos + 0.15 * torch.randn_like(b_cos)
    noisy_sin = b_sin + 0.15 * torch.randn_like(b_sin)
    raw = wrap(torch.atan2(noisy_sin, noisy_cos) - phi)[inner].abs().mean()
    comp_cos, comp_sin = filter_harmonic(noisy_cos, noisy_sin, flat, compensate=True)
    averaged = wrap(torch.atan2(comp_sin, comp_cos) - phi)[inner].abs().mean()
    assert averaged < 0.35 * raw, (float(averaged), float(raw))
