"""Metrics vs numpy references (masked pixels included), two-process merge, decode helper, evaluator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from src.models.decoding import crop_rig, decode_restored, phase_to_depth, reference_phase
from src.models.evaluation import RestorationEvaluator
from src.models.metrics import Coverage, DepthMAE, DepthSSIM, FringePSNR, FringeSSIM, PhaseAAE
from src.data.toy_fringes import toy_batch
from src.structured_light.geometry import PinholeModel, Rig, project
from tests.test_losses import ssim_map_np

NAN = float("nan")


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture()
def maps():
    """Phase-like maps with holes (NaN) in both, and a mask."""
    rng = np.random.default_rng(0)
    ref = rng.random((3, 12, 14)) * 50
    pred = ref + rng.normal(0, 0.08, ref.shape)
    pred[rng.random(ref.shape) < 0.15] = NAN  # points the method did not make
    ref[rng.random(ref.shape) < 0.1] = NAN  # no reference there
    pred[0, :3] += 2 * math.pi  # a wrong fringe order: made but not accurate
    mask = rng.random(ref.shape) > 0.2
    mask[2] = False  # an image with no valid pixel at all
    return pred, ref, mask


def t(a: np.ndarray) -> torch.Tensor:
    return torch.tensor(a)


def split_merge(make, update_args) -> tuple[torch.Tensor, torch.Tensor]:
    """Value from one instance vs two instances each seeing half the batch, merged (what DDP's sum reduce does)."""
    whole = make()
    whole.update(*[t(a) if a is not None else None for a in update_args])
    first, second = make(), make()
    first.update(*[t(a[:2]) if a is not None else None for a in update_args])
    second.update(*[t(a[2:]) if a is not None else None for a in update_args])
    first.merge_state(second)
    return whole.compute(), first.compute()


def test_phase_aae_matches_numpy(maps):
    pred, ref, mask = maps
    valid = np.isfinite(pred) & np.isfinite(ref) & mask
    err = np.abs(pred - ref)
    metric = PhaseAAE()
    metric.update(t(pred), t(ref), t(mask))
    np.testing.assert_allclose(float(metric.compute()), err[valid].mean(), rtol=1e-12)
    per_image = PhaseAAE(average="images")
    per_image.update(t(pred), t(ref), t(mask))
    expected = np.mean([err[i][valid[i]].mean() for i in range(3) if valid[i].any()])
    np.testing.assert_allclose(float(per_image.compute()), expected, rtol=1e-12)
    unmasked = PhaseAAE()
    unmasked.update(t(pred), t(ref))
    np.testing.assert_allclose(float(unmasked.compute()), err[np.isfinite(err)].mean(), rtol=1e-12)
    for average in ("pixels", "images"):
        whole, merged = split_merge(lambda: PhaseAAE(average=average), (pred, ref, mask))
        torch.testing.assert_close(whole, merged)


def test_coverage_matches_numpy(maps):
    pred, ref, mask = maps
    points = np.isfinite(ref) & mask
    made = points & np.isfinite(pred)
    accurate = made & (np.abs(np.nan_to_num(pred) - np.nan_to_num(ref)) <= 0.1)
    metric = Coverage(tolerance=0.1)
    metric.update(t(pred), t(ref), t(mask))
    got = metric.compute()
    np.testing.assert_allclose(float(got["raw"]), made.sum() / points.sum(), rtol=1e-12)
    np.testing.assert_allclose(float(got["accurate"]), accurate.sum() / points.sum(), rtol=1e-12)
    assert got["accurate"] < got["raw"]  # the wrong-order points count as made, not as accurate
    whole, merged = split_merge(Coverage, (pred, ref, mask))
    for key in ("raw", "accurate"):
        torch.testing.assert_close(whole[key], merged[key])


def test_functional_phase_metrics_equal_the_classes(maps):
    from src.models.functional import accurate_coverage, coverage, phase_aae

    pred, ref, mask = (t(a) for a in maps)
    cov = Coverage()
    cov.update(pred, ref, mask)
    assert float(coverage(pred, ref, mask)) == float(cov.compute()["raw"])
    assert float(accurate_coverage(pred, ref, mask)) == float(cov.compute()["accurate"])
    for average in ("pixels", "images"):
        aae = PhaseAAE(average=average)
        aae.update(pred, ref, mask)
        assert float(phase_aae(pred, ref, mask, average=average)) == float(aae.compute())
    assert math.isnan(float(coverage(pred, ref, torch.zeros_like(mask))))
    with pytest.raises(ValueError, match="coverage: phase .* differ in shape"):
        coverage(pred[:1], ref, mask)


def test_accurate_points_tie_rule_is_inclusive():
    """An error of exactly the tolerance is accurate, for the metric class and the function alike."""
    from src.models.functional import accurate_coverage

    ref = torch.zeros(1, 1, 4, dtype=torch.float64)
    pred = torch.tensor([[[0.0, 0.25, 0.5, NAN]]], dtype=torch.float64)  # errors 0, tol, 2 tol (exact in binary)
    assert float(accurate_coverage(pred, ref, tolerance=0.25)) == 0.5
    metric = Coverage(tolerance=0.25)
    metric.update(pred, ref)
    assert float(metric.compute()["accurate"]) == 0.5


def test_depth_mae_matches_numpy(maps):
    pred, ref, mask = maps
    valid = np.isfinite(pred) & np.isfinite(ref) & mask
    metric = DepthMAE()
    metric.update(t(pred), t(ref), t(mask))
    np.testing.assert_allclose(float(metric.compute()), np.abs(pred - ref)[valid].mean(), rtol=1e-12)
    whole, merged = split_merge(DepthMAE, (pred, ref, mask))
    torch.testing.assert_close(whole, merged)


def test_depth_ssim_matches_numpy(maps):
    pred, ref, mask = maps
    total, count = 0.0, 0
    for i in range(3):
        region = mask[i] & np.isfinite(ref[i])
        if not region.any():
            continue
        low, high = ref[i][region].min(), ref[i][region].max()
        ref_n = np.where(region, (ref[i] - low) / (high - low), 0.0)
        pred_n = np.where(region & np.isfinite(pred[i]), (np.nan_to_num(pred[i]) - low) / (high - low), 0.0)
        s = ssim_map_np(pred_n, ref_n)
        total, count = total + s[region].sum(), count + region.sum()
    metric = DepthSSIM()
    metric.update(t(pred), t(ref), t(mask))
    np.testing.assert_allclose(float(metric.compute()), total / count, rtol=1e-9)
    whole, merged = split_merge(DepthSSIM, (pred, ref, mask))
    torch.testing.assert_close(whole, merged)
    perfect = DepthSSIM()
    perfect.update(t(ref), t(ref), t(mask))
    assert float(perfect.compute()) == pytest.approx(1.0, abs=1e-9)


@pytest.fixture()
def fringes():
    rng = np.random.default_rng(2)
    target = rng.random((4, 3, 16, 18))
    pred = np.clip(target + rng.normal(0, 0.05, target.shape), 0, 1)
    mask = rng.random((4, 16, 18)) > 0.5
    return pred, target, mask


def test_fringe_psnr_matches_numpy(fringes):
    pred, target, mask = fringes
    metric = FringePSNR()
    metric.update(t(pred), t(target))
    np.testing.assert_allclose(float(metric.compute()), 10 * np.log10(1 / np.mean((pred - target) ** 2)), rtol=1e-12)
    masked = FringePSNR(data_range=2.0)
    masked.update(t(pred), t(target), t(mask))
    sel = np.broadcast_to(mask[:, None], pred.shape)
    np.testing.assert_allclose(float(masked.compute()), 10 * np.log10(4 / np.mean((pred - target)[sel] ** 2)), rtol=1e-12)
    whole, merged = split_merge(FringePSNR, (pred, target, mask))
    torch.testing.assert_close(whole, merged)


def test_fringe_ssim_matches_numpy(fringes):
    pred, target, mask = fringes
    maps_ = np.stack([[ssim_map_np(pred[b, c], target[b, c]) for c in range(3)] for b in range(4)])
    metric = FringeSSIM()
    metric.update(t(pred), t(target))
    np.testing.assert_allclose(float(metric.compute()), maps_.mean(), rtol=1e-9)
    masked = FringeSSIM()
    masked.update(t(pred), t(target), t(mask))
    np.testing.assert_allclose(float(masked.compute()), maps_[np.broadcast_to(mask[:, None], maps_.shape)].mean(), rtol=1e-9)
    whole, merged = split_merge(FringeSSIM, (pred, target, mask))
    torch.testing.assert_close(whole, merged)


def test_metric_input_errors_and_empty():
    with pytest.raises(ValueError, match="PhaseAAE"):
        PhaseAAE().update(torch.zeros(1, 4, 4), torch.zeros(1, 4, 5))
    with pytest.raises(ValueError, match="mask"):
        Coverage().update(torch.zeros(1, 4, 4), torch.zeros(1, 4, 4), torch.ones(1, 4, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match="FringePSNR"):
        FringePSNR().update(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 4), torch.ones(1, 1, 4, 4, dtype=torch.bool))
    empty = PhaseAAE()
    empty.update(torch.full((1, 3, 3), NAN), torch.zeros(1, 3, 3))
    assert math.isnan(float(empty.compute()))


def test_decode_restored_on_toy_scene():
    batch = toy_batch(2, 48)
    mask, truth = batch["truth/mask"], batch["truth/phase"]
    matte = decode_restored(batch["diffuse/ps3"], batch, period=16.0, source="diffuse").phase
    ok = mask & torch.isfinite(matte)
    assert ok.sum() / mask.sum() > 0.99 and (matte - truth).abs()[ok].max() < 0.1
    shiny = decode_restored(batch["shiny/ps3"], batch, period=16.0).phase
    assert torch.isnan(shiny[batch["npr"]]).all()  # clipped pixels make no point
    ref = reference_phase(batch, period=16.0)
    assert ref.shape == (2, 48, 48) and ((ref - truth).abs()[mask & torch.isfinite(ref)] < 0.05).all()
    assert reference_phase(batch, period=16.0, sequence="ps4") is None
    with pytest.raises(KeyError, match="gray"):
        decode_restored(batch["diffuse/ps3"], {}, period=16.0)


def _rig(width: int = 40, height: int = 30) -> Rig:
    camera = PinholeModel(torch.tensor([[50.0, 0, 20], [0, 50.0, 15], [0, 0, 1]]), torch.tensor([0.05, 0, 0, 0, 0]), (width, height), "camera")
    projector = PinholeModel(torch.tensor([[60.0, 0, 32], [0, 60.0, 20], [0, 0, 1]]), torch.zeros(5), (64, 40), "projector")
    return Rig(camera, projector, torch.eye(3), torch.tensor([-60.0, 0.0, 0.0]))


def test_phase_to_depth_on_a_plane_and_crops():
    rig, period = _rig(), 8.0
    # Plane z = 400 mm: project its points into the projector to get each camera pixel's phase.
    v, u = torch.meshgrid(torch.arange(30.0), torch.arange(40.0), indexing="ij")
    from src.structured_light.geometry import camera_rays

    rays = camera_rays(rig.camera).to(torch.float64)
    points = rays * (400.0 / rays[..., 2:3])
    proj = project(rig.projector, points, rig.R, rig.T)
    phase = (proj[..., 0] * 2 * math.pi / period)[None]
    depth = phase_to_depth(phase, rig, period=period)
    torch.testing.assert_close(depth, torch.full_like(depth, 400.0), rtol=0, atol=1e-6)
    crop = phase[:, 5:25, 8:30]
    cropped = phase_to_depth(crop, rig, period=period, origin=torch.tensor([[5, 8]]))
    torch.testing.assert_close(cropped, depth[:, 5:25, 8:30], rtol=0, atol=1e-6)
    assert crop_rig(rig, 5, 8, 20, 22).camera.size == (22, 20)
    with pytest.raises(ValueError, match="origin"):
        phase_to_depth(crop, rig, period=period)
    # per-image periods (a widened twin's scenes): an image of period 2p has half the phase
    both = phase_to_depth(torch.cat([phase, phase / 2]), rig, period=torch.tensor([period, 2 * period]))
    torch.testing.assert_close(both, torch.cat([depth, depth]), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match=r"period must be a number or \(B=2,\)"):
        phase_to_depth(torch.cat([phase, phase]), rig, period=torch.tensor([period]))


def test_evaluator_ranks_matte_over_capture():
    batch = toy_batch(2, 48)
    evaluator = RestorationEvaluator(period=16.0)
    refs = evaluator.references(batch)
    assert {"truth", "mask", "ref12"} <= set(refs)
    capture = RestorationEvaluator(period=16.0)
    evaluator.update(batch["diffuse/ps3"], batch, refs)  # a perfect restoration: the matte twin itself
    capture.update(batch["shiny/ps3"], batch, refs)
    good, raw = evaluator.compute(), capture.compute()
    assert "depth_mae" not in good  # no rig, no depth
    assert good["coverage_accurate"] > 0.99 and raw["coverage_raw"] < 0.9
    assert good["fringe_psnr"] == math.inf and good["fringe_ssim"] == pytest.approx(1.0)
    assert good["aae_truth"] < 0.02 and good["aae_ref12"] < 0.02
    assert good["aae_truth_matte_gray"] < 0.02 and good["coverage_matte_gray_accurate"] > 0.99
    assert RestorationEvaluator(period=16.0, gray_source="diffuse").matte_gray_source is None  # nothing to add
    assert raw["fringe_psnr_npr"] < raw["fringe_psnr"]
    evaluator.reset()
    assert evaluator.compute() == {}
