"""End to end: reconstruct with a restoration checkpoint (python -m src.reconstruct ... ckpt=PATH).

No committed fixture checkpoint exists, so the test trains one itself: a small
MA-FusionNet (frames = N, 100 Lightning steps on 48 analytic toy scenes with
specular highlights, ~15 s on one CPU thread), saved by Lightning's
``Trainer.save_checkpoint``. Shiny test scenes are exported as scan folders
(io.write_scan, with truth) and reconstructed with and without the checkpoint.
"""
from pathlib import Path

import numpy as np
import pytest
import torch
from plyfile import PlyData

from src.reconstruct import ReconstructError, load_config, run
from src.structured_light.io import PhaseShiftSpec, Projector, Scan, read_scan, write_scan
from tests.test_restorer import make_checkpoint

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "data" / "examples" / "shiny_bump"  # 320x256, calibrated, truth, ps4 + ps3, period 40
PERIOD = 16.0
SMALL_NET = dict(_target_="src.models.components.mafusionnet.MAFusionNet", stem_width=8, phase_width=4,
                 widths=[12, 16, 24, 32, 32], depths=[1, 1, 1, 1], heads=[1, 1, 1, 1], mlp_ratio=1.0)


@pytest.fixture(scope="module")
def trained_ckpt(tmp_path_factory):
    """A restoration checkpoint trained briefly on toy shiny/matte pairs (ps4)."""
    import lightning as L

    from src.models.restoration_module import RestorationModule
    from src.data.toy_fringes import toy_batch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        L.seed_everything(0, verbose=False)
        data = toy_batch(48, 64, (4,), PERIOD, 5, seed=1)
        samples = [{k: data[k][i] for k in ("shiny/ps4", "diffuse/ps4", "npr")} for i in range(48)]
        loader = torch.utils.data.DataLoader(samples, batch_size=8, shuffle=True)
        module = RestorationModule(
            net=SMALL_NET, sequence="ps4", frames="N", phase_input="never", period=PERIOD, crop_size=64,
            evaluate_capture=False, loss={"mse": 1.0, "ssim": 0.0, "grad": 0.0}, scheduler=None,
            optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 3e-3})
        trainer = L.Trainer(max_steps=100, logger=False, enable_checkpointing=False, accelerator="cpu",
                            enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                            num_sanity_val_steps=0)
        trainer.fit(module, loader)
        path = tmp_path_factory.mktemp("ckpt") / "toy_ps4.ckpt"
        trainer.save_checkpoint(path)
    finally:
        torch.set_num_threads(threads)
    return path


