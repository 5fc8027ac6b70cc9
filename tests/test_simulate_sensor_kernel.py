"""The compiled image-formation stage (``src/simulate/_sensor_kernel.c``) against the torch one.

Noise-free, both give the same bytes from the same patterns (whole renders, whose
patterns the kernel computes too, are compared in test_simulate_shading_kernel.py).
With noise, the kernel draws from its own
per-frame streams, so the test checks what the noise must be: zero-mean, the
stated variance ``(gain read)^2 + gain shot I``, Gaussian, and independent across
pixels and frames; and that a frame's bytes depend only on its seed.
"""
from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from src.simulate import sensor
from src.simulate.config import SimConfig
from src.simulate.dataset import SyntheticFringeDataset
from tests._switches import require_kernel

CAM = SimConfig().camera


@pytest.fixture
def compiled():
    """The test needs the compiled stage (it skips where the stage is not in use)."""
    return require_kernel("sensor")


def _inputs(seed=0, B=2, F=5, H=48, W=80):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, F, H, W, generator=g), torch.rand(B, 1, H, W, generator=g) * 300,
            torch.rand(B, 1, H, W, generator=g) * 20)


def test_noise_free_kernel_equals_the_torch_stage_byte_for_byte(compiled):
    E, s, a = _inputs()
    reference = torch.empty_like(E)
    sensor.expose_into(reference, s, a, E)
    sensor.finish(reference, None, CAM.gain, CAM)
    out = torch.empty_like(E)
    sensor.form_frames_native(out, s, a, E, None, CAM.gain, CAM)
    assert torch.equal(out, reference)
    assert out.max() == 1.0 and out.min() == 0.0  # clipped both ways


@pytest.mark.parametrize("gain,level", [(1.0, 100.0), (2.0, 30.0), (1.0, 4.0)])
def test_noise_has_the_stated_gaussian_statistics(gain, level, compiled):
    B, F, H, W = 1, 4, 256, 256
    E = torch.zeros(B, F, H, W)
    s, a = torch.zeros(B, 1, H, W), torch.full((B, 1, H, W), level)
    out = torch.empty_like(E)
    sensor.form_frames_native(out, s, a, E, [1234], gain, CAM)
    noise = out * 255 - level
    expected = math.sqrt((gain * CAM.read_noise) ** 2 + gain * CAM.shot_noise * level)
    if level - 4 * expected > 0:  # no clipping at 0: plain statistics
        assert abs(noise.mean().item()) < 0.02
        assert noise.std().item() == pytest.approx(math.sqrt(expected**2 + 1 / 12), rel=0.02)  # + rounding
    flat = noise.flatten()
    pixel_lag = torch.corrcoef(torch.stack([flat[:-1], flat[1:]]))[0, 1]
    frame_lag = torch.corrcoef(torch.stack([noise[0, 0].flatten(), noise[0, 1].flatten()]))[0, 1]
    assert abs(pixel_lag) < 0.01 and abs(frame_lag) < 0.01


def test_normals_are_standard_gaussian(compiled):
    """Unquantised shape of the draws: a wide read noise makes the rounding negligible."""
    B, F, H, W = 1, 4, 256, 256
    out = torch.empty(B, F, H, W)
    sensor.form_frames_native(out, torch.zeros(B, 1, H, W), torch.full((B, 1, H, W), 127.5), torch.zeros(B, F, H, W),
                              [99], 1.0, dataclasses.replace(CAM, read_noise=20.0, shot_noise=0.0))
    z = ((out * 255 - 127.5) / 20).flatten().double()
    assert abs(z.mean()) < 0.01 and z.std().item() == pytest.approx(1.0, rel=0.01)
    kurtosis = ((z - z.mean()) ** 4).mean() / z.var() ** 2
    assert kurtosis.item() == pytest.approx(3.0, abs=0.05)
    # Tails: about 4.6 % beyond 2 sigma, 0.27 % beyond 3 sigma.
    assert (z.abs() > 2).double().mean().item() == pytest.approx(0.0455, rel=0.05)
    assert (z.abs() > 3).double().mean().item() == pytest.approx(0.0027, rel=0.15)


def test_a_frame_depends_only_on_its_seed_and_index(compiled):
    E, s, a = _inputs(B=2, F=6)
    full = torch.empty_like(E)
    sensor.form_frames_native(full, s, a, E, [7, 8], CAM.gain, CAM)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        again = torch.empty_like(E)
        sensor.form_frames_native(again, s, a, E, [7, 8], CAM.gain, CAM)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(again, full)
    one = torch.empty_like(E[1:])
    sensor.form_frames_native(one, s[1:], a[1:], E[1:], [8], CAM.gain, CAM)  # item 1 alone
    assert torch.equal(one, full[1:])
    other = torch.empty_like(E)
    sensor.form_frames_native(other, s, a, E, [7, 9], CAM.gain, CAM)
    assert torch.equal(other[0], full[0]) and not torch.equal(other[1], full[1])
    assert not torch.equal(full[0, 0], full[0, 1])  # frames of one group have their own streams


def test_bad_layouts_are_refused():
    E, s, a = _inputs()
    with pytest.raises(ValueError, match=r"s must be \(B, 1, H, W\) with B=2"):
        sensor.form_frames_native(torch.empty_like(E), s[:1], a, E, None, CAM.gain, CAM)
    with pytest.raises(ValueError, match="contiguous"):
        sensor.form_frames_native(torch.empty(2, 5, 80, 48).transpose(-1, -2), s, a, E, None, CAM.gain, CAM)
