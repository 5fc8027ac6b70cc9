"""Gray-code reliability and spatial fringe-order repair."""

import math

import pytest
import torch

from src.structured_light import DecodeOptions, complementary_intensity, decode_sequence, gray_code_intensity, phase_shift_intensity
from src.structured_light.order_repair import gray_contrast, repair_order

TWO_PI = 2 * math.pi
PERIOD, BITS = 8.0, 5
REPAIR = DecodeOptions(min_gray_contrast=2.0, order_repair=True)


def tilted_plane(h: int = 40, w: int = 48) -> torch.Tensor:
    """(1, h, w) float64 projector coordinates of a tilted, slightly curved surface (2.5 projector px per camera px: up to 2.9 rad between neighbours)."""
    rows = torch.arange(h, dtype=torch.float64)[:, None]
    cols = torch.arange(w, dtype=torch.float64)[None, :]
    return (2.5 * cols + 0.7 * rows + 0.01 * (cols - 20) ** 2 + 5.0)[None]


def capture(x: torch.Tensor, highlight: torch.Tensor, a: float = 0.2, b: float = 0.6) -> dict:
    """Phase-shift frames left intact (as if restored); Gray images, inverses and the
    complementary image clipped to full scale inside ``highlight`` (H, W)."""
    clip = lambda t: torch.where(highlight, torch.ones_like(t), t)  # noqa: E731
    return dict(
        ps_frames=a + b * phase_shift_intensity(x, 4, PERIOD),
        gray=clip(a + b * gray_code_intensity(x, BITS, PERIOD)),
        inverse=clip(a + b * gray_code_intensity(x, BITS, PERIOD, inverse=True)),
        complementary=clip(a + b * complementary_intensity(x, BITS, PERIOD)),
    )


def disk(h: int = 40, w: int = 48, cy: float = 20, cx: float = 24, r: float = 9) -> torch.Tensor:
    rows = torch.arange(h, dtype=torch.float64)[:, None]
    cols = torch.arange(w, dtype=torch.float64)[None, :]
    return (rows - cy) ** 2 + (cols - cx) ** 2 <= r * r


def test_clipped_gray_code_puts_whole_period_errors_that_the_repair_removes():
    x, spot = tilted_plane(), disk()
    truth = TWO_PI * x / PERIOD
    cap = capture(x, spot)
    plain = decode_sequence(**cap, period=PERIOD)
    wrong = (plain.phase - truth).abs() > 1.0
    assert wrong[0][spot].any(), "the clipped Gray code should mis-order part of the highlight"
    assert not wrong[0][~spot].any()

    dropped = decode_sequence(**cap, period=PERIOD, options=DecodeOptions(min_gray_contrast=2.0))
    assert not dropped.valid[0][spot].any() and dropped.valid[0][~spot].all()

    repaired = decode_sequence(**cap, period=PERIOD, options=REPAIR)
    assert repaired.valid.all()
    assert (repaired.phase - truth).abs().max() < 1e-9
    # The reported order is the one the repaired phase used.
    assert torch.equal(repaired.order, torch.round((repaired.phase - repaired.wrapped) / TWO_PI).long())


def test_repair_leaves_unreached_pixels_without_a_point():
    x = tilted_plane()
    truth = TWO_PI * x / PERIOD
    wrapped = torch.remainder(truth, TWO_PI)
    reliable = torch.zeros_like(truth, dtype=torch.bool)
    assert torch.isnan(repair_order(truth, wrapped, reliable)).all()
    # An island of invalid pixels (NaN) walls off its inside: the inside is never reached.
    phase = truth.clone()
    ring = disk(r=6) & ~disk(r=4)
    phase[0][ring] = float("nan")
    reliable = ~disk(r=6)[None]
    out = repair_order(phase, wrapped, reliable)
    assert torch.isnan(out[0][disk(r=6)]).all()
    assert torch.allclose(out[0][~disk(r=6)], truth[0][~disk(r=6)])


def test_repair_keeps_reliable_pixels_and_passes_gradients_through_wrapped():
    x = tilted_plane(16, 20)
    truth = TWO_PI * x / PERIOD
    wrapped = torch.remainder(truth, TWO_PI).requires_grad_(True)
    phase = truth.clone().requires_grad_(True)
    reliable = torch.ones_like(truth, dtype=torch.bool)
    reliable[0, 5:9, 6:12] = False
    out = repair_order(phase, wrapped, reliable, max_iterations=4)
    assert torch.allclose(out, truth)
    out.sum().backward()
    assert wrapped.grad[0, 5:9, 6:12].eq(1).all() and wrapped.grad[reliable].eq(0).all()
    assert phase.grad[reliable].eq(1).all()