def toy_scan(index: int, size: int = 96, bit_depth: int = 8) -> Scan:
    """A shiny toy test scene (not in the training seeds) as a scan with truth."""
    from src.data.toy_fringes import toy_batch

    d = {k: v[0] for k, v in toy_batch(1, size, (4,), PERIOD, 5, seed=1000 + index).items()}
    return Scan(phase_shift={"ps4": d["shiny/ps4"]}, gray=d["shiny/gray"], gray_inverse=d["shiny/gray_inverse"],
                complementary=d["shiny/complementary"][0],
                projector=Projector(width=2 * size, height=2 * size, axis="x"),
                sequences={"ps4": PhaseShiftSpec(period=PERIOD)}, bit_depth=bit_depth,
                truth={"phase": d["truth/phase"].numpy(), "mask": d["truth/mask"].numpy()})


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    root = tmp_path_factory.mktemp("scans")
    return [write_scan(root / f"toy_{i}", toy_scan(i)) for i in range(2)]


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def test_checkpoint_raises_coverage_over_classic_decoding(trained_ckpt, scans, tmp_path):
    for k, scan_dir in enumerate(scans):
        # The plain rule (a clipped frame makes no point): what the model's restoration is for.
        classic = run(load_config(scan=str(scan_dir), out=str(tmp_path / f"classic_{k}"), decode="strict"))["evaluation"]
        out = tmp_path / f"model_{k}"
        summary = run(load_config(scan=str(scan_dir), out=str(out), ckpt=str(trained_ckpt), decode="strict"))
        model = summary["evaluation"]
        # summary.json says by how much the model beat classic decoding of the same capture
        assert summary["classic_evaluation"]["coverage"] == pytest.approx(classic["coverage"])
        assert summary["gain_over_classic"]["coverage"] == pytest.approx(model["coverage"] - classic["coverage"])
        assert model["reference"] == classic["reference"] == "truth"
        # more points, and more *correct* points (within 0.1 rad of the truth)
        assert model["coverage"] > classic["coverage"] + 0.05, (model, classic)
        assert model["accurate_coverage"] > classic["accurate_coverage"] + 0.02, (model, classic)
        # restored copies of every input fringe, same names, and a confidence map
        scan = read_scan(scan_dir)
        names = scan.sequences["ps4"].files
        assert sorted(p.name for p in (out / "restored").iterdir()) == sorted(names)
        conf = np.load(out / "confidence.npy")
        assert conf.shape == scan.image_size and conf.min() >= 0 and conf.max() <= 1
        n_clipped = (scan.phase_shift["ps4"] >= 254 / 255).sum(0).numpy()
        clipped = (n_clipped >= 2) & scan.truth["mask"]  # classic 4-step cannot measure these
        clean = (n_clipped == 0) & scan.truth["mask"]
        assert clipped.sum() > 50
        # a metrologist sees where the network replaced the measurement
        assert np.median(conf[clipped]) > 0.3 and np.median(conf[clean]) < 0.1, \
            (np.median(conf[clipped]), np.median(conf[clean]))


def test_points_carry_confidence(tmp_path):
    """On a calibrated scan the point cloud carries the confidence per point."""
    ckpt = make_checkpoint(tmp_path / "p40.ckpt", sequence="ps4", period=40.0)  # untrained: fills clipped pixels
    out = tmp_path / "bump"
    summary = run(load_config(scan=str(EXAMPLE), out=str(out), ckpt=str(ckpt)))
    vertex = PlyData.read(str(out / "points.ply"))["vertex"]
    assert {"x", "y", "z", "confidence"} <= {p.name for p in vertex.properties}
    assert len(vertex["confidence"]) == summary["counts"]["points"]
    conf = np.load(out / "confidence.npy")
    from PIL import Image
    valid = np.asarray(Image.open(out / "valid.png")) > 0
    np.testing.assert_allclose(vertex["confidence"], conf[valid], atol=1e-6)
    assert (vertex["confidence"] > 0.99).any() and (vertex["confidence"] < 0.01).any()


def test_bad_inputs_give_clear_errors(trained_ckpt, scans, tmp_path):
    seg = make_checkpoint(tmp_path / "seg.ckpt", kind="segmenter")
    with pytest.raises(ReconstructError, match="model_kind is 'segmenter'"):
        run(load_config(scan=str(scans[0]), out=str(tmp_path / "a"), ckpt=str(seg)))
    # the example scan's ps3 sequence: other steps
    with pytest.raises(ReconstructError, match=r"'ps3' has 3 steps"):
        run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "b"), ckpt=str(trained_ckpt), sequence="ps3"))
    # fringes with no phase to measure a period from (flat frames)
    flat = toy_scan(0)
    flat.phase_shift["ps4"] = torch.full_like(flat.phase_shift["ps4"], 0.5)
    with pytest.raises(ReconstructError, match=r"cannot measure the fringe period"):
        run(load_config(scan=str(write_scan(tmp_path / "flat", flat)), out=str(tmp_path / "c"), ckpt=str(trained_ckpt)))
    # a checkpoint from before camera periods were recorded
    old = torch.load(trained_ckpt, weights_only=True)
    del old["hyper_parameters"]["camera_period"]
    torch.save(old, tmp_path / "old.ckpt")
    with pytest.raises(ReconstructError, match=r"old.ckpt: hyper_parameters.camera_period is missing"):
        run(load_config(scan=str(scans[0]), out=str(tmp_path / "c"), ckpt=str(tmp_path / "old.ckpt")))
    deep = write_scan(tmp_path / "deep", toy_scan(0, bit_depth=16))
    with pytest.raises(ReconstructError, match="scan images are 16-bit"):
        run(load_config(scan=str(deep), out=str(tmp_path / "d"), ckpt=str(trained_ckpt)))
    with pytest.raises(ReconstructError, match="not found"):
        run(load_config(scan=str(scans[0]), out=str(tmp_path / "e"), ckpt=str(tmp_path / "none.ckpt")))
    assert not any((tmp_path / n).exists() for n in "abcde")


