"""FringeRestorer: checkpoint loading and validation, confidence, tiled camera-size restoration."""
import math

import pytest
import torch

from src.models.common import build_net, checkpoint_hparams, net_config
from src.models.restorer import CheckpointError, FringeRestorer, fringe_confidence
from src.models.tiling import tile_starts

CAMERA = (1240, 1624)  # (H, W)
TINY_NET = dict(_target_="src.models.components.mafusionnet.MAFusionNet", stem_width=4, phase_width=4,
                widths=[8, 8, 16, 16, 16], depths=[1, 1, 1, 1], heads=[1, 1, 1, 1], mlp_ratio=1.0)


TRAINED_PERIODS = {"low": 12.0, "high": 24.0, "median": 18.0, "tile": 64}  # camera px, around fringes()' 18


def make_checkpoint(path, *, sequence="ps4", frames=1, kind="restoration", randomize=False, period=40.0,
                    seed=0, camera_period=TRAINED_PERIODS, **net_kwargs):
    """Write a checkpoint in the contract's format (docs/CONTRACTS.md, what
    ``Trainer.save_checkpoint`` of a RestorationModule writes): ``state_dict``
    with ``net.`` keys and plain ``hyper_parameters``. ``randomize`` replaces the
    zero-initialised output head / offsets so the net is not the identity."""
    torch.manual_seed(seed)
    steps = int(sequence[2:])
    per_call = steps if frames == "N" else frames
    cfg = net_config({**TINY_NET, **net_kwargs}, per_call, "train_only")
    net = build_net(cfg, "train_only")
    if randomize:
        for name, p in net.named_parameters():
            if "output.head" in name or "output.kernel_head" in name or "offset_mask" in name:
                torch.nn.init.normal_(p, std=0.05)
    hp = checkpoint_hparams(kind, cfg, sequence, steps, per_call, 8, "train_only", 64, period=period)
    if camera_period is not None:
        hp["camera_period"] = dict(camera_period)
    state = {f"net.{k}": v for k, v in net.state_dict().items()}
    state["loss.dummy"] = torch.zeros(1)  # other module state next to the net, as in Lightning
    torch.save({"state_dict": state, "hyper_parameters": hp, "pytorch-lightning_version": "2.6.6"}, path)
    return path


def fringes(steps, h, w, period=18.0, saturate=0.0):
    """`(steps, H, W)` tilted fringes in [0, 1]; ``saturate`` > 0 scales a central
    disc so it clips at 1 (a specular highlight)."""
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32),
                            indexing="ij")
    phi = 2 * math.pi * (xx + 0.2 * yy) / period
    shifts = torch.arange(steps, dtype=torch.float32)[:, None, None] * 2 * math.pi / steps
    img = 0.45 + 0.35 * torch.cos(phi + shifts)
    if saturate:
        disc = ((yy - h / 2) ** 2 + (xx - w / 2) ** 2) < (min(h, w) / 5) ** 2
        img = torch.where(disc, img * saturate, img)
    return img.clamp(0, 1)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.ckpt")


def test_loads_contract_checkpoint(ckpt):
    r = FringeRestorer.from_checkpoint(ckpt, device="cpu", tile=64, overlap=16)
    assert (r.sequence, r.steps, r.bit_depth, r.frames, r.size_multiple) == ("ps4", 4, 8, 1, 32)
    assert not r.net.training and not r.amp  # eval mode; autocast only on GPU
    r.check_scan("ps4", 4, 8)
    r.check_scan("my_4step", 4, 8)  # names in scan.yaml are free; steps and bit depth decide
    assert (r.camera_period.low, r.camera_period.median, r.camera_period.high) == (12.0, 18.0, 24.0)


