"""Realism: classic decoding must fail on the shiny twin the way it fails on real metal (paper table 1).

Fixed seed, the first 12 test-split scenes at 256x256, default settings, the
issue's accurate coverage (plain N-step over all frames, Gray code with the
complementary bit, B >= 1.5 grey levels, within 0.1 rad of the truth).
"""

from __future__ import annotations

import torch

from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.realism import DIFFUSE_FLOOR, DIFFUSE_MAE, TARGET_BANDS, check, format_report, realism_report

SCENES = 12


def test_classic_decoding_on_the_twin_matches_the_paper_bands(capsys):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ds = SyntheticFringeDataset("test", seed=0, size=(256, 256), n=SCENES)
        report = realism_report((ds.render_batch(range(a, a + 4)) for a in range(0, SCENES, 4)), ds.period)
    finally:
        torch.set_num_threads(threads)
    with capsys.disabled():
        print("\n" + format_report(report))
    assert report["scenes"] == SCENES
    for seq, (lo, hi) in TARGET_BANDS.items():
        assert lo <= report[f"shiny/{seq}/coverage"] <= hi, seq
    assert report["shiny/ps3/coverage"] < report["shiny/ps4/coverage"] < report["shiny/ps12/coverage"]
    assert report["diffuse/ps12/coverage"] >= DIFFUSE_FLOOR
    assert report["diffuse/ps12/mae"] <= DIFFUSE_MAE
    assert check(report) == []
    assert 5.0 < report["npr_share"] < 60.0  # the shiny twin has non-phase regions, but not everywhere


def test_the_knobs_move_coverage_the_documented_way():
    """Brighter metal lobes lose more pixels to saturation; a matte-ish metal loses few."""
    def coverage(overrides):
        ds = SyntheticFringeDataset("test", seed=0, size=(96, 96), n=4, config=overrides)
        return realism_report([ds.render_batch(range(4))], ds.period, steps=(3,))["shiny/ps3/coverage"]

    base = coverage(None)
    assert coverage({"material": {"specular": [3.0, 4.0]}}) < base
    assert coverage({"material": {"specular": [0.0, 0.05], "albedo": [0.5, 0.6]}}) > base