def test_summary_compares_with_the_scans_other_sequences(trained_ckpt, tmp_path):
    """A ps4 model on a scan that also has ps3: summary.json carries the classic ps3
    decode of the same folder, with the same validity and Gray rule, and the gains."""
    from src.data.toy_fringes import toy_batch

    d = {k: v[0] for k, v in toy_batch(1, 96, (3, 4), PERIOD, 5, seed=1234).items()}
    scan = Scan(phase_shift={"ps4": d["shiny/ps4"], "ps3": d["shiny/ps3"]}, gray=d["shiny/gray"],
                gray_inverse=d["shiny/gray_inverse"], complementary=d["shiny/complementary"][0],
                projector=Projector(width=192, height=192, axis="x"),
                sequences={"ps4": PhaseShiftSpec(period=PERIOD), "ps3": PhaseShiftSpec(period=PERIOD)}, bit_depth=8,
                truth={"phase": d["truth/phase"].numpy(), "mask": d["truth/mask"].numpy()})
    folder = write_scan(tmp_path / "two_sequences", scan)
    summary = run(load_config(scan=str(folder), out=str(tmp_path / "out"), ckpt=str(trained_ckpt), progress=False))
    assert summary["sequence"] == "ps4"
    other = summary["classic_other_sequences"]["ps3"]
    assert set(other) == {"evaluation", "gain"}
    assert other["gain"]["accurate_coverage"] == pytest.approx(
        summary["evaluation"]["accurate_coverage"] - other["evaluation"]["accurate_coverage"])
    # the like-for-like comparison: both methods on the reference points both made
    gain = other["gain"]
    assert 0 < gain["common_points"] <= min(summary["evaluation"]["reconstructed_reference_points"],
                                            other["evaluation"]["reconstructed_reference_points"])
    assert gain["phase_mae_common_rad"] == pytest.approx(gain["phase_mae_common_model_rad"] - gain["phase_mae_common_classic_rad"])
    phase = np.load(tmp_path / "out" / "phase.npy")
    common = np.isfinite(phase) & d["truth/mask"].numpy() & np.isfinite(d["truth/phase"].numpy())
    assert gain["common_points"] <= int(common.sum())
    # the checkpoint's own Gray rule applies by default (ckpt_gray_rule=true)
    trained = torch.load(trained_ckpt, map_location="cpu", weights_only=False)["hyper_parameters"]["decode"]
    assert summary["options"]["min_gray_contrast"] == float(trained.get("min_gray_contrast", 0.0))


