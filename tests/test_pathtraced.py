"""The path-traced validation twin (src/simulate/pathtraced): settings, frame algebra, one tiny render.

The render tests need Mitsuba 3 (``pip install -e ".[pathtraced]"``) and skip without it;
they use ``scalar_rgb`` at 48x48 and 4 samples per pixel (a few seconds).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from src.simulate.config import ConfigError, SimConfig
from src.simulate.fringes import FrameLayout
from src.simulate.pathtraced import PathTracedConfig, missing_reason
from src.simulate.pathtraced.patterns import bitmap_columns, combine, packs, pattern_bitmaps, pattern_names
from src.simulate.rig import build_rig
from src.structured_light.patterns import gray_code_intensity, phase_shift_intensity

MISSING = missing_reason()
needs_mitsuba = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")


def test_config_refuses_bad_keys():
    with pytest.raises(ConfigError, match="pathtraced: unknown key"):
        PathTracedConfig.from_dict({"spp_": 4})
    with pytest.raises(ConfigError, match="pathtraced.metals"):
        PathTracedConfig.from_dict({"metals": ["Fe"], "metal_weights": [1.0]})
    with pytest.raises(ConfigError, match="pathtraced.metal_weights"):
        PathTracedConfig.from_dict({"metal_weights": [1.0]})
    with pytest.raises(ConfigError, match="pathtraced.max_depth"):
        PathTracedConfig.from_dict({"max_depth": 1})
    assert PathTracedConfig.from_dict({"spp": 8}).spp == 8


def test_packs_cover_every_pattern_three_per_render():
    assert [n for p in packs(5) for n in p if n] == pattern_names(5)
    assert all(len(p) == 3 for p in packs(4)) and len(packs(5)) == 3


def test_frames_are_the_patterns_under_a_linear_transport():
    """Any linear light transport: frames combined from the three sinusoid renders and the bit renders
    equal the transport applied to each projected frame (here a pixel = a weighted sum of two columns)."""
    sim = SimConfig()
    seq, cam = sim.sequence, sim.camera
    x = torch.tensor([[13.0, 402.5, 977.25]], dtype=torch.float64)
    x2 = x + 57.0  # a second, interreflected contribution from elsewhere in the projector image

    def transport(values_at):  # direct 0.8, indirect 0.15
        return 0.8 * values_at(x) + 0.15 * values_at(x2)

    theta = lambda t: 2 * math.pi * t / seq.period + seq.offset  # noqa: E731
    renders = {"white": transport(torch.ones_like), "cos": transport(lambda t: 0.5 + 0.5 * torch.cos(theta(t))),
               "sin": transport(lambda t: 0.5 + 0.5 * torch.sin(theta(t)))}
    for b in range(seq.bits):
        renders[f"gray{b}"] = transport(lambda t, b=b: gray_code_intensity(t, seq.bits, seq.period)[b])
    renders["complementary"] = transport(torch.zeros_like)
    frames = combine(renders, FrameLayout((3, 12), seq.bits), seq, cam)
    b = cam.projector_black
    for n in (3, 12):
        expect = transport(lambda t: phase_shift_intensity(t, n, seq.period, seq.offset))
        torch.testing.assert_close(frames[f"ps{n}"], b * renders["white"] + (1 - b) * expect)
    inverse = transport(lambda t: gray_code_intensity(t, seq.bits, seq.period, inverse=True))
    torch.testing.assert_close(frames["gray_inverse"], b * renders["white"] + (1 - b) * inverse)
    torch.testing.assert_close(frames["black"][0], b * renders["white"])


def test_bitmaps_follow_the_projector_distortion():
    sim = SimConfig.from_dict({"rig": {"projector_size": [128, 72], "projector_focal_px": 140.0}})
    rig = build_rig(sim.rig, (64, 64))
    x = bitmap_columns(rig.projector)
    w, h = rig.projector.size
    assert x.shape == (h, w)
    # the centre column stays put; k1 > 0 pushes the edges outwards
    assert abs(float(x[h // 2, w // 2]) - w // 2) < 0.5 and float(x[h // 2, 0]) < 0.0
    maps = pattern_bitmaps(rig.projector, sim.sequence, sim.camera)
    assert set(maps) == set(pattern_names(5))
    assert all(0 <= float(m.min()) and float(m.max()) <= 1 for m in maps.values())


def test_resolved_marks_where_the_phase_bends_within_a_pixel():
    from src.simulate.pathtraced.realism import resolved

    ramp = torch.arange(12.0)[None].expand(5, 12) * 0.7  # steep but straight: resolved
    kink = ramp.clone()
    kink[:, 6:] = kink[:, 6:] + torch.arange(6.0) * 0.3  # bends by 0.3 rad at column 6
    assert resolved(ramp)[1:-1, 1:-1].all()
    r = resolved(kink)
    assert not r[2, 6] and r[2, 3] and r[2, 9] and not r[:, 0].any()


@pytest.fixture(scope="module")
def tiny():
    if MISSING is not None:
        pytest.skip(MISSING)
    from src.simulate.pathtraced.render import PathTracedRenderer

    renderer = PathTracedRenderer(SimConfig(), PathTracedConfig(spp=4, ambient_spp=1, variant="scalar_rgb"), (48, 48))
    return renderer, renderer.render(0, 7, direct_share=True)


@needs_mitsuba
def test_render_has_every_capture_of_the_fast_twin(tiny):
    renderer, sample = tiny
    from src.simulate.render import TwinRenderer

    fast = TwinRenderer(SimConfig(), (48, 48)).render(0, [7], bracket_full=True)
    wanted = {k for k in fast if k.split("/")[0] in ("shiny", "diffuse", "bracket_full", "bracket")} | {
        "truth/phase", "truth/depth", "truth/mask", "npr"}
    assert wanted <= set(sample)
    for key in wanted:
        assert tuple(sample[key].shape) == tuple(fast[key].shape[1:]), key
    assert torch.equal(sample["truth/mask"], fast["truth/mask"][0]) or \
        (sample["truth/mask"] != fast["truth/mask"][0]).float().mean() < 0.03  # same scene, same parts
    frames = sample["diffuse/ps12"]
    assert frames.min() >= 0 and frames.max() <= 1 and torch.all(frames * 255 == (frames * 255).round())


@needs_mitsuba
def test_matte_phase_matches_the_truth_where_lit(tiny):
    """The projector, camera and warp line up: the matte 12-step wrapped phase sits on the truth."""
    from src.structured_light.decode import wrapped_phase

    _, s = tiny
    lit = torch.isfinite(s["truth/phase"]) & (s["truth/direct_share"] >= 0.95)
    err = wrapped_phase(s["diffuse/ps12"][None])[0] - s["truth/phase"]
    err = torch.atan2(torch.sin(err), torch.cos(err))[lit]
    assert lit.sum() > 500
    assert abs(float(err.median())) < 0.03 and float((err.abs() < 0.3).float().mean()) > 0.9


@needs_mitsuba
def test_scan_export_round_trip(tiny, tmp_path):
    from src.simulate.export import to_scans
    from src.simulate.pathtraced.dataset import PathTracedDataset
    from src.structured_light.io import read_scan, write_scan

    renderer, sample = tiny
    ds = PathTracedDataset.__new__(PathTracedDataset)  # the renderer above, without a second set-up
    ds.config, ds.renderer, ds.split = renderer.config, renderer, "test"
    shiny, diffuse = to_scans(ds, sample)
    back = read_scan(write_scan(tmp_path / "shiny", shiny))
    assert set(back.phase_shift) == {"ps3", "ps4", "ps12"} and len(back.exposures) == 2
    assert back.truth["phase"].shape == (48, 48)


SUITE = Path(__file__).resolve().parents[1] / "data/suites/pathtraced_validation"
PARTS = ("256x256", "480x640")


def _suite_missing(part: str) -> str | None:
    """Why a part of the validation suite cannot be checked (None: it is complete)."""
    build = "python -m src.generate renderer=pathtraced suite=validation"
    folder = SUITE / part
    if not (folder / "suite.yaml").is_file():
        return f"{folder} not built: {build}"
    import yaml

    wanted = int(yaml.safe_load((folder / "suite.yaml").read_text())["n"])
    built = len(list(folder.glob("*_shiny")))
    return None if built >= wanted else f"{folder}: {built} of {wanted} scans built; finish it with {build}"


@pytest.mark.parametrize("part", [pytest.param(p, marks=pytest.mark.skipif(_suite_missing(p) is not None,
                                                                          reason=_suite_missing(p) or ""))
                                  for p in PARTS])
def test_shiny_regime_on_the_validation_suite(part):
    """The paper's regime on each cached suite part's resolved pixels: 3-step 60-80 %, 12-step 88-98 %."""
    from src.simulate.pathtraced.realism import check, suite_report

    report = suite_report(SUITE / part)
    assert report["scenes"] >= 8
    assert not check(report), check(report)
    assert report["diffuse/ps12/coverage_resolved"] > report["shiny/ps12/coverage"]
