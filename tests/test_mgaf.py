"""MGAF (paper section 3.1) on hand-made tensors."""
import random

import pytest
import torch

from src.data.mgaf import (MGAF, NPRThresholds, centroid, foreground_mask, fuse, nonphase_regions, select_reference,
                           window_around)
from src.structured_light.decode import modulation
from tests._fringe_fixtures import fringe_sample


def test_modulation_of_clean_fringes():
    s = fringe_sample(0, size=16)
    b = modulation(s["diffuse/ps3"])
    inside = s["truth/mask"]
    torch.testing.assert_close(b[inside], torch.full_like(b[inside], 0.35), atol=1e-5, rtol=0)
    assert float(b[~inside].max()) == 0.0


def test_npr_finds_saturation_inside_the_mask_only():
    s = fringe_sample(0, size=32, blob=(10, 20, 4))
    mask = foreground_mask(s, "truth")
    region = nonphase_regions(s["shiny/ps3"], mask, NPRThresholds(dilate=0))
    disc = ((torch.arange(32)[:, None] - 10) ** 2 + (torch.arange(32)[None] - 20) ** 2) <= 16
    assert torch.equal(region, disc & mask)
    # Underexposure: a dark patch in the foreground is an NPR, the dark background is not.
    dark = s["shiny/ps3"].clone()
    dark[:, 20:24, 4:8] *= 0.01
    region = nonphase_regions(dark, mask, NPRThresholds(dilate=0))
    assert region[20:24, 4:8].all() and not region[~mask].any()


def test_threshold_mask_source():
    s = fringe_sample(0, size=32)
    m = foreground_mask(s, "threshold", threshold=0.05)
    assert torch.equal(m, s["truth/mask"])
    with pytest.raises(KeyError, match="mask_checkpoint"):
        foreground_mask(s, "segmenter")


def test_centroid_and_window_cover_the_region():
    region = torch.zeros(20, 20, dtype=torch.bool)
    region[4:7, 10:16] = True
    cy, cx = centroid(region)
    assert (cy, cx) == (5.0, 12.5)
    hh, hw = window_around(region, (cy, cx))
    ys, xs = torch.nonzero(region, as_tuple=True)
    assert round(cy) - hh <= int(ys.min()) and int(ys.max()) <= round(cy) + hh
    assert round(cx) - hw <= int(xs.min()) and int(xs.max()) <= round(cx) + hw


def test_reference_choice_prefers_same_scene_then_overlap():
    region = torch.zeros(8, 8, dtype=torch.bool)
    region[2:6, 2:6] = True
    valid = torch.zeros(3, 8, 8, dtype=torch.bool)
    valid[0, 2:6, 2:4] = True  # half of R_t
    valid[1, 2:6, 2:6] = True  # all of R_t
    valid[2, :, :] = False
    none_same = torch.tensor([False, False, False])
    assert select_reference(region, valid, none_same, top_k=1) == 1
    same0 = torch.tensor([True, False, False])
    assert select_reference(region, valid, same0, top_k=1, min_overlap=0.5) == 0
    assert select_reference(region, valid, same0, top_k=1, min_overlap=0.9) == 1


def test_fuse_is_eq6_on_every_spatial_key():
    t = fringe_sample(0, size=24, blob=(12, 12, 3))
    r = fringe_sample(3, size=24)
    region = torch.zeros(24, 24, dtype=torch.bool)
    region[9:16, 9:16] = True
    f = fuse(t, r, region)
    for key in ("shiny/ps3", "diffuse/ps3", "truth/phase", "truth/mask"):
        torch.testing.assert_close(f[key][..., region], r[key][..., region], equal_nan=True)
        torch.testing.assert_close(f[key][..., ~region], t[key][..., ~region], equal_nan=True)
    assert f["index"] == t["index"]