def test_confidence_floor_overrides_the_checkpoints_gate(scans, tmp_path):
    """``confidence_floor=`` replaces a fringe-head checkpoint's eval gate (recorded in summary.json);
    with any other head it is refused, naming the option, and nothing is written."""
    from src.models.restorer import FringeRestorer

    fringe = make_checkpoint(tmp_path / "fringe.ckpt", frames="N", period=PERIOD, output="fringe", confidence_floor=0.3)
    assert FringeRestorer.from_checkpoint(fringe).confidence_floor == pytest.approx(0.3)
    summary = run(load_config(scan=str(scans[0]), out=str(tmp_path / "a"), ckpt=str(fringe), confidence_floor=0.6,
                              progress=False))
    assert summary["options"]["confidence_floor"] == pytest.approx(0.6)
    default = run(load_config(scan=str(scans[0]), out=str(tmp_path / "b"), ckpt=str(fringe), progress=False))
    assert default["options"]["confidence_floor"] == pytest.approx(0.3)
    # the ensembles are on by default, and this stack-as-channels net has frame orderings to average
    assert default["options"]["self_ensemble"] is True and default["options"]["order_ensemble"] is True
    single = run(load_config(scan=str(scans[0]), out=str(tmp_path / "e"), ckpt=str(fringe), self_ensemble=False,
                             order_ensemble=False, progress=False))
    assert single["options"]["self_ensemble"] is False and single["options"]["order_ensemble"] is False
    residual = make_checkpoint(tmp_path / "residual.ckpt", frames="N", period=PERIOD)
    with pytest.raises(ReconstructError, match="confidence_floor applies to nets with the fringe output head"):
        run(load_config(scan=str(scans[0]), out=str(tmp_path / "c"), ckpt=str(residual), confidence_floor=0.5))
    with pytest.raises(ReconstructError, match=r"confidence_floor must be in \[0, 1\)"):
        run(load_config(scan=str(scans[0]), out=str(tmp_path / "d"), ckpt=str(fringe), confidence_floor=1.5))
    assert not (tmp_path / "c").exists() and not (tmp_path / "d").exists()


def test_scan_of_another_period_is_resampled_not_refused(trained_ckpt, tmp_path):
    """The example scan, finer than the trained camera period range (the toy checkpoint's, recorded 1.25x
    coarser), is enlarged into the range by the least factor, restored and brought back; its reliable pixels
    decode exactly as classic
    (without the agreement rule, which alone may move them: refine.agree_gap)."""
    state = torch.load(trained_ckpt, map_location="cpu", weights_only=True)
    state["hyper_parameters"]["camera_period"] = {  # the range 1.25x coarser: the example needs an enlargement
        k: v * 1.25 if k != "tile" else v for k, v in state["hyper_parameters"]["camera_period"].items()}
    coarse = tmp_path / "coarse.ckpt"
    torch.save(state, coarse)
    summary = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "ex"), ckpt=str(coarse),
                              refine={"agree_gap": None}))
    assert summary["refine"]["agreed"] == 0
    period = summary["camera_period"]
    trained = period["trained_px"]
    assert period["measured_px"] < trained["low"]
    assert period["zoom"] == pytest.approx(trained["low"] / period["measured_px"])  # the least enlargement
    assert period["zoom"] > 1.2 and period["restored_size"][0] > read_scan(EXAMPLE).truth["phase"].shape[0]
    classic = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "cl")))
    model_phase, classic_phase = np.load(tmp_path / "ex" / "phase.npy"), np.load(tmp_path / "cl" / "phase.npy")
    from src.models.do_no_harm import reliable_pixels

    keep = reliable_pixels(read_scan(EXAMPLE).phase_shift["ps4"], 1.5).numpy() & np.isfinite(classic_phase)
    assert keep.sum() > 1000
    np.testing.assert_array_equal(model_phase[keep], classic_phase[keep])
    # do no harm: of the pixels classic 4-step decodes within 0.1 rad, >= 99.5 % stay within 0.1 rad
    from src.models.harm import retention

    truth = read_scan(EXAMPLE).truth
    default = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "default"), ckpt=str(trained_ckpt)))
    assert default["options"]["refine"]["agree_gap"] == 0.05 and default["refine"]["agreed"] >= 0
    for phase in (model_phase, np.load(tmp_path / "default" / "phase.npy")):
        kept = retention(phase, classic_phase, truth["phase"], truth["mask"].astype(bool))
        assert kept >= 0.995, kept


