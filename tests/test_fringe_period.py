"""Camera fringe period from the wrapped phase; bringing a scan to the trained period; do-no-harm merge."""
import math

import pytest
import torch

from src.models.do_no_harm import keep_reliable, reliable_pixels
from src.models.period_scale import PeriodRange, camera_period_range, resample, zoom_for
from src.structured_light.fringe_period import FringePeriod, PeriodError, PeriodOptions, fringe_period, tile_periods


def tilted_fringes(period, steps=3, h=192, w=256, angle=0.3, noise=0.01, seed=0, chirp=0.0):
    """`(steps, H, W)` 8-bit-quantised fringes of camera ``period`` px along direction ``angle``;
    ``chirp`` > 0 lets the period grow linearly along x by that factor over the width."""
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    u = xx * math.cos(angle) + yy * math.sin(angle)
    phi = 2 * math.pi * u / period if not chirp else 2 * math.pi * w / (period * chirp) * torch.log1p(chirp * xx / w)
    shifts = torch.arange(steps, dtype=torch.float64)[:, None, None] * 2 * math.pi / steps
    g = torch.Generator().manual_seed(seed)
    img = 0.45 + 0.3 * torch.cos(phi + shifts) + noise * torch.randn(steps, h, w, generator=g, dtype=torch.float64)
    return (img.clamp(0, 1) * 255).round().float() / 255


@pytest.mark.parametrize("period", [6.0, 9.0, 22.0, 41.0, 100.0])
@pytest.mark.parametrize("steps", [3, 4])
def test_period_of_synthetic_fringes(period, steps):
    frames = tilted_fringes(period, steps, angle=0.2 * steps)
    assert fringe_period(frames[None]).item() == pytest.approx(period, rel=0.01)
    tiles = tile_periods(frames[None], 64)[0]
    assert torch.isfinite(tiles).all()
    torch.testing.assert_close(tiles, torch.full_like(tiles, period), rtol=0.02, atol=0)


def test_local_period_follows_a_chirp_and_ignores_clipped_pixels():
    frames = tilted_fringes(10.0, angle=0.0, w=256, chirp=1.0)  # 10 px at the left, 20 px at the right
    tiles = tile_periods(frames[None], 64)[0]
    assert tiles[:, 0].mean() == pytest.approx(11.2, rel=0.05) and tiles[:, -1].mean() == pytest.approx(18.8, rel=0.05)
    clipped = tilted_fringes(14.0)
    clipped[:, 40:120, 60:160] = 1.0  # a highlight: no phase there, and its edges must not count
    assert fringe_period(clipped[None]).item() == pytest.approx(14.0, rel=0.01)


def test_unmeasurable_capture_is_a_clear_error():
    flat = torch.full((1, 3, 64, 64), 0.5)
    assert math.isnan(fringe_period(flat).item())
    with pytest.raises(PeriodError, match=r"scan: cannot measure the fringe period: 0 pixels have modulation >= 8"):
        FringePeriod()(flat, name="scan")
    dark = tilted_fringes(12.0) * 0.02  # modulation < 8 grey levels everywhere
    with pytest.raises(PeriodError, match="cannot measure"):
        FringePeriod(PeriodOptions(min_modulation=8.0))(dark[None])


def test_training_range_and_zoom():
    pool = [{"x": tilted_fringes(p, seed=i)} for i, p in enumerate((8.0, 9.0, 10.0, 11.0))]
    trained = camera_period_range(pool, "x", tile=64)
    assert trained.low == pytest.approx(8.0, rel=0.01) and trained.high == pytest.approx(11.0, rel=0.01)
    assert trained.low < trained.median < trained.high and trained.tile == 64
    assert PeriodRange.from_dict(trained.as_dict()) == trained
    assert zoom_for(9.5, trained) == 1.0
    # the least resampling that brings a scan into the range: to its nearer end
    assert zoom_for(40.0, trained) == pytest.approx(trained.high / 40.0)
    assert zoom_for(4.0, trained) == pytest.approx(trained.low / 4.0)
    # shrink_to: longer fringes go to that period instead (speed over detail); nothing else changes
    assert zoom_for(40.0, trained, shrink_to=trained.median) == pytest.approx(trained.median / 40.0)
    assert zoom_for(9.5, trained, shrink_to=trained.low) == 1.0
    assert zoom_for(4.0, trained, shrink_to=trained.high) == pytest.approx(trained.low / 4.0)
    for outside in (trained.low - 1.0, trained.high + 1.0):
        with pytest.raises(ValueError, match=r"shrink_to=.*inside the trained"):
            zoom_for(40.0, trained, shrink_to=outside)
    with pytest.raises(ValueError, match="low <= median <= high"):
        PeriodRange.from_dict({"low": 5.0, "high": 4.0, "median": 4.5})
    with pytest.raises(ValueError, match="no 64-px tile"):
        camera_period_range([{"x": torch.full((3, 64, 64), 0.5)}], "x", tile=64)


