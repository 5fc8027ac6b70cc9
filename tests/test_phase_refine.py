"""Local-fit phase refinement: it denoises dim pixels, leaves the rest bit for bit, keeps what classic gets right."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from src.structured_light.phase_refine import (
    CameraNoise,
    PhaseRefineOptions,
    phase_noise_std,
    refine_phase,
)
from src.structured_light.phase_shift import wrapped_phase

TOL = 0.1
SIZE = 96


def _grid() -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel rows and columns ``(H, W)``, float64."""
    return torch.meshgrid(torch.arange(SIZE, dtype=torch.float64), torch.arange(SIZE, dtype=torch.float64), indexing="ij")


def _surface(period: float, curvature: float) -> torch.Tensor:
    """A smooth absolute phase (H, W): a fringe ramp along x with a bowl on top, float64."""
    y, x = _grid()
    return 2 * math.pi * x / period + curvature * ((x - SIZE / 2) ** 2 + 0.5 * (y - SIZE / 3) ** 2)


def _capture(truth: torch.Tensor, amplitude: torch.Tensor, noise_gain: float = 1.0, seed: int = 0,
             camera: CameraNoise = CameraNoise()) -> tuple[torch.Tensor, torch.Tensor]:
    """3-step frames ``(3, H, W)`` in [0, 1] of ``truth`` with modulation ``amplitude`` (grey levels) and the
    camera's noise times ``noise_gain``; their absolute phase (the true fringe order)."""
    gen = torch.Generator().manual_seed(seed)
    level = amplitude + 6.0  # no frame at black: a clipped dark frame would bias the phase
    shifts = torch.arange(3, dtype=torch.float64).view(3, 1, 1) * 2 * math.pi / 3
    clean = level + amplitude * torch.cos(truth + shifts)
    sigma = torch.sqrt(camera.read_noise ** 2 + camera.shot_noise * clean.clamp_min(0))
    frames = ((clean + noise_gain * sigma * torch.randn(clean.shape, generator=gen, dtype=torch.float64)) / 255.0).clamp(0, 1)
    wrapped = wrapped_phase(frames[None])[0].double()
    phase = wrapped + 2 * math.pi * torch.round((truth - wrapped) / (2 * math.pi))
    return frames.float(), phase.float()


def _accurate(phase: torch.Tensor, truth: torch.Tensor, region: torch.Tensor) -> float:
    return float(((phase.double() - truth).abs() < TOL)[region].double().mean())


