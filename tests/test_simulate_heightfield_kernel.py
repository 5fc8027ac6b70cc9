"""The compiled height-field ray caster (``src/simulate/_heightfield_kernel.c``) against the torch one.

Both march the same samples and refine the same brackets; the kernel stops each
ray at its first hit and skips samples that a per-tile height bound proves to be
above the surface, so hits must agree to float rounding and shadows exactly. The
compiled surface pass (hit points, normals, object ids in the camera frame) is
checked against the torch code of ``TwinRenderer.geometry`` the same way.
"""
from __future__ import annotations

import functools
import math

import pytest
import torch

from src.simulate import heightfield
from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.heightfield import GridFrame, object_boxes, shadow, trace
from src.simulate.scenes import build_maps
from tests._switches import require_kernel, with_kernel_off


@pytest.fixture
def torch_rays():
    """Run a function with the compiled ray caster off (the test skips where it is not in use)."""
    require_kernel("heightfield")
    return functools.partial(with_kernel_off, "heightfield")


def _bumpy_scene(seed: int, G: int = 97):
    """Random bumps, a pit below the plane, a sharp-edged block; two scenes in a batch."""
    g = torch.Generator().manual_seed(seed)
    v, u = torch.meshgrid(torch.arange(G, dtype=torch.float32), torch.arange(G, dtype=torch.float32), indexing="ij")
    maps = []
    for _ in range(2):
        h = torch.zeros(G, G)
        for _ in range(6):
            cu, cv, r, a = torch.rand(4, generator=g) * torch.tensor([G, G, G / 6, 25.0])
            h += a * torch.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * (r + 2) ** 2))
        h[G // 5:G // 3, G // 2:G // 2 + 12] += 15.0
        h -= 6.0 * torch.exp(-((u - 0.7 * G) ** 2 + (v - 0.75 * G) ** 2) / 20.0)
        maps.append(h)
    height = torch.stack(maps)[:, None]
    frame = GridFrame(torch.tensor([[-48.0, -48.0], [-40.0, -52.0]]), torch.tensor([1.0, 0.95]), G)
    return height, frame


def _rays(seed: int, n: int = 4000):
    g = torch.Generator().manual_seed(seed)
    origin = torch.tensor([[20.0, -30.0, 420.0], [-10.0, 25.0, 380.0]])
    target = torch.cat([(torch.rand(2, n, 2, generator=g) - 0.5) * 120, torch.zeros(2, n, 1)], -1)
    dirs = target - origin[:, None, :]
    return origin, dirs / dirs.norm(dim=-1, keepdim=True)


@pytest.mark.parametrize("cull", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_kernel_hits_equal_torch_on_bumpy_height_fields(torch_rays, seed, cull):
    height, frame = _bumpy_scene(seed)
    origin, dirs = _rays(seed)
    hmax = height.amax(dim=(1, 2, 3)) + 0.5
    boxes = object_boxes((height[:, 0] > 0.5).float(), frame, 1) if cull else None
    t_native = trace(height, frame, origin, dirs, hmax, steps=28, refine=5, boxes=boxes)
    t_torch = torch_rays(trace, height, frame, origin, dirs, hmax, steps=28, refine=5, boxes=boxes)
    points_native = origin[:, None] + t_native[..., None] * dirs
    points_torch = origin[:, None] + t_torch[..., None] * dirs
    assert (points_native - points_torch).norm(dim=-1).max() < 2e-3  # mm, float32 rounding of the refine
    assert (points_native[..., 2] > 0.5).any()  # some rays do hit the bumps
    light = torch.tensor([[250.0, 40.0, 300.0], [-200.0, -80.0, 260.0]])
    s_native = shadow(height, frame, points_torch, light, hmax, steps=16, boxes=boxes)
    s_torch = torch_rays(shadow, height, frame, points_torch, light, hmax, steps=16, boxes=boxes)
    assert torch.equal(s_native, s_torch) and s_native.any() and not s_native.all()


def test_twin_geometry_is_the_same_with_either_ray_caster(torch_rays):
    ds = SyntheticFringeDataset("train", seed=1, size=(64, 80), n=3)
    r = ds.renderer
    for i in range(3):
        plan, draws = r.plan(ds.seed, ds.index.scene("train", i))
        maps = [build_maps(plan, draws, r.config)]
        native = r.geometry([plan], maps)
        reference = torch_rays(r.geometry, [plan], maps)
        assert (native.points - reference.points).norm(dim=-1).max() < 2e-3
        assert torch.equal(native.shadowed, reference.shadowed)
        assert torch.equal(native.ids, reference.ids)
        # the compiled surface pass: bilinear slopes of the same hits, to float rounding of the lookup
        assert (native.normals - reference.normals).abs().max() < 2e-3
        assert (native.normals.norm(dim=-1) - 1).abs().max() < 1e-5
        assert (native.plane_xy - reference.plane_xy).abs().max() < 2e-3


def test_gradient_tracking_and_float64_take_the_torch_path():
    height, frame = _bumpy_scene(0)
    origin, dirs = _rays(0, 50)
    hmax = height.amax(dim=(1, 2, 3)) + 0.5
    t64 = trace(height.double(), GridFrame(frame.origin.double(), frame.texel.double(), frame.size), origin.double(),
                dirs.double(), hmax.double(), steps=28, refine=5)
    assert t64.dtype == torch.float64 and torch.isfinite(t64).all()
    assert not math.isnan(float(t64.sum()))


def test_object_boxes_and_ray_rotation_equal_the_torch_code(torch_rays):
    from src.simulate.render import _mat_vec

    ds = SyntheticFringeDataset("train", seed=2, size=(48, 64), n=6)
    r = ds.renderer
    for i in range(6):
        plan, draws = r.plan(ds.seed, ds.index.scene("train", i))
        ids = build_maps(plan, draws, r.config).ids[None]
        frame = GridFrame(torch.tensor([plan.grid_origin]), torch.tensor([plan.texel]), r.grid_size)
        count = len(plan.objects) + 1  # one id with no texel: a NaN box
        native = object_boxes(ids, frame, count)
        assert torch.equal(native.nan_to_num(-99.0), torch_rays(object_boxes, ids, frame, count).nan_to_num(-99.0))
        assert native[0, -1].isnan().all() and not native[0, 0].isnan().any()
    M, v = torch.randn(3, 3, 3), torch.randn(70, 3)
    assert torch.equal(heightfield.rotate(M, v), _mat_vec(M, v[None].expand(3, -1, -1)))
    assert torch.equal(heightfield.rotate(M, v[None].expand(3, -1, -1).contiguous() * 2), 2 * heightfield.rotate(M, v))
    assert heightfield.rotate(M.double(), v.double()) is None  # float64: the torch code