def test_uint8_capture_repairs_like_its_float_copy():
    x, spot = tilted_plane(), disk()
    cap = capture(x, spot)
    as_uint8 = {k: (v * 255).round().to(torch.uint8) for k, v in cap.items()}
    as_float = {k: v.float() / 255 for k, v in as_uint8.items()}
    a = decode_sequence(**as_uint8, period=PERIOD, options=REPAIR)
    b = decode_sequence(**as_float, period=PERIOD, options=REPAIR)
    assert torch.equal(a.valid, b.valid) and torch.equal(a.order, b.order)


def test_gray_contrast_is_the_weakest_bit():
    gray = torch.tensor([[0.9, 0.2], [0.5, 0.52]]).reshape(1, 2, 1, 2)
    inverse = torch.tensor([[0.1, 0.8], [0.5, 0.1]]).reshape(1, 2, 1, 2)
    assert torch.allclose(gray_contrast(gray, inverse), torch.tensor([[[0.0, 0.42]]]))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: repair_order(torch.zeros(1, 4, 4), torch.zeros(1, 4, 5), torch.ones(1, 4, 4, dtype=torch.bool)), "one shape"),
        (lambda: gray_contrast(torch.zeros(1, 3, 4, 4), torch.zeros(4, 4)), "same rank"),
        (lambda: decode_sequence(torch.rand(1, 4, 4, 4), torch.rand(1, 3, 4, 4), period=8.0, options=DecodeOptions(min_gray_contrast=-1.0)), "decode.min_gray_contrast"),
    ],
)
def test_bad_input_names_the_problem(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def _full_map_repair(phase, wrapped, reliable):
    """The repair rule written plainly: every ring recomputed over the whole map (the reference
    for repair_order's front-by-front rings)."""
    h, w = phase.shape[-2:]
    known = reliable & torch.isfinite(phase)
    todo = torch.isfinite(phase) & ~known
    work = phase.masked_fill(~known, 0.0)
    pad = lambda t: torch.nn.functional.pad(t.double(), (1, 1, 1, 1))  # noqa: E731
    while todo.any():
        total, count = torch.zeros_like(work), torch.zeros_like(work)
        kp, wp, pp = pad(known), pad(work), pad(wrapped)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy or dx:
                    view = lambda t: t[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]  # noqa: E731
                    step = torch.remainder(wrapped - view(pp) + math.pi, TWO_PI) - math.pi
                    total += torch.where(view(kp) > 0, view(wp) + step, torch.zeros_like(work))
                    count += view(kp)
        front = todo & (count > 0)
        if not front.any():
            break
        estimate = total / count.clamp_min(1.0)
        work = torch.where(front, wrapped + TWO_PI * torch.round((estimate - wrapped) / TWO_PI), work)
        known, todo = known | front, todo & ~front
    return torch.where(known, work, torch.full_like(work, float("nan")))


def test_front_repair_equals_full_map_rings():
    """Blobs of very different sizes, scattered pixels, a blob on the border and one out of reach."""
    gen = torch.Generator().manual_seed(5)
    x = tilted_plane(60, 70)
    true = TWO_PI * x / PERIOD
    wrapped = torch.remainder(true, TWO_PI)
    phase = true.clone()
    phase[0, 50:, 60:] = float("nan")  # no point at all
    reliable = torch.rand(1, 60, 70, generator=gen) > 0.05
    reliable[0, 10:40, 5:30] = False  # a big blob needing many rings
    reliable[0, 0:6, 40:70] = False  # on the border
    reliable[0, 52:58, 62:68] = False  # inside the no-point corner: unreachable ...
    phase[0, 51:59, 61:69] = true[0, 51:59, 61:69]  # ... a pocket of points ringed by no points
    reliable[0, 51:59, 61:69] = False
    got = repair_order(phase, wrapped, reliable)
    want = _full_map_repair(phase, wrapped, reliable)
    assert torch.equal(torch.isnan(got), torch.isnan(want))
    torch.testing.assert_close(got.nan_to_num(0.0), want.nan_to_num(0.0), rtol=0, atol=1e-9)
    assert torch.isnan(got[0, 52:58, 62:68]).all() and torch.isfinite(got[0, 10:40, 5:30]).all()