@pytest.mark.parametrize("period", [9.0, 20.0, 60.0])
def test_dim_pixels_gain_and_the_right_ones_stay_right(period: float) -> None:
    truth = _surface(period, 2e-4)
    amplitude = torch.full(truth.shape, 60.0, dtype=torch.float64)  # bright: noise under min_noise
    amplitude[:, : SIZE // 2] = 6.0  # a dim half: classic 3-step noise about 0.14 rad there
    frames, classic = _capture(truth, amplitude)
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    out = refine_phase(classic, phase_noise_std(frames), eligible)
    inner = torch.zeros_like(eligible)
    inner[4:-4, 4:-4] = True
    dim = inner.clone()
    dim[:, SIZE // 2 - 4:] = False
    before, after = _accurate(classic, truth, dim), _accurate(out.phase, truth, dim)
    assert before < 0.6 and after > before + 0.25, (before, after)
    right = ((classic.double() - truth).abs() < TOL) & inner
    kept = ((out.phase.double() - truth).abs() < TOL)[right].double().mean()
    assert kept >= 0.995, float(kept)
    # bright pixels (noise below min_noise) and the unrefined ones keep their phase bit for bit
    assert torch.equal(out.phase[~out.refined], classic[~out.refined])
    assert not out.refined[:, SIZE // 2 + 4:].any()
    assert 0.8 < out.noise_scale < 1.2  # the camera model is the one that made the noise


def test_noise_scale_is_calibrated_on_the_scan() -> None:
    truth = _surface(20.0, 0.0)
    amplitude = torch.full(truth.shape, 8.0, dtype=torch.float64)
    frames, classic = _capture(truth, amplitude, noise_gain=2.0, seed=1)
    out = refine_phase(classic, phase_noise_std(frames), torch.ones(truth.shape, dtype=torch.bool))
    assert 1.7 < out.noise_scale < 2.3, out.noise_scale
    right = ((classic.double() - truth).abs() < TOL)
    right[:4], right[-4:], right[:, :4], right[:, -4:] = False, False, False, False
    assert ((out.phase.double() - truth).abs() < TOL)[right].double().mean() >= 0.995


def test_a_step_between_surfaces_is_not_smoothed_over() -> None:
    truth = _surface(20.0, 0.0)
    truth[:, SIZE // 2:] += 1.3  # another surface: a phase step inside every window that crosses it
    amplitude = torch.full(truth.shape, 7.0, dtype=torch.float64)
    frames, classic = _capture(truth, amplitude, seed=2)
    out = refine_phase(classic, phase_noise_std(frames), torch.ones(truth.shape, dtype=torch.bool))
    band = torch.zeros(truth.shape, dtype=torch.bool)
    band[4:-4, SIZE // 2 - 3: SIZE // 2 + 3] = True
    right = ((classic.double() - truth).abs() < TOL) & band
    assert ((out.phase.double() - truth).abs() < TOL)[right].double().mean() >= 0.99
    far = torch.zeros_like(band)
    far[4:-4, 6: SIZE // 2 - 10] = True
    assert out.refined[far].double().mean() > 0.5  # away from the step the fit is taken
    assert out.refined[band].double().mean() < out.refined[far].double().mean() / 2


def _with_and_without(truth: torch.Tensor, amplitude: float, seed: int, test: PhaseRefineOptions) -> list:
    """``(refined share, classic-right pixels lost, noise scale)`` of the default refinement and of ``test``, on a
    uniform capture of ``truth`` (away from the border); ``test`` leaves every pixel it does not refine as captured."""
    frames, classic = _capture(truth, torch.full(truth.shape, amplitude, dtype=torch.float64), seed=seed)
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    inner = torch.zeros_like(eligible)
    inner[4:-4, 4:-4] = True
    right = ((classic.double() - truth).abs() < TOL) & inner
    outs = [refine_phase(classic, phase_noise_std(frames), eligible, o) for o in (PhaseRefineOptions(), test)]
    assert torch.equal(outs[1].phase[~outs[1].refined], classic[~outs[1].refined])
    return [(float(o.refined[inner].double().mean()), int((((o.phase.double() - truth).abs() >= TOL) & right).sum()),
             o.noise_scale) for o in outs]


def test_shape_the_quadratic_does_not_follow_is_not_fitted_even_where_the_noise_scale_absorbs_it() -> None:
    # a fine ripple (gear teeth at this scale) in every window: the scan's median chi-square, and with it
    # the calibrated noise scale, rises, so the chi-square test no longer sees it; the residuals' lag-1
    # correlation does, since white camera noise never runs together
    y, x = _grid()
    rippled = _surface(20.0, 0.0) + 0.15 * torch.sin(2 * math.pi * x / 11) * torch.sin(2 * math.pi * y / 13)
    test = PhaseRefineOptions(max_correlation=0.2)
    (blind_share, blind_lost, scale), (share, lost, _) = _with_and_without(rippled, 20.0, 8, test)
    assert scale > 1.3, scale  # the ripple inflates the calibrated noise
    assert blind_share > 0.95 and share < 0.3, (blind_share, share)
    assert lost <= blind_lost, (lost, blind_lost)
    # on a surface the quadratic follows, the test leaves white noise's fits alone
    (blind_share, _, _), (share, _, _) = _with_and_without(_surface(20.0, 2e-4), 20.0, 9, test)
    assert share >= 0.97 * blind_share, (blind_share, share)


def test_a_narrower_window_catches_bumps_that_hide_in_the_noise() -> None:
    # small bumps (about 1.5 px, 0.3 rad) on a dim surface: a 9x9 quadratic flattens them, and at about
    # 0.16 rad of noise its chi-square barely sees it; a 7x7 window's fit follows them more closely, so the
    # cross-scale test refuses the 9x9 fits there
    y, x = _grid()
    bumps = sum(0.3 * torch.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * 1.5 ** 2))
                for cy in range(6, SIZE, 12) for cx in range(6, SIZE, 12))
    test = PhaseRefineOptions(check_radius=3)
    (blind_share, blind_lost, _), (share, lost, _) = _with_and_without(_surface(20.0, 0.0) + bumps, 7.0, 8, test)
    assert blind_lost > 100 and lost < 0.7 * blind_lost, (blind_lost, lost)
    assert share < blind_share
    # on a surface the quadratic follows, it refuses about the 5 % of fits a 2-sigma test refuses by chance
    (blind_share, blind_lost, _), (share, lost, _) = _with_and_without(_surface(20.0, 2e-4), 7.0, 9, test)
    assert 0.9 * blind_share <= share < blind_share and lost <= blind_lost, (blind_share, share, blind_lost, lost)


def test_only_eligible_pixels_change_and_ineligible_ones_are_not_neighbours() -> None:
    truth = _surface(20.0, 0.0)
    frames, classic = _capture(truth, torch.full(truth.shape, 7.0, dtype=torch.float64), seed=3)
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    eligible[20:40, 20:40] = False
    poisoned = classic.clone()
    poisoned[20:40, 20:40] = 1e3  # e.g. clipped pixels: a value that must not reach any fit
    a = refine_phase(classic, phase_noise_std(frames), eligible)
    b = refine_phase(poisoned, phase_noise_std(frames), eligible)
    assert torch.equal(b.phase[20:40, 20:40], poisoned[20:40, 20:40])
    assert torch.equal(a.phase[eligible], b.phase[eligible])
    nan = classic.clone()
    nan[50, 50] = float("nan")  # no phase: never refined, not a neighbour
    c = refine_phase(nan, phase_noise_std(frames), torch.ones(truth.shape, dtype=torch.bool))
    assert math.isnan(float(c.phase[50, 50])) and not c.refined[50, 50]
    assert torch.isfinite(c.phase[49:52, 49:52]).sum() == 8


def test_the_binned_level_reaches_noisier_pixels_and_keeps_them_right() -> None:
    truth = _surface(20.0, 1e-4)
    frames, classic = _capture(truth, torch.full(truth.shape, 3.5, dtype=torch.float64), seed=5)  # ~0.25 rad noise
    noise, eligible = phase_noise_std(frames), torch.ones(truth.shape, dtype=torch.bool)
    fine = refine_phase(classic, noise, eligible, PhaseRefineOptions(levels=1))
    both = refine_phase(classic, noise, eligible, PhaseRefineOptions(levels=2))
    assert (fine.refined & ~both.refined).sum() == 0  # the binned level only adds pixels
    assert both.refined.sum() > fine.refined.sum() + 500
    inner = torch.zeros_like(eligible)
    inner[8:-8, 8:-8] = True
    assert _accurate(both.phase, truth, inner) > _accurate(fine.phase, truth, inner) + 0.1
    right = ((classic.double() - truth).abs() < TOL) & inner
    assert ((both.phase.double() - truth).abs() < TOL)[right].double().mean() >= 0.995


def _beside_an_edge(seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Dim pixels (noise ~0.14 rad) right of an ineligible band (e.g. clipped), where every window is
    one-sided: ``(truth, frames, classic phase, eligible)``."""
    truth = _surface(20.0, 1e-4)
    frames, classic = _capture(truth, torch.full(truth.shape, 6.0, dtype=torch.float64), seed=seed)
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    eligible[:, :40] = False
    return truth, frames, classic, eligible


def test_an_agreeing_second_estimate_confirms_fits_beside_an_edge() -> None:
    truth, frames, classic, eligible = _beside_an_edge(seed=6)
    noise = phase_noise_std(frames)
    gen = torch.Generator().manual_seed(7)
    other = (truth + 0.02 * torch.randn(truth.shape, generator=gen, dtype=torch.float64)).float()  # a good net
    alone = refine_phase(classic, noise, eligible)
    both = refine_phase(classic, noise, eligible, other=other)
    edge = torch.zeros_like(eligible)
    edge[8:-8, 41:43] = True  # windows 2/3 full, their centroids beyond max_centroid: the fit alone is rarely sure
    assert not alone.refined[:, 41].any() and not alone.agreed.any()
    assert both.agreed[edge].double().mean() > 0.4
    assert _accurate(both.phase, truth, edge) > _accurate(alone.phase, truth, edge) + 0.15
    assert torch.equal(both.phase[alone.refined], alone.phase[alone.refined])  # sure fits come first
    assert (both.agreed & alone.refined).sum() == 0 and (both.agreed & ~eligible).sum() == 0
    assert torch.equal(both.phase[~both.refined], classic[~both.refined])
    # an agreed pixel is the mean of two values less than agree_gap apart
    assert float((both.phase - other)[both.agreed].abs().max()) < PhaseRefineOptions().agree_gap / 2 + 1e-6
    # the right pixels stay right
    right = ((classic.double() - truth).abs() < TOL) & eligible
    right[:8], right[-8:] = False, False
    assert ((both.phase.double() - truth).abs() < TOL)[right].double().mean() >= 0.995


def test_a_biased_or_missing_second_estimate_changes_nothing_it_should_not() -> None:
    truth, frames, classic, eligible = _beside_an_edge(seed=8)
    noise = phase_noise_std(frames)
    alone = refine_phase(classic, noise, eligible)
    biased = refine_phase(classic, noise, eligible, other=(truth + 0.3).float())  # a net off by 0.3 rad
    assert biased.agreed.double().mean() < 0.002
    right = ((classic.double() - truth).abs() < TOL) & eligible
    assert ((biased.phase.double() - truth).abs() < TOL)[right].double().mean() >= 0.995
    missing = refine_phase(classic, noise, eligible, other=torch.full(truth.shape, float("nan")))
    off = refine_phase(classic, noise, eligible, PhaseRefineOptions(agree_gap=None), other=truth.float())
    for out in (missing, off):
        assert not out.agreed.any() and torch.equal(out.phase, alone.phase)
    with pytest.raises(ValueError, match=r"phase \(96, 96\) and other \(96, 95\) must have one shape"):
        refine_phase(classic, noise, eligible, other=truth[:, :-1].float())


def test_precise_pixels_take_the_mean_with_an_agreeing_second_estimate() -> None:
    truth = _surface(20.0, 1e-4)
    frames, classic = _capture(truth, torch.full(truth.shape, 60.0, dtype=torch.float64), seed=9)
    noise = phase_noise_std(frames)
    assert float(noise.max()) <= PhaseRefineOptions().min_noise  # every pixel precise: none is fitted
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    gen = torch.Generator().manual_seed(10)
    other = (truth + 0.015 * torch.randn(truth.shape, generator=gen, dtype=torch.float64)).float()
    alone = refine_phase(classic, noise, eligible, other=other, options=PhaseRefineOptions(agree_precise=False))
    assert not alone.refined.any() and torch.equal(alone.phase, classic)
    both = refine_phase(classic, noise, eligible, other=other)
    assert both.agreed.double().mean() > 0.9 and torch.equal(both.agreed, both.refined)
    moved = (both.phase - classic).abs()
    assert float(moved.max()) < PhaseRefineOptions().agree_gap / 2 + 1e-6
    assert torch.equal(both.phase[~both.agreed], classic[~both.agreed])
    error_before = float((classic.double() - truth).abs().mean())
    error_after = float((both.phase.double() - truth).abs().mean())
    assert error_after < 0.8 * error_before  # two estimates with independent errors: about 1 / sqrt(2)
    assert _accurate(both.phase, truth, eligible) >= _accurate(classic, truth, eligible)
    biased = refine_phase(classic, noise, eligible, other=(truth + 0.3).float())
    assert not biased.agreed.any() and torch.equal(biased.phase, classic)
    outside = eligible.clone()
    outside[:, :30] = False  # ineligible pixels (e.g. clipped) never take the other estimate
    part = refine_phase(classic, noise, outside, other=other)
    assert not part.agreed[:, :30].any() and torch.equal(part.phase[:, :30], classic[:, :30])


def test_chunking_gives_the_same_result() -> None:
    truth = _surface(15.0, 1e-4)
    frames, classic = _capture(truth, torch.full(truth.shape, 7.0, dtype=torch.float64), seed=4)
    noise, eligible = phase_noise_std(frames), torch.ones(truth.shape, dtype=torch.bool)
    whole = refine_phase(classic, noise, eligible)
    parts = refine_phase(classic, noise, eligible, PhaseRefineOptions(chunk=777))
    assert torch.equal(whole.refined, parts.refined)
    torch.testing.assert_close(whole.phase, parts.phase)


def _refit_every_window(values, sigmas, weights0, terms, cut, iterations):
    """The reweighted fits done plainly, in the same float32 arithmetic: every window refitted on every
    pass -> (coef, chi2, kept share)."""
    products = (terms[:, None] * terms[None]).reshape(36, -1).T
    weights = weights0
    for step in range(iterations + 1):
        normal = (weights @ products).view(-1, 6, 6)
        diagonal = normal.diagonal(dim1=1, dim2=2)
        diagonal.add_(1e-6 * diagonal.mean(1, keepdim=True) + 1e-30)
        rhs = ((weights * values) @ terms.T)[..., None]
        coef = torch.linalg.solve_ex(normal, rhs)[0][..., 0]
        residual = (values - coef @ terms) / sigmas
        inlier = (weights0 > 0) & (residual.abs() < cut)
        if step < iterations:
            weights = weights0 * inlier
    used = inlier & (weights > 0)
    n_used = used.sum(1)
    return coef, (residual.square() * used).sum(1) / (n_used - 6), n_used / (weights0 > 0).sum(1)


def test_only_windows_whose_kept_neighbours_change_are_refitted_and_the_fits_are_the_plain_ones() -> None:
    from src.structured_light import phase_refine

    gen = torch.Generator().manual_seed(3)
    dy, dx, terms = phase_refine._window(4)
    count, width = 3000, terms.shape[1]
    surface = torch.randn(count, 6, generator=gen) * torch.tensor([0.0, 2.0, 1.0, 0.3, 0.2, 0.3])
    sigmas = 0.02 + 0.1 * torch.rand(count, width, generator=gen)
    values = surface @ terms + sigmas * torch.randn(count, width, generator=gen)
    jumps = torch.rand(count, width, generator=gen) < 0.015  # fringe-order errors: most windows have one
    values = values + 2 * math.pi * jumps
    weights0 = torch.where(torch.rand(count, width, generator=gen) < 0.9, sigmas ** -2, 0.0)  # some not usable
    fast = phase_refine._fit_chunk(values, sigmas, weights0, terms, 3.0, 2)
    coef, chi2, inliers = _refit_every_window(values, sigmas, weights0, terms, 3.0, 2)
    fitted = fast["enough"]
    assert float(fitted.double().mean()) > 0.99
    torch.testing.assert_close(fast["inliers"], inliers)  # the same neighbours left out of every window
    torch.testing.assert_close(fast["chi2"][fitted], chi2[fitted], rtol=1e-3, atol=1e-3)
    # the coefficients of the windows that keep most of their neighbours (a thin one is ill-conditioned)
    kept = fitted & (inliers >= 0.5)
    torch.testing.assert_close(fast["coef"][kept], coef[kept], rtol=1e-4, atol=1e-4)
    assert 0.5 < float((inliers < 1).double().mean()) < 1  # most windows had a neighbour to leave out, not all


def test_floored_weights_report_the_estimators_own_std() -> None:
    # weights other than 1 / sigma^2 give another estimator; its std under the noise is the sandwich
    # N^-1 (X' W S W X) N^-1, not N^-1: fits of pure noise must scatter as the reported std says
    from src.structured_light import phase_refine

    gen = torch.Generator().manual_seed(5)
    _, _, terms = phase_refine._window(4)
    count, width = 20000, terms.shape[1]
    sigma = torch.where(torch.rand(width, generator=gen) < 0.15, 0.01, 0.3).expand(count, width)  # a few bright ones
    values = sigma * torch.randn(count, width, generator=gen)
    floored = (sigma.square() + 0.15 ** 2).reciprocal()
    for weights, flag in ((sigma ** -2, False), (floored, True)):
        fit = phase_refine._fit_chunk(values, sigma, weights, terms, math.inf, 0, floored=flag)
        reported = float(fit["inverse"][:, 0, 0].mean().sqrt())
        assert float(fit["coef"][:, 0].std()) == pytest.approx(reported, rel=0.03)
    naive = float(phase_refine._fit_chunk(values, sigma, floored, terms, math.inf, 0)["inverse"][:, 0, 0].mean().sqrt())
    assert naive > 1.5 * reported  # the inverse normal matrix of the floored weights is not this std


def test_a_few_bright_biased_neighbours_do_not_settle_a_dim_pixels_fit() -> None:
    # a dim surface (noise about 0.2 rad) dotted with bright pixels whose phase a bias puts 0.3 rad off,
    # as glints with blooming around them: weighted by 1 / sigma^2 alone, the bright pixels settle the dim
    # pixels' fits and carry the bias over; the weight floor keeps them to their share
    truth = _surface(20.0, 0.0)
    gen = torch.Generator().manual_seed(6)
    bright = torch.rand(truth.shape, generator=gen, dtype=torch.float64) < 0.08
    amplitude = torch.where(bright, 60.0, 5.0).double()
    frames, classic = _capture(truth, amplitude, seed=6)
    phase = torch.where(bright, classic + 0.3, classic)
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    dim = ~bright
    dim[:4] = dim[-4:] = False
    dim[:, :4] = dim[:, -4:] = False
    results = {}
    for floor in (0.0, PhaseRefineOptions().weight_floor):
        out = refine_phase(phase, phase_noise_std(frames), eligible, PhaseRefineOptions(weight_floor=floor))
        moved = out.refined & dim
        results[floor] = (float((out.phase.double() - truth).abs()[moved].median()), _accurate(out.phase, truth, dim))
    (plain_error, plain_accurate), (floored_error, floored_accurate) = results.values()
    assert plain_error > 0.05 and floored_error < plain_error / 2, results  # measured: 0.067 and 0.024 rad
    assert floored_accurate > plain_accurate + 0.3, results  # measured: 51 % and 99.9 % within 0.1 rad


def _gamma_capture(truth: torch.Tensor, amplitude: torch.Tensor, gamma: float, seed: int,
                   steps: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """``_capture`` (``steps`` frames) through a projector of residual ``gamma``: ``level + 2 amplitude (p^gamma - 1/2)``,
    ``p`` the pattern ``(1 + cos(phi + shift)) / 2``; its N-step phase carries the harmonic error ``~ sin(N phi)``."""
    gen = torch.Generator().manual_seed(seed)
    shifts = torch.arange(steps, dtype=torch.float64).view(steps, 1, 1) * 2 * math.pi / steps
    pattern = (1 + torch.cos(truth + shifts)) / 2
    clean = amplitude + 6.0 + 2 * amplitude * (pattern ** gamma - 0.5)
    camera = CameraNoise()
    sigma = torch.sqrt(camera.read_noise ** 2 + camera.shot_noise * clean.clamp_min(0))
    frames = ((clean + sigma * torch.randn(clean.shape, generator=gen, dtype=torch.float64)) / 255.0).clamp(0, 1)
    wrapped = wrapped_phase(frames[None])[0].double()
    return frames.float(), (wrapped + 2 * math.pi * torch.round((truth - wrapped) / (2 * math.pi))).float()


def _half_dim(period: float, gamma: float, seed: int,
              steps: int = 3) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(truth, frames, classic, bright)``: ``_surface`` through ``_gamma_capture``, its left half dim."""
    truth = _surface(period, 2e-4)
    amplitude = torch.full(truth.shape, 40.0, dtype=torch.float64)
    amplitude[:, : SIZE // 2] = 6.0
    frames, classic = _gamma_capture(truth, amplitude, gamma, seed, steps)
    return truth, frames, classic, amplitude > 20


@pytest.mark.parametrize("period", [9.0, 20.0, 40.0, 60.0])
def test_the_harmonic_error_of_a_residual_gamma_is_measured_and_taken_out_of_the_fits(period: float) -> None:
    # a projector gamma of 1.3 puts a ~0.085 rad ripple at 3x the fringe frequency on every pixel; at 60 px
    # the ripple is 20 px long and a 9x9 quadratic follows most of it: it is measured over a wider window
    truth, frames, classic, bright = _half_dim(period, 1.3, seed=4)
    terms = torch.stack([torch.sin(3 * truth), torch.cos(3 * truth)], -1)[bright]  # the ripple where noise is low
    expected = torch.linalg.lstsq(terms, (classic.double() - truth)[bright][:, None]).solution[:, 0]
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    noise = phase_noise_std(frames)
    out = refine_phase(classic, noise, eligible, steps=3)
    plain = refine_phase(classic, noise, eligible, PhaseRefineOptions(harmonic=False), steps=3)
    assert plain.harmonic is None and refine_phase(classic, noise, eligible).harmonic is None  # no steps: no step
    assert math.hypot(*expected.tolist()) > 0.05
    assert math.dist(out.harmonic, expected.tolist()) < 0.15 * math.hypot(*expected.tolist())
    assert torch.equal(out.phase[~out.refined], classic[~out.refined])  # the pixels no fit refines keep theirs
    # on the dim half (off the image border): the ripple no longer fails the fits' consistency tests, and a
    # fit no longer carries the part of it that the quadratic follows. At 9 px the binned level's wider
    # window averaged the (3 px) ripple out already, and the sharper full-resolution fits it now passes
    # leave a few more pixels just outside the tolerance
    dim = torch.zeros_like(eligible)
    dim[5:-5, 5:SIZE // 2 - 5] = True
    right = ((classic.double() - truth).abs() < TOL) & dim
    kept = lambda p: float((((p.double() - truth).abs() < TOL) & right).sum() / right.sum())  # noqa: E731
    assert kept(out.phase) >= 0.995
    assert _accurate(out.phase, truth, dim) >= _accurate(plain.phase, truth, dim) - 0.005
    if period > 9:
        assert _accurate(out.phase, truth, dim) > _accurate(plain.phase, truth, dim) + 0.05
        assert _accurate(out.phase, truth, dim) > 0.98


@pytest.mark.parametrize("period", [9.0, 20.0, 60.0])
def test_a_4_step_captures_ripple_is_measured_at_4_times_the_fringe_frequency(period: float) -> None:
    # reconstruct decodes ps4 by default without a checkpoint: through an uncompensated projector (gamma 2.2)
    # the 3rd and 5th pattern harmonics alias into a ~0.01 rad ripple at 4 phi; found, and nothing lost by it
    truth, frames, classic, bright = _half_dim(period, 2.2, seed=4, steps=4)
    terms = torch.stack([torch.sin(4 * truth), torch.cos(4 * truth)], -1)[bright]
    expected = torch.linalg.lstsq(terms, (classic.double() - truth)[bright][:, None]).solution[:, 0]
    eligible = torch.ones(truth.shape, dtype=torch.bool)
    noise = phase_noise_std(frames)
    out = refine_phase(classic, noise, eligible, steps=4)
    plain = refine_phase(classic, noise, eligible, PhaseRefineOptions(harmonic=False), steps=4)
    assert math.hypot(*expected.tolist()) > 0.008
    assert out.harmonic is not None and math.dist(out.harmonic, expected.tolist()) < 0.3 * math.hypot(*expected.tolist())
    assert torch.equal(out.phase[~out.refined], classic[~out.refined])
    dim = torch.zeros_like(eligible)
    dim[5:-5, 5:SIZE // 2 - 5] = True
    right = ((classic.double() - truth).abs() < TOL) & dim
    kept = float((((out.phase.double() - truth).abs() < TOL) & right).sum() / right.sum())
    assert kept >= 0.995
    assert _accurate(out.phase, truth, dim) >= _accurate(plain.phase, truth, dim) - 0.002


@pytest.mark.parametrize("period, gamma", [(9.0, 1.0), (20.0, 1.0), (60.0, 1.0), (300.0, 1.0), (300.0, 1.3)])
def test_a_harmonic_error_that_is_not_measured_is_not_taken_out(period: float, gamma: float) -> None:
    # without a ripple nothing is found; at 300 px (a 100 px ripple, which even the widest window
    # follows) the regression has too little to go on and, rather than a wrong correction, nothing is taken out
    _, frames, classic, _ = _half_dim(period, gamma, seed=6)
    eligible = torch.ones(classic.shape, dtype=torch.bool)
    out = refine_phase(classic, phase_noise_std(frames), eligible, steps=3)
    plain = refine_phase(classic, phase_noise_std(frames), eligible, PhaseRefineOptions(harmonic=False), steps=3)
    assert out.harmonic is None
    assert torch.equal(out.phase, plain.phase)


def test_phase_noise_std_follows_the_camera_model() -> None:
    values = np.array([0.2, 0.1, 0.3])
    shifts = 2 * np.pi * np.arange(3) / 3
    amplitude = 255 * 2 / 3 * abs(np.sum(values * np.exp(-1j * shifts)))  # B, grey levels
    expected = math.sqrt(1.0 ** 2 + 0.03 * 255 * values.mean()) * math.sqrt(2 / 3) / amplitude
    frames = torch.tensor(values, dtype=torch.float32).view(3, 1, 1)
    assert float(phase_noise_std(frames)) == pytest.approx(expected, rel=1e-4)
    assert float(phase_noise_std(frames, CameraNoise(read_noise=2.0, shot_noise=0.0))) == pytest.approx(
        2.0 * math.sqrt(2 / 3) / amplitude, rel=1e-4)
    with pytest.raises(ValueError, match=r"\(N, H, W\) with N >= 3"):
        phase_noise_std(torch.zeros(2, 4, 4))


def test_no_window_full_enough_leaves_the_phase_as_captured() -> None:
    # a checkerboard of eligible pixels fills half of every window (min_fill 0.6): no fit is consistent,
    # so the cross-scale test has nothing to check
    truth = _surface(20.0, 0.0)
    frames, classic = _capture(truth, torch.full(truth.shape, 7.0, dtype=torch.float64), seed=4)
    y, x = _grid()
    eligible = (y + x) % 2 == 0
    for options in (PhaseRefineOptions(), PhaseRefineOptions(check_radius=3)):
        out = refine_phase(classic, phase_noise_std(frames), eligible, options)
        assert not out.refined.any() and torch.equal(out.phase, classic)


def test_bad_input_is_refused() -> None:
    phase = torch.zeros(8, 8)
    with pytest.raises(ValueError, match="eligible must be a bool mask"):
        refine_phase(phase, phase, torch.ones(8, 8))
    with pytest.raises(ValueError, match="must have one shape"):
        refine_phase(phase, torch.zeros(8, 9), torch.ones(8, 8, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"phase must be \(H, W\)"):
        refine_phase(phase[None], phase[None], torch.ones(1, 8, 8, dtype=torch.bool))
    for steps in (2, True, 3.0):
        with pytest.raises(ValueError, match=r"steps must be null or an int >= 3"):
            refine_phase(phase, phase, torch.ones(8, 8, dtype=torch.bool), steps=steps)


@pytest.mark.parametrize("config, message", [
    ({"radius": 0}, r"refine\.radius: expected an int in \[1, 16\]"),
    ({"levels": 0}, r"refine\.levels: expected an int in \[1, 6\]"),
    ({"radius": True}, r"refine\.radius: expected an int in \[1, 16\]"),  # True would pass as 1
    ({"chunk": False}, r"refine\.chunk: expected an int >= 1"),
    ({"max_step": True}, r"refine\.max_step: expected a finite number > 0"),
    ({"min_fill": True}, r"refine\.min_fill: expected a share"),
    ({"agree_gap": True}, r"refine\.agree_gap: expected null or a finite number > 0"),
    ({"camera": {"full_scale": True}}, r"refine\.camera\.full_scale"),
    ({"min_inliers": 1.5}, r"refine\.min_inliers: expected a share"),
    ({"max_std": -1}, r"refine\.max_std: expected a finite number > 0"),
    ({"max_correlation": 1.5}, r"refine\.max_correlation: expected null or a number in \(-1, 1\]"),
    ({"max_correlation": True}, r"refine\.max_correlation: expected null or a number in \(-1, 1\]"),
    ({"check_radius": 4}, r"refine\.check_radius: expected null or an int in \[1, radius - 1 = 3\]"),
    ({"check_radius": True}, r"refine\.check_radius: expected null or an int"),
    ({"check_sigmas": 0}, r"refine\.check_sigmas: expected a finite number > 0"),
    ({"agree_gap": 0}, r"refine\.agree_gap: expected null or a finite number > 0"),
    ({"agree_max_std": float("inf")}, r"refine\.agree_max_std: expected a finite number > 0"),
    ({"agree_precise": 1}, r"refine\.agree_precise: expected true or false"),
    ({"harmonic": "yes"}, r"refine\.harmonic: expected true or false"),
    ({"weight_floor": -0.1}, r"refine\.weight_floor: expected a number in \[0, 10\] \(rad\)"),
    ({"weight_floor": True}, r"refine\.weight_floor: expected a number in \[0, 10\]"),
    ({"weight_floor": float("nan")}, r"refine\.weight_floor: expected a number in \[0, 10\]"),
    ({"bogus": 1}, r"refine\.bogus: unknown refine option"),
    ({"camera": {"read_noise": -1}}, r"refine\.camera\.read_noise"),
    ({"camera": {"gain": 2}}, r"refine\.camera\.gain: unknown key"),
    ({"_target_": "x.DecodeOptions"}, r"refine\._target_"),
])
def test_options_name_the_bad_key(config: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PhaseRefineOptions.from_config(config)


def test_options_from_the_config_group() -> None:
    from omegaconf import OmegaConf

    from src.models.reconstruction import CONFIG_DIR

    default = OmegaConf.to_container(OmegaConf.load(CONFIG_DIR / "refine" / "local_fit.yaml"))
    assert PhaseRefineOptions.from_config(default) == PhaseRefineOptions()
    assert PhaseRefineOptions.from_config(OmegaConf.to_container(OmegaConf.load(CONFIG_DIR / "refine" / "none.yaml"))) is None
    assert PhaseRefineOptions.from_config(None) is None
    assert np.isclose(PhaseRefineOptions.from_config({"max_std": 0.05}).max_std, 0.05)
    assert PhaseRefineOptions.from_config({"agree_gap": None}).agree_gap is None


def _widened_twin_scenes(seed: int, scenes: int, size: int):
    """``(frames (3, H, W), classic phase, truth, eligible)`` of widened-twin scenes (conf/simulate/wide.yaml at
    the widened suites' periods): classic 3-step unwrapped with the true fringe order, so that only the
    refinement is measured; eligible: unclipped with modulation >= 1.5 grey levels, on the object."""
    from src.models.do_no_harm import reliable_pixels
    from src.simulate.config import SimConfig
    from src.simulate.render import TwinRenderer
    from tests.test_simulate_wide import wide_config

    settings = wide_config()
    settings["sequence"]["period_scale"] = [0.7, 1.5]
    out = TwinRenderer(SimConfig.from_dict(settings), (size, size)).render(seed, list(range(scenes)), keys=["shiny/ps3"])
    for b in range(scenes):
        frames, truth = out["shiny/ps3"][b].float(), out["truth/phase"][b].double()
        wrapped = wrapped_phase(frames[None])[0].double()
        phase = (wrapped + 2 * math.pi * torch.round((truth - wrapped) / (2 * math.pi))).float()
        eligible = out["truth/mask"][b].bool() & reliable_pixels(frames, 1.5)
        yield frames, phase, truth, eligible


def test_the_conservative_preset_keeps_classics_right_pixels_on_the_widened_twin() -> None:
    # refine=conservative is the preset for glare-heavy rigs: on scenes of the widened twin (glare, blooming,
    # interreflection, other lobes and noise; a seed no test suite uses) it keeps >= 99.5 % of the pixels
    # classic 3-step decodes within 0.1 rad, and still gains accuracy
    from omegaconf import OmegaConf

    from src.models.reconstruction import CONFIG_DIR
    from src.utils.config import load_group_config

    options = PhaseRefineOptions.from_config(OmegaConf.to_container(load_group_config(CONFIG_DIR, "refine", "conservative")))
    right = kept = refined_right = total = 0
    for frames, phase, truth, eligible in _widened_twin_scenes(seed=41, scenes=4, size=256):
        refined = refine_phase(phase, phase_noise_std(frames, options.camera), eligible, options, steps=3).phase
        ok_before = ((phase.double() - truth).abs() < TOL) & eligible
        ok_after = ((refined.double() - truth).abs() < TOL) & eligible
        right, kept = right + int(ok_before.sum()), kept + int((ok_before & ok_after).sum())
        refined_right, total = refined_right + int(ok_after.sum()), total + int(eligible.sum())
    assert right > 10_000
    assert kept / right >= 0.995, f"conservative kept {kept / right:.4f} of classic's right pixels"
    assert refined_right / total >= right / total + 0.02, (right / total, refined_right / total)
