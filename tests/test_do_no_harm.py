"""What a restoration may change of the pixels classic decoding serves (src.models.do_no_harm)."""
import math

import pytest
import torch

from src.models.do_no_harm import NoiseBound, bounded_phase_frames, keep_reliable, phase_noise
from src.structured_light.decode import wrapped_phase


def _fringes(phase: torch.Tensor, background: float = 0.4, amplitude: float = 0.2, steps: int = 3) -> torch.Tensor:
    delta = torch.arange(steps, dtype=torch.float32).view(steps, 1, 1) * (2 * math.pi / steps)
    return background + amplitude * torch.cos(phase + delta)


def _shift(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """wrap(phase(a) - phase(b)), (H, W)."""
    return torch.remainder(wrapped_phase(a[None])[0] - wrapped_phase(b[None])[0] + math.pi, 2 * math.pi) - math.pi


def test_phase_noise_follows_the_n_step_formula():
    frames = _fringes(torch.zeros(2, 2), background=0.4, amplitude=0.2)
    bound = NoiseBound(read_noise=2.0, shot_noise=0.0)
    expected = 2.0 * math.sqrt(2 / 3) / (0.2 * 255)
    assert torch.allclose(phase_noise(frames, bound), torch.full((2, 2), expected), rtol=1e-4)
    with_shot = phase_noise(frames, NoiseBound(read_noise=2.0, shot_noise=0.05))
    assert (with_shot > expected).all()  # shot noise grows with the signal (0.4 * 255 grey levels)


def test_bounded_frames_move_the_phase_at_most_k_sigma():
    torch.manual_seed(0)
    phase = torch.rand(6, 6) * 6
    captured = _fringes(phase)
    bound = NoiseBound(read_noise=1.0, shot_noise=0.0, k=2.0)
    limit = 2.0 * math.sqrt(2 / 3) / (0.2 * 255)
    far = bounded_phase_frames(captured, _fringes(phase + 1.0), bound)
    assert torch.allclose(_shift(far, captured), torch.full((6, 6), limit), atol=1e-4)
    near = bounded_phase_frames(captured, _fringes(phase - 0.5 * limit), bound)
    assert torch.allclose(_shift(near, captured), torch.full((6, 6), -0.5 * limit), atol=1e-4)
    # background and modulation stay the captured ones
    assert torch.allclose(far.mean(0), captured.mean(0), atol=1e-5)
    assert torch.allclose((far - far.mean(0)).pow(2).mean(0), (captured - captured.mean(0)).pow(2).mean(0), atol=1e-6)
    assert torch.allclose(bounded_phase_frames(captured, captured, bound), captured, atol=1e-6)


def test_keep_reliable_with_a_bound_spares_clipped_and_dark_pixels():
    phase = torch.full((1, 3), 1.0)
    captured = _fringes(phase)
    captured[:, 0, 1] = torch.tensor([1.0, 0.5, 0.3])   # clipped: the net's output stays
    captured[:, 0, 2] = 0.3                              # no modulation: the net's output stays
    restored = _fringes(phase + 0.7, background=0.5, amplitude=0.4)
    out = keep_reliable(captured, restored, 1.5, bound=NoiseBound(k=1.0), consistent=False)
    assert torch.equal(out[:, 0, 1:], restored[:, 0, 1:])
    moved = _shift(out[:, :, :1], captured[:, :, :1]).item()
    assert 0 < moved < 0.05  # towards the net's phase, within a sigma at B = 51 grey levels
    assert torch.equal(keep_reliable(captured, restored, 1.5)[:, 0, 0], captured[:, 0, 0])  # no bound: bit-identical
    # consistent (the default): the clipped pixel's restored phase is turned into what its clipped frame allows
    assert not torch.equal(keep_reliable(captured, restored, 1.5)[:, 0, 1], restored[:, 0, 1])
    assert torch.equal(keep_reliable(captured, restored, None), restored)


def test_keep_reliable_with_a_bound_keeps_fitted_clipped_pixels_as_captured():
    phase = torch.zeros(1, 1)
    captured = _fringes(phase, background=0.7, amplitude=0.4, steps=4).clamp(max=1.0)  # one frame clipped, 3 left
    restored = _fringes(phase + 0.5, steps=4)
    out = keep_reliable(captured, restored, 1.5, fit_clipped=True, bound=NoiseBound())
    assert torch.equal(out, captured)


def test_bounded_frames_stay_unclipped():
    captured = _fringes(torch.full((1, 1), math.pi / 3), background=0.8, amplitude=0.3)  # peak sample 0.95
    assert captured.max() < 254.0 / 255.0
    out = bounded_phase_frames(captured, _fringes(torch.zeros(1, 1)), NoiseBound(read_noise=200.0, k=3.0))
    assert out.max() < 254.0 / 255.0 < 0.8 + 0.3  # rotated onto a sample, the peak would clip


@pytest.mark.parametrize("field, value", [("k", -1.0), ("read_noise", float("nan")), ("shot_noise", "x"),
                                          ("full_scale", 0.0), ("k", True), ("full_scale", True)])
def test_noise_bound_refuses_bad_values(field, value):
    with pytest.raises(ValueError, match=f"NoiseBound.{field}"):
        NoiseBound(**{field: value})


def test_consistent_phase_turns_a_restored_phase_into_what_the_clipped_frames_allow():
    """3-step, frame 0 clipped: the true phase lies between the captured (clipped) phase and frame 0's
    peak phase 0; a restored phase on the far side is turned to the nearer edge, one inside is kept."""
    from src.models.do_no_harm import consistent_phase_frames

    truth = torch.full((1, 1), 0.4)
    captured = _fringes(truth, background=0.7, amplitude=0.5).clamp(max=1.0)  # frame 0 (1.16) clips
    assert captured[0, 0, 0] == 1.0 and captured[1:].max() < 254 / 255
    captured_phase = wrapped_phase(captured[None])[0]
    assert captured_phase.item() > truth.item()  # clipping pulls the phase away from frame 0's peak (0)
    for restored_phase, expected in ((0.2, 0.2), (-0.5, 0.0), (2.0, captured_phase.item())):
        restored = _fringes(torch.full((1, 1), restored_phase), background=0.5, amplitude=0.4)
        out = consistent_phase_frames(captured, restored)
        got = torch.remainder(wrapped_phase(out[None])[0] + math.pi, 2 * math.pi) - math.pi
        assert got.item() == pytest.approx(expected, abs=1e-4), restored_phase
        assert torch.allclose((out - out.mean(0)).pow(2).mean(), (restored - restored.mean(0)).pow(2).mean())
    unclipped = _fringes(truth)
    far = _fringes(torch.full((1, 1), 2.0))
    assert torch.equal(consistent_phase_frames(unclipped, far), far)  # nothing clipped: no bound


def test_keep_classic_ceiling_counts_classic_right_and_every_restorable_pixel():
    import numpy as np

    from src.models.harm import keep_classic_ceiling

    truth = np.zeros((2, 4))
    truth[1, 3] = np.nan  # not covered by the reference: counts nowhere
    mask = np.ones((2, 4), bool)
    mask[0, 0] = False  # off the object
    classic = np.array([[0.0, 0.0, 0.5, np.nan], [0.05, 0.2, np.nan, 0.0]])
    restorable = np.zeros((2, 4), bool)
    restorable[1, 1] = True  # classic is wrong there, a restorer may fix it
    # reference pixels: 6; classic right: (0,1), (1,0); restorable: (1,1)
    assert keep_classic_ceiling(classic, truth, mask, restorable) == pytest.approx(3 / 6)
    assert keep_classic_ceiling(classic, truth, mask, np.zeros((2, 4), bool)) == pytest.approx(2 / 6)


def test_kept_modulation_is_where_the_phase_stays_the_captures_own():
    from src.models.do_no_harm import kept_modulation

    assert kept_modulation(1.5, restored=False) == 1.5  # classic decoding: every decoded pixel
    assert kept_modulation(1.5, restored=True, keep_reliable=8.0) == 8.0
    assert kept_modulation(3.0, restored=True, keep_reliable=1.5) == 3.0
    assert kept_modulation(1.5, restored=True, keep_reliable=None) is None  # the net's output everywhere
    assert kept_modulation(1.5, restored=True, keep_reliable=1.5, bounded=True) is None  # harm_bound moves them