def test_untouched_pixels_have_zero_confidence(ckpt):
    """The untrained residual net passes valid pixels through and fills saturated
    ones: confidence 0 on the measurement, 1 on the filled highlight."""
    r = FringeRestorer.from_checkpoint(ckpt, device="cpu", tile=64, overlap=16)
    frames = fringes(4, 150, 210, saturate=12.0)  # the whole disc clips in every frame
    restored, confidence = r.restore(frames)
    assert restored.shape == frames.shape and confidence.shape == frames.shape[1:]
    saturated = (frames >= 254 / 255).any(0)
    clean = ~saturated
    torch.testing.assert_close(restored[:, clean], frames[:, clean], atol=1e-6, rtol=0)
    assert confidence[clean].max() < 1e-5
    fully = (frames >= 254 / 255).all(0)
    assert fully.any() and confidence[fully].min() > 0.99


def test_confidence_definition():
    captured = fringes(4, 8, 8)
    assert fringe_confidence(captured, captured).max() == 0
    noisy = captured + 0.01 * torch.randn(captured.shape, generator=torch.Generator().manual_seed(0))
    assert fringe_confidence(captured, noisy).mean() < 0.1  # a 1 % change of a 35 % fringe
    flat = torch.ones_like(captured)  # saturated capture replaced by a fringe
    assert fringe_confidence(flat, captured).min() == 1


def test_checkpoint_errors(tmp_path, ckpt):
    with pytest.raises(CheckpointError, match="not found"):
        FringeRestorer.from_checkpoint(tmp_path / "missing.ckpt")
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.ckpt: cannot load"):
        FringeRestorer.from_checkpoint(tmp_path / "junk.ckpt")
    seg = make_checkpoint(tmp_path / "seg.ckpt", kind="segmenter")
    with pytest.raises(CheckpointError, match=r"seg.ckpt: hyper_parameters.model_kind is 'segmenter'"):
        FringeRestorer.from_checkpoint(seg)
    bad = torch.load(ckpt, weights_only=True)
    bad["hyper_parameters"]["net"]["widths"] = [8, 8, 16, 16, 32]
    torch.save(bad, tmp_path / "mismatch.ckpt")
    with pytest.raises(CheckpointError, match="do not fit hyper_parameters.net"):
        FringeRestorer.from_checkpoint(tmp_path / "mismatch.ckpt")
    with pytest.raises(CheckpointError, match="multiple of the net's downsampling multiple 32"):
        FringeRestorer.from_checkpoint(ckpt, tile=100)
    gan = make_checkpoint(tmp_path / "gan.ckpt", kind="gan")  # generator under net.*: usable
    assert FringeRestorer.from_checkpoint(gan, device="cpu").sequence == "ps4"


def test_scan_mismatch_errors(ckpt):
    r = FringeRestorer.from_checkpoint(ckpt, device="cpu")
    with pytest.raises(CheckpointError, match=r"model restores 'ps4' \(4-step.*'ps12' has 12 steps"):
        r.check_scan("ps12", 12, 8)
    with pytest.raises(CheckpointError, match="scan images are 16-bit"):
        r.check_scan("ps4", 4, 16)
    with pytest.raises(ValueError, match=r"\(4, H, W\)"):
        r.restore(torch.rand(3, 32, 32))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        r.restore(torch.rand(4, 32, 32) * 255)