def test_clipped_share_is_recorded_and_checked(tmp_path):
    """``clipped_share`` (the hard clipping of a shrunk scan) reaches the restorer and summary.json;
    null gives the plain shrink, whose restored highlight differs; a bad value is refused naming the key."""
    fine = make_checkpoint(tmp_path / "fine.ckpt", sequence="ps3", frames="N", randomize=True,
                           camera_period={"low": 4.0, "high": 6.0, "median": 5.0, "tile": 64})  # finer than the example's
    hard = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "hard"), ckpt=str(fine)))
    plain = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "plain"), ckpt=str(fine), clipped_share=None))
    assert hard["camera_period"]["zoom"] < 0.5  # the example is shrunk to the checkpoint's period
    assert hard["options"]["clipped_share"] == 0.5 and plain["options"]["clipped_share"] is None
    assert not np.array_equal(np.load(tmp_path / "hard" / "phase.npy"), np.load(tmp_path / "plain" / "phase.npy"),
                              equal_nan=True)
    for bad in (1.0, -0.1, "half", True):
        with pytest.raises(ReconstructError, match=r"clipped_share: expected null or a share in \[0, 1\)"):
            run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "bad"), ckpt=str(fine), clipped_share=bad))
    assert not (tmp_path / "bad").exists()


def test_shrink_period_is_recorded_and_checked(tmp_path):
    """``shrink_period``: a scan of longer fringes than the net's is shrunk to that period instead of the
    trained range's longest (a smaller image to restore); recorded in summary.json; a period outside the
    checkpoint's range or a bad value is refused naming the key, before anything is written."""
    fine = make_checkpoint(tmp_path / "fine.ckpt", sequence="ps3", frames="N", randomize=True,
                           camera_period={"low": 4.0, "high": 6.0, "median": 5.0, "tile": 64})  # finer than the example's
    longest = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "longest"), ckpt=str(fine)))
    shorter = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "shorter"), ckpt=str(fine), shrink_period=4.5))
    assert longest["options"]["shrink_period"] is None and shorter["options"]["shrink_period"] == 4.5
    measured = longest["camera_period"]["measured_px"]
    assert longest["camera_period"]["zoom"] == pytest.approx(6.0 / measured)
    assert shorter["camera_period"]["zoom"] == pytest.approx(4.5 / measured)
    assert all(a < b for a, b in zip(shorter["camera_period"]["restored_size"], longest["camera_period"]["restored_size"]))
    with pytest.raises(ReconstructError, match=r"shrink_period=7: expected a camera period inside the range .*4\.0-6\.0 px"):
        run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "bad"), ckpt=str(fine), shrink_period=7))
    for bad in (0, -2.0, "short", True, float("nan")):
        with pytest.raises(ReconstructError, match=r"shrink_period: expected null or a camera period > 0 px"):
            run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "bad"), ckpt=str(fine), shrink_period=bad))
    assert not (tmp_path / "bad").exists()


def test_harm_bound_moves_reliable_pixels_within_the_phase_noise(trained_ckpt, tmp_path):
    """``harm_bound``: reliable pixels take the model's phase only within k sigma of their own phase
    noise; the summary records the bound; a bad bound is refused naming the key."""
    from src.models.do_no_harm import NoiseBound, phase_noise, reliable_pixels

    frames = read_scan(EXAMPLE).phase_shift["ps4"]
    summary = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "b"), ckpt=str(trained_ckpt),
                              harm_bound={"k": 1.0, "read_noise": 1.0}))
    assert summary["options"]["harm_bound"] == {"read_noise": 1.0, "shot_noise": 0.03, "k": 1.0, "full_scale": 255.0}
    classic = run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "cl")))
    bounded, plain = np.load(tmp_path / "b" / "phase.npy"), np.load(tmp_path / "cl" / "phase.npy")
    keep = reliable_pixels(frames, 1.5).numpy() & np.isfinite(plain) & np.isfinite(bounded)
    sigma = phase_noise(frames, NoiseBound(k=1.0, read_noise=1.0)).numpy()
    shift = np.abs(bounded[keep] - plain[keep])
    assert keep.sum() > 1000 and (shift > 0).any()
    assert (shift <= sigma[keep] + 1e-3).mean() > 0.99  # order repair may still move a few by whole periods
    with pytest.raises(ReconstructError, match="harm_bound"):
        run(load_config(scan=str(EXAMPLE), out=str(tmp_path / "bad"), ckpt=str(trained_ckpt), harm_bound={"sigma": 1}))
