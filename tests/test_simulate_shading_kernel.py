"""The compiled CPU shading (``src/simulate/_shading_kernel.c``) and pattern stage against the torch references.

Shading: materials, GGX lobe, falloff, projector coordinate and visibility per
pixel, the model of ``TwinRenderer.shade``. The kernel's arithmetic order differs
from torch's in places (torch's ``pow`` is a library call), so the maps must agree
to float rounding and the lit set exactly. Patterns: ``sensor.patterns_native``
against ``fringes.pattern_stack`` (the kernel's erf is a polynomial).
"""
from __future__ import annotations

import math

import pytest
import torch

from src.simulate import fringes, heightfield, sensor, shading, shapes
from src.simulate.config import SimConfig
from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.scenes import build_maps
from tests._switches import ON_OFF, kernel_setting, require_kernel, with_kernel_off

FIELDS = ("shiny", "shiny_ambient", "diffuse", "diffuse_ambient")


def _torch_shade(renderer, plans, maps, geo):
    return with_kernel_off("shading", renderer.shade, plans, maps, geo)


def _scenes(config=None, n=4, size=(72, 96), seed=3):
    ds = SyntheticFringeDataset("train", seed=seed, size=size, n=n, config=config)
    r = ds.renderer
    for i in range(n):
        plan, draws = r.plan(ds.seed, ds.index.scene("train", i))
        maps = [build_maps(plan, draws, r.config)]
        yield r, [plan], maps, r.geometry([plan], maps)


@pytest.mark.parametrize("config", [None, {"rig": {"projector_dist": [0.05, -0.02, 0.001, -0.002, 0.01]}}],
                         ids=["default", "tangential-distortion"])
def test_compiled_shading_equals_the_torch_shading(config):
    require_kernel("shading")
    lobe_seen = False
    for r, plans, maps, geo in _scenes(config):
        native = r.shade(plans, maps, geo)
        reference = _torch_shade(r, plans, maps, geo)
        lit, lit_ref = ~native.projector_x.isnan(), ~reference.projector_x.isnan()
        assert torch.equal(lit, lit_ref)
        assert lit.float().mean() > 0.5  # a real scene: most pixels see the projector
        assert torch.allclose(native.projector_x[lit], reference.projector_x[lit], rtol=0, atol=1e-3)
        for name in FIELDS:
            a, b = getattr(native, name), getattr(reference, name)
            scale = b.abs().amax().clamp(min=1e-6)
            # at a smooth metal's GGX peak, D ~ 1 / (pi alpha^2) amplifies the rounding of cos_h ~1 / alpha^2:
            # ulp-level differences in the vectors become ~1e-4 relative there
            assert ((a - b).abs() <= 2e-4 * b.abs() + 1e-6 * scale).all(), name
            assert ((a - b).abs() <= 2e-6 * b.abs() + 1e-6 * scale).float().mean() > 0.99, name
        lobe_seen |= bool((native.shiny > 5 * native.diffuse + 1.0).any())
    assert lobe_seen  # the specular lobe is evaluated, not just the diffuse part


def test_shading_outside_the_kernel_takes_the_torch_path():
    r, plans, maps, geo = next(_scenes(n=1))
    geo.points = geo.points.double()
    assert not shading.KERNEL.accepts(geo.points, geo.normals)
    geo.points = geo.points.float().requires_grad_(True)
    with torch.enable_grad():
        assert not shading.KERNEL.accepts(geo.points, geo.normals)


def test_bad_shapes_are_refused():
    r, plans, maps, geo = next(_scenes(n=1))
    args = (geo.points, geo.normals, geo.plane_xy, geo.ids, geo.shadowed, geo.maps[:, 3:], geo.frame.scale,
            geo.frame.shift, torch.zeros(1), torch.ones(1), torch.zeros(1), r.centre.float(), 420.0, r.rig)
    with pytest.raises(ValueError, match=r"normals must be \(B, N, 3\)"):  # points bind N first
        shading.shade_native(geo.points[:, :-1], *args[1:])
    with pytest.raises(ValueError, match=r"materials must be \(B, 6, G, G\)"):
        shading.shade_native(*args[:5], geo.maps[:, 2:], *args[6:])