def test_camera_size_restoration_has_no_seams(tmp_path):
    """A random MA-FusionNet (attention included: not translation-invariant
    across tiles) on a 1624x1240 capture with 256 px tiles. Whole-image
    restoration of a window across a tile border is seam-free by construction;
    the tiled result may differ from it (other context) but the difference must
    not step at the tile borders. The same check flags a non-blended mosaic."""
    path = make_checkpoint(tmp_path / "rand.ckpt", sequence="ps3", frames="N", randomize=True, seed=1)
    # keep_reliable off: the tiles' blend is under test, not the captured pixels put back
    r = FringeRestorer.from_checkpoint(path, device="cpu", tile=256, overlap=32, keep_reliable=None)
    frames = fringes(3, *CAMERA, saturate=1.6)
    restored, confidence = r.restore(frames)
    assert restored.shape == frames.shape and torch.isfinite(restored).all()
    starts = tile_starts(CAMERA[1], 256, 32)
    # window [y0, y0+256) x [x0, x0+256) around the borders of tiles 2/3 (columns) and 1/2 (rows)
    bx = starts[2] + 256 - 1           # last column of tile 2 = inside tile 3's blend band
    x0, y0 = starts[3] - 96, 224 - 96
    with torch.no_grad():
        whole = r._forward(frames[None, :, y0:y0 + 256, x0:x0 + 256])[0]
        naive = torch.cat([r._forward(frames[None, :, y0:y0 + 256, x0:starts[3]])[0],
                           r._forward(frames[None, :, y0:y0 + 256, starts[3]:x0 + 256])[0]], -1)
    window = restored[:, y0:y0 + 256, x0:x0 + 256]

    def border_step(out):
        """Largest column-to-column step of (out - whole) at the tile borders, full-scale units."""
        e = (out - whole)[:, 32:-32, :]  # rows away from the window's own edges
        step = e.diff(dim=-1).abs().mean(dim=(0, 1))  # (255,)
        cols = [c - x0 for c in (starts[3] - 1, starts[3], bx, bx + 1)]
        return float(step[cols].max())

    # blended: no step beyond 1/4 of an 8-bit grey level; the naive mosaic steps by much more
    assert border_step(window) < 1e-3, border_step(window)
    assert border_step(naive) > 10 * max(border_step(window), 1e-4), (border_step(naive), border_step(window))
    # away from the window's own edges, tiled stays close to whole-image restoration
    assert (window - whole)[:, 32:-32, 32:-32].abs().max() < 0.02


def _gated_pair(tmp_path, seed, **ensemble):
    """3-step fringes with a clipped disc, and a gated kernel-head net loaded twice: one pass with its
    gate off (to build the expected mean from), and with the ``ensemble`` options."""
    path = make_checkpoint(tmp_path / "f.ckpt", sequence="ps3", frames="N", randomize=True, seed=seed,
                           output="fringe", kernel_size=5, confidence_floor=0.3)
    # keep_reliable off: the ensemble's mean of the net's outputs is under test
    plain = FringeRestorer.from_checkpoint(path, device="cpu", tile=64, keep_reliable=None)
    plain.confidence_floor = 0.0
    return fringes(3, 64, 64, saturate=1.8), plain, FringeRestorer.from_checkpoint(path, device="cpu", tile=64,
                                                                                   keep_reliable=None, **ensemble)


def test_self_ensemble_is_the_mirror_mean_and_gates_the_mean(tmp_path):
    """``self_ensemble``: the mean of the four mirrored passes, mirror-equivariant as a whole, and a
    fringe head's confidence gate applied to that mean rather than to each pass."""
    from src.models.components.fringe_space import gate_by_amplitude

    frames, plain, ensemble = _gated_pair(tmp_path, seed=7, self_ensemble=True)
    restored, _ = ensemble.restore(frames)
    passes = [torch.flip(plain.restore(torch.flip(frames, d) if d else frames)[0], d) if d else plain.restore(frames)[0]
              for d in ([], [-1], [-2], [-2, -1])]
    mean = torch.stack(passes).mean(0)
    assert torch.allclose(restored, gate_by_amplitude(mean[None], 0.3)[0].clamp(0, 1), atol=1e-5)
    assert not torch.allclose(restored, passes[0], atol=1e-3)          # the mirrors do differ
    mirrored, _ = ensemble.restore(torch.flip(frames, [-1]))
    assert torch.allclose(torch.flip(mirrored, [-1]), restored, atol=1e-5)
    assert ensemble.confidence_floor == 0.3                              # the gate is back after the passes