def test_mgaf_fills_target_npr_with_valid_fringes_and_keeps_pairs_consistent():
    pool = [fringe_sample(0, size=32, blob=(14, 16, 5)), fringe_sample(1, size=32), fringe_sample(2, size=32, blob=(14, 16, 5))]
    mgaf = MGAF(p=1.0, mask_source="truth", top_k=1, min_area=4).prepare(pool)
    fused, info = mgaf.fuse_index(0, random.Random(0))
    assert info["reference"] == 1  # the one donor with valid fringes over the blob
    region = info["region"]
    assert region.sum() >= 0.9 * 3.14159 * 25
    assert fused["shiny/ps3"][..., region].max() < 1.0  # saturation gone from the input
    # Input and supervision line up: the fused pair is a clean pair on R_t.
    torch.testing.assert_close(fused["shiny/ps3"][..., region], fused["diffuse/ps3"][..., region])
    torch.testing.assert_close(fused["truth/phase"][region], pool[1]["truth/phase"][region])
    # Outside R_t nothing changed.
    torch.testing.assert_close(fused["shiny/ps3"][..., ~region], pool[0]["shiny/ps3"][..., ~region])


def test_mgaf_probability_and_jitter_bounds():
    pool = [fringe_sample(i, size=32, blob=(14, 16, 4) if i % 2 == 0 else None) for i in range(4)]
    never = MGAF(p=0.0, min_area=4).prepare(pool)
    assert torch.equal(never(0, random.Random(0))["shiny/ps3"], pool[0]["shiny/ps3"])
    jittered = MGAF(p=1.0, jitter=True, margin=0.2, min_area=4).prepare(pool)
    rng = random.Random(1)
    for _ in range(20):
        _, info = jittered.fuse_index(0, rng)
        hh, hw = window_around(info["region"], info["center"])
        assert abs(info["shift"][0]) <= 0.2 * (2 * hh + 1) / 2 + 1 and abs(info["shift"][1]) <= 0.2 * (2 * hw + 1) / 2 + 1
    with pytest.raises(ValueError, match="mask_checkpoint"):
        MGAF(mask_source="segmenter")
    with pytest.raises(ValueError, match=">= 2"):
        MGAF().prepare(pool[:1])


def _segmenter_checkpoint(path):
    from src.models.segmenter_module import SegmenterModule

    module = SegmenterModule(net={"_target_": "src.models.components.unet.UNet", "out_channels": 1,
                                  "widths": [4, 8], "output": "logits"}, loss={"bce": 1.0, "dice": 1.0})
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)
    return path


def test_segmenter_masks_feed_mgaf(tmp_path):
    from src.models.segmenter_mask import add_segmenter_masks
    from src.models.restorer import CheckpointError

    path = _segmenter_checkpoint(tmp_path / "seg.ckpt")
    pool = [fringe_sample(i, size=30, blob=(14, 14, 4)) for i in range(3)]
    add_segmenter_masks(pool, path, "shiny/ps3")
    assert all(s["mgaf/mask"].shape == (30, 30) and s["mgaf/mask"].dtype == torch.bool for s in pool)
    # An untrained net predicts anything; force a known mask to check MGAF reads this key.
    for s in pool:
        s["mgaf/mask"] = s["truth/mask"].clone()
    mgaf = MGAF(p=1.0, mask_source="segmenter", mask_checkpoint=str(path), min_area=4).prepare(pool)
    assert torch.equal(mgaf.analyse(pool[0])[0], pool[0]["truth/mask"])
    torch.save({"state_dict": {}, "hyper_parameters": {"model_kind": "restoration"}}, tmp_path / "r.ckpt")
    with pytest.raises(CheckpointError, match="segmenter checkpoint"):
        add_segmenter_masks(pool, tmp_path / "r.ckpt", "shiny/ps3")


def test_train_gives_the_datamodule_its_segmenter(tmp_path):
    """The data layer loads no model: ``src.train`` passes the segmenter's mask predictor in, and a
    data module built without one says what it lacks."""
    from src.data.datamodule import FringeDataModule
    from src.data.toy import ToyScenes
    from src.train import build_datamodule
    from tests._train_helpers import TINY, compose_train

    path = _segmenter_checkpoint(tmp_path / "seg.ckpt")
    cfg = compose_train([*TINY, "augment=mgaf", "augment.transform.mask_source=segmenter",
                         f"augment.transform.mask_checkpoint={path}"], tmp_path)
    datamodule = build_datamodule(cfg)
    datamodule.setup("fit")
    assert all(s["mgaf/mask"].shape == (48, 48) and s["mgaf/mask"].dtype == torch.bool for s in datamodule.pools["train"])
    bare = FringeDataModule(ToyScenes(n=6, size=32), mgaf=MGAF(mask_source="segmenter", mask_checkpoint=str(path)))
    with pytest.raises(ValueError, match="segmenter_masks"):
        bare.setup("fit")