# ----------------------------------------------------------------------------- patterns

def _pattern_inputs(seed=0, B=2, H=40, W=56, period=40.0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(B, H, W, generator=g) * period * 32
    x[0, :4] = torch.arange(4 * W, dtype=torch.float32).view(4, W) * (period / 8)  # exactly on stripe edges
    x[1, 0] = -0.5  # the projector's first column
    sigma = torch.rand(B, H, W, generator=g) * 3
    sigma[0, 5] = 0.0  # a sharp pattern (sigma clamped to 1e-6)
    return x, sigma


@pytest.mark.parametrize("gamma", [1.0, 2.2])
def test_compiled_patterns_equal_pattern_stack(gamma):
    require_kernel("sensor")
    cam = SimConfig.from_dict({"camera": {"gamma": gamma}}).camera
    layout = fringes.FrameLayout((3, 4, 12), 5)
    period, offset = 40.0, 0.3
    x, sigma = _pattern_inputs(period=period)
    names = [n for n, _ in layout.entries]
    reference = fringes.pattern_stack(x, sigma, layout, period, offset)
    pixels = sensor.pattern_pixels(x, sigma, fringes.fringe_phasor(x, fringes.blur_contrast(sigma, period), period,
                                                                   offset), period)
    stack = sensor.patterns_native(pixels, [v for n in names for v in fringes.frame_descriptors(layout, n, period)],
                                   period, cam)
    expected = torch.cat([sensor.emission(reference[n], cam) for n in names], 1)
    assert stack.shape == expected.shape
    assert (stack - expected).abs().max() < 1e-6
    soft = reference["gray"]
    assert ((soft > 0.01) & (soft < 0.99)).any()  # blurred edges are in the test


def test_unknown_capture_has_no_descriptor():
    with pytest.raises(ValueError, match="unknown capture 'ps5'"):
        fringes.frame_descriptors(fringes.FrameLayout((3, 4), 5), "ps5", 40.0)
    with pytest.raises(ValueError, match="unknown capture"):
        fringes.frame_descriptors(fringes.FrameLayout((3, 4), 5), "bogus", 40.0)


def test_patterns_refuse_bad_maps():
    x, sigma = _pattern_inputs()
    pixels = sensor.pattern_pixels(x, sigma, (x, x), 40.0)
    with pytest.raises(TypeError, match="gray_code must be torch.int32, got torch.int64"):
        sensor.patterns_native(pixels._replace(gray_code=pixels.gray_code.long()), [3.0, 1.0, 0.0, 0.0], 40.0,
                               SimConfig().camera)
    with pytest.raises(ValueError, match="4 floats per frame"):
        sensor.patterns_native(pixels, [3.0, 1.0], 40.0, SimConfig().camera)


def test_the_c_side_refuses_unknown_descriptors():
    """A descriptor of no known kind, or a Gray bit past an int32 code: refused by the kernel itself."""
    module = require_kernel("sensor").module
    out, maps, code = torch.empty(1, 1, 2, 2), torch.zeros(1, 2, 2), torch.zeros(1, 2, 2, dtype=torch.int32)
    for bad in ((1.0, 40.0, 4.0, 0.0), (7.0, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0, 0.0)):
        with pytest.raises(ValueError, match="unknown descriptor"):
            module.patterns(out.data_ptr(), *(maps.data_ptr(),) * 4, code.data_ptr(), 1, 1, 4, bad, 40.0, 1.0, 1)


# ----------------------------------------------------------------------------- whole renders

def _render(size=(56, 72), n=3, **switches):
    previous = {k: fn(v) for k, (fn, v) in switches.items()}
    try:
        ds = SyntheticFringeDataset("train", seed=5, size=size, n=n, noise=False)
        return [ds[i] for i in range(n)]
    finally:
        for k, (fn, _) in switches.items():
            fn(previous[k])


def test_noise_free_renders_agree_with_every_compiled_stage_off():
    for name in ("sensor", "shading", "heightfield", "shapes"):
        require_kernel(name)
    native = _render()
    reference = _render(images=(sensor.set_native_sensor, False), shade=(shading.set_native_shading, False),
                        rays=(heightfield.set_native_rays, False), objects=(shapes.set_native_shapes, False))
    differing = total = 0
    for a, b in zip(native, reference):
        for key, value in b.items():
            if key.startswith(("shiny/", "diffuse/", "bracket/")) and key != "bracket/times":
                d = (a[key] - value).abs()
                assert d.max() <= 1 / 255 + 1e-7, key  # one grey level at most, where a value sits on a step
                differing += int((d > 0).sum())
                total += d.numel()
            elif key == "truth/phase":
                both = ~(a[key].isnan() | value.isnan())
                assert torch.equal(a[key].isnan(), value.isnan())
                assert (a[key][both] - value[both]).abs().max() < 1e-3 * 2 * math.pi / 40 * 50
            elif key in ("truth/mask", "truth/ids", "npr", "family", "index"):
                assert torch.equal(a[key], value), key
    assert differing <= 1e-4 * total, f"{differing} of {total} bytes differ"


@ON_OFF
def test_uint8_frames_are_the_levels_of_the_float_frames(kernel_on):
    with kernel_setting("sensor", kernel_on):
        ds = SyntheticFringeDataset("train", seed=4, size=(40, 48), n=1)
        levels = SyntheticFringeDataset("train", seed=4, size=(40, 48), n=1, frames_dtype=torch.uint8)[0]
        floats = ds[0]
    for key, value in floats.items():
        if key.startswith(("shiny/", "diffuse/")) or key in ("bracket/ps4", "bracket/gray"):
            assert levels[key].dtype == torch.uint8
            assert torch.equal(levels[key].float() / 255, value), key
        elif isinstance(value, torch.Tensor) and value.is_floating_point():
            assert torch.equal(levels[key].nan_to_num(-1), value.nan_to_num(-1)), key


def test_frames_dtype_is_checked():
    with pytest.raises(ValueError, match="frames_dtype"):
        SyntheticFringeDataset("train", n=1, frames_dtype=torch.float16)


def test_dataloader_workers_hand_over_the_same_sample_in_shared_memory():
    from torch.utils.data import DataLoader

    ds = SyntheticFringeDataset("train", seed=6, size=(40, 48), n=2)
    here = [ds[i] for i in range(2)]
    loader = DataLoader(ds, batch_size=None, num_workers=1)
    for mine, theirs in zip(here, loader):
        assert mine.keys() == theirs.keys()
        for key, value in mine.items():
            assert torch.equal(value.nan_to_num(-1), theirs[key].nan_to_num(-1)), key
            assert theirs[key].is_shared()


def test_the_render_stream_names_every_stage_that_decides_the_bytes():
    from src.data.synthetic import SyntheticScenes

    for name in ("sensor", "shading", "heightfield", "shapes"):
        require_kernel(name)
    scenes = SyntheticScenes(n=4, size=(32, 32), cache="none")
    compiled, key = scenes.renderer.noise_stream, scenes.fingerprint(None)
    assert compiled == "compiled-xoshiro128+-box-muller-v2/rays-compiled/shading-compiled/shapes-compiled"
    for switch, name in ((shading.set_native_shading, "shading-torch"), (shapes.set_native_shapes, "shapes-torch")):
        previous = switch(False)
        try:
            assert name in scenes.renderer.noise_stream
            assert scenes.fingerprint(None) != key  # a disk cache rendered by other code is not reused
        finally:
            switch(previous)
    assert scenes.fingerprint(None) == key