def test_stack_orderings_are_phase_shift_sequences_again():
    """Every ordering of ``stack_orderings`` turns an N-step stack of phase phi into an N-step stack of
    phase +-phi + 2 pi k / N, as its docstring says."""
    from src.models.components.fringe_space import stack_orderings
    from src.structured_light.decode import wrapped_phase

    frames = fringes(4, 16, 24)
    phi = wrapped_phase(frames[None])[0]
    orderings = stack_orderings(4)
    assert len(orderings) == 8 and orderings[0] == [0, 1, 2, 3] and len({tuple(o) for o in orderings}) == 8
    for k, order in enumerate(orderings):
        shift, sign = 2 * math.pi * (k % 4) / 4, (1 if k < 4 else -1)
        expected = sign * (phi + shift)
        diff = torch.angle(torch.polar(torch.ones_like(phi), wrapped_phase(frames[order][None])[0] - expected))
        assert diff.abs().max() < 1e-4, (order, float(diff.abs().max()))


def test_order_ensemble_is_the_mean_over_orderings_and_order_equivariant(tmp_path):
    """``order_ensemble``: the mean of the passes over the 2N frame orderings, each put back in the
    captured order, so reordering the capture reorders the result; a frame-by-frame net is left alone."""
    from src.models.components.fringe_space import gate_by_amplitude
    from src.models.components.fringe_space import stack_orderings

    frames, plain, ensemble = _gated_pair(tmp_path, seed=3, order_ensemble=True)
    path = ensemble.path
    restored, _ = ensemble.restore(frames)
    passes = []
    for order in stack_orderings(3):
        out = torch.empty_like(frames)
        out[order] = plain.restore(frames[order])[0]
        passes.append(out)
    mean = torch.stack(passes).mean(0)
    assert torch.allclose(restored, gate_by_amplitude(mean[None], 0.3)[0].clamp(0, 1), atol=1e-5)
    assert not torch.allclose(restored, passes[0], atol=1e-3)
    shifted, _ = ensemble.restore(frames[[1, 2, 0]])
    assert torch.allclose(shifted, restored[[1, 2, 0]], atol=1e-5)
    both = FringeRestorer.from_checkpoint(path, device="cpu", tile=64, self_ensemble=True, order_ensemble=True)
    assert len(both.orderings) == 6 and torch.isfinite(both.restore(frames)[0]).all()
    per_frame = FringeRestorer.from_checkpoint(make_checkpoint(tmp_path / "p.ckpt", sequence="ps3", frames=1),
                                               device="cpu", tile=64, order_ensemble=True)
    assert per_frame.orderings == [None]


def test_a_shrunk_scan_reaches_the_net_with_hard_clipping(tmp_path):
    """Shrunk into the trained period range, a clipped highlight stays full scale where most of a sample's
    footprint is clipped (period_scale.shrink_frames), not the blend of highlight and rim an anti-aliased
    filter makes; ``clipped_share=None`` gives the plain shrink; the net's own output comes back too."""
    path = make_checkpoint(tmp_path / "c.ckpt", sequence="ps3", frames="N")
    r = FringeRestorer.from_checkpoint(path, device="cpu", tile=64, keep_reliable=None)
    frames = fringes(3, 144, 144, period=54.0, saturate=1.8)  # 3x the trained median period
    seen = []
    forward = r._ensemble_forward
    r._ensemble_forward = lambda x: seen.append(x.clone()) or forward(x)
    out = r.restore_with_model(frames)
    period = r.last_period  # shrunk to the longest trained period, the nearer end of the range
    assert period["zoom"] == pytest.approx(period["trained_px"]["high"] / period["measured_px"])
    assert period["measured_px"] == pytest.approx(54.0, rel=0.05) and period["zoom"] < 0.5
    assert out.frames.shape == out.model.shape == frames.shape and torch.equal(out.frames, out.model)
    hard = torch.cat([t for t in seen], -1)
    seen.clear()
    r.clipped_share = None
    r.restore_with_model(frames)
    soft = torch.cat([t for t in seen], -1)
    assert (hard == 1.0).sum() > (soft == 1.0).sum() + 50  # the disc's rim blend is full scale again
    assert torch.equal(hard[hard < 1.0], soft[hard < 1.0])  # nothing else changes