def test_resampling_brings_the_period_and_reliable_pixels_are_kept_exactly():
    frames = tilted_fringes(36.0, h=192, w=240)
    frames[:, 60:100, 80:140] = (frames[:, 60:100, 80:140] * 3).clamp(max=1.0)  # clipped highlight
    small = resample(frames[None], (48, 60))[0]
    assert fringe_period(small[None]).item() == pytest.approx(9.0, rel=0.03)
    back = resample(small[None], (192, 240))[0]
    assert back.shape == frames.shape and not torch.equal(back, frames)  # resampling alone changes pixels
    merged = keep_reliable(frames, back, 8.0, consistent=False)
    keep = reliable_pixels(frames, 8.0)
    assert keep.float().mean() > 0.8 and not keep[70:90, 90:130].any()
    assert torch.equal(merged[:, keep], frames[:, keep])  # bit-identical: classic decodes them as before
    assert torch.equal(merged[:, ~keep], back[:, ~keep])
    assert torch.equal(keep_reliable(frames, back, None), back)
    # the default also turns restored clipped pixels into what their clipped frames allow: only those change
    changed = (keep_reliable(frames, back, 8.0) != merged).any(0)
    assert changed.any() and not (changed & ~(frames >= 254 / 255).any(0)).any()


def test_shrinking_is_anti_aliased():
    """Fringes of 4 px shrunk 4x: a plain bilinear sample aliases them into a strong spurious pattern;
    the anti-aliased filter averages them out to their mean."""
    frames = tilted_fringes(4.0, angle=0.0, noise=0.0, h=64, w=256)
    small = resample(frames[None], (16, 64))[0][..., 2:-2]  # away from the borders' replicated edge
    naive = torch.nn.functional.interpolate(frames[None], size=(16, 64), mode="bilinear")[0][..., 2:-2]
    assert (small - 0.45).abs().max() < 0.005 < 0.1 < (naive - 0.45).abs().max()


@pytest.mark.parametrize("steps", [3, 4, 12])
def test_clipped_pixels_the_fit_serves_keep_their_frames_only_for_a_fitting_decode(steps):
    """A decode with ``saturated='fit'`` decodes a clipped pixel from its >= 3 unclipped frames: the restorer
    keeps those pixels' captured frames then (classic's fitted phase stays), and never for 3-step."""
    frames = tilted_fringes(20.0, steps=steps, h=64, w=80)
    frames[:, 20:40, 20:50] = (frames[:, 20:40, 20:50] * 1.6).clamp(max=1.0)  # a mild highlight: some frames clip
    clipped = (frames >= 254.0 / 255.0).any(0)
    unclipped_frames = (frames < 254.0 / 255.0).sum(0)
    fittable = clipped & (unclipped_frames >= 3)
    assert clipped.sum() > 50
    plain = reliable_pixels(frames, 1.5)
    fitting = reliable_pixels(frames, 1.5, fit_clipped=True)
    assert not plain[clipped].any()
    assert torch.equal(fitting & ~clipped, plain)  # unclipped pixels: the same rule
    if steps == 3:
        assert not fitting[clipped].any()
    else:
        assert fittable.sum() > 20 and fitting[fittable].float().mean() > 0.9
        assert not fitting[clipped & ~fittable].any()
        restored = torch.zeros_like(frames)
        merged = keep_reliable(frames, restored, 1.5, fit_clipped=True)
        assert torch.equal(merged[:, fitting], frames[:, fitting]) and torch.equal(merged[:, ~fitting], restored[:, ~fitting])


def test_shrinking_frames_keeps_clipping_hard():
    from src.models.period_scale import shrink_frames

    frames = torch.rand(1, 3, 40, 40, generator=torch.Generator().manual_seed(0)) * 0.8
    frames[:, 0, :20, :23] = 1.0  # a clipped block in frame 0: 5 x 5.75 samples of 4 x 4 px
    plain, hard = resample(frames, (10, 10)), shrink_frames(frames, (10, 10), 254 / 255)
    assert (hard[:, 0, :5, :5] == 1.0).all()  # wholly clipped footprints, whatever the filter's reach
    assert hard[0, 0, 2, 5] == 1.0 and hard[0, 0, 2, 6] != 1.0  # 3/4 of its footprint clipped: more than clipped_share
    assert (plain[:, 0, :5, :5] != 1.0).any()  # the anti-aliased filter alone blends the rim in
    assert torch.equal(hard[:, 1:], plain[:, 1:]) and torch.equal(hard[:, 0, 6:], plain[:, 0, 6:])
    assert torch.equal(shrink_frames(frames, (10, 10), 254 / 255, None), plain)
    with pytest.raises(ValueError, match="larger than the frames'"):
        shrink_frames(frames, (80, 80), 254 / 255)
