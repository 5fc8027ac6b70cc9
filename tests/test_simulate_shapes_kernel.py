"""The compiled object maps (``src/simulate/_shapes_kernel.c``) against the torch code of shapes, textures and scenes.

The kernel evaluates every family's height field in one pass per window and
paints the object's materials, id and machining marks in another; libm's
transcendental functions stand in for torch's, so heights, textures and maps
must agree with the torch reference to float rounding, on objects the kernel was
not written against (fresh parameter draws of every family and kind).
"""
from __future__ import annotations

import copy
import functools
import math

import pytest
import torch

from src.simulate import scenes, shapes, textures
from src.simulate.config import SimConfig
from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.draw import Draw
from src.simulate.shapes import FAMILIES
from tests._switches import require_kernel, with_kernel_off


@pytest.fixture
def torch_shapes():
    """Run a function with the compiled object maps off (the test skips where they are not in use)."""
    require_kernel("shapes")
    return functools.partial(with_kernel_off, "shapes")


def _objects(per_kind: int = 6, seed: int = 11):
    """``per_kind`` fresh parameter draws of every family kind (blade, cassette, spur, shaft, disc, block, freeform)."""
    d = Draw(torch.Generator().manual_seed(seed))
    found: dict[str, list] = {}
    kinds = {"blade": [""], "gear": ["cassette", "spur"], "machined": ["shaft", "disc", "block"], "freeform": [""]}
    while any(len(found.get(f"{f}/{k}", [])) < per_kind for f, ks in kinds.items() for k in ks):
        for family in kinds:
            params = FAMILIES[family].draw(d, d.uniform(20.0, 60.0), d.uniform(4.0, 15.0))
            found.setdefault(f"{family}/{params.get('kind', '')}", []).append((family, params, d.angle()))
    return [o for group in found.values() for o in group[:per_kind]]


def _window_coordinates(family: str, params: dict, yaw: float, texel: float = 0.2):
    """Object coordinates of a square window around the object, rotated by ``yaw`` (as build_maps does)."""
    half = math.hypot(*FAMILIES[family].extent(params)) * 1.05 + 2 * texel
    steps = torch.arange(int(2 * half / texel) + 1, dtype=torch.float32) * texel - half
    wy, wx = torch.meshgrid(steps, steps, indexing="ij")
    c, s = math.cos(yaw), math.sin(yaw)
    return c * wx + s * wy, -s * wx + c * wy


def test_compiled_surfaces_equal_the_torch_families(torch_shapes):
    for family, params, yaw in _objects():
        x, y = _window_coordinates(family, params, yaw)
        reference, ref_field = torch_shapes(shapes.surface, family, x, y, params)
        height, field = shapes.surface(family, x, y, params)
        name = f"{family}/{params.get('kind', '')}"
        assert height.shape == reference.shape and height.dtype == torch.float32
        tol = 2e-4 * max(1.0, float(reference.max()))  # libm vs torch transcendental functions
        off = (height - reference).abs() > tol
        # a texel on a feature's exact edge (a hole, a tooth flank) may fall on the other side
        assert float(off.float().mean()) <= 1e-3, f"{name}: {int(off.sum())} texels differ"
        assert float(((height > 0) != (reference > 0)).float().mean()) <= 1e-3, name
        assert (ref_field is None) == (field is None), name
        if field is not None:
            assert (field - ref_field).abs().max() < 1e-4 * max(1.0, float(ref_field.abs().max())), name


def test_compiled_object_maps_equal_the_torch_ones(torch_shapes):
    config = SimConfig()
    for mesh_objects in (False, True):
        ds = SyntheticFringeDataset("test", seed=9, size=(96, 112), n=60)
        r = ds.renderer
        for i in range(10):
            plan, d = r.plan(9, ds.index.scene("test", i))
            reference = torch_shapes(scenes.build_maps, plan, copy.deepcopy(d), config, mesh_objects=mesh_objects)
            maps = scenes.build_maps(plan, copy.deepcopy(d), config, mesh_objects=mesh_objects)
            assert torch.equal(maps.ids, reference.ids), i
            for c, name in enumerate(scenes.CHANNELS):
                tol = 1e-3 * max(1.0, float(reference.maps[c].abs().max()))
                off = (maps.maps[c] - reference.maps[c]).abs() > tol
                assert float(off.float().mean()) <= 1e-3, f"scene {i} channel {name}: {int(off.sum())} texels differ"
            assert maps.hmax == pytest.approx(reference.hmax, rel=1e-4, abs=1e-5)


def test_compiled_textures_equal_the_torch_ones(torch_shapes):
    for shape, channels, count in (((37, 53), 4, 5), ((384, 384), 1, 0), ((1, 9), 2, 3)):
        noise = textures.value_noise(Draw(torch.Generator().manual_seed(3)), shape, channels=channels)
        reference = torch_shapes(textures.value_noise, Draw(torch.Generator().manual_seed(3)), shape, channels=channels)
        assert noise.shape == reference.shape == (channels, *shape)
        assert (noise - reference).abs().max() < 1e-5
        scratches = textures.scratch_map(Draw(torch.Generator().manual_seed(4)), shape, count)
        ref_scratches = torch_shapes(textures.scratch_map, Draw(torch.Generator().manual_seed(4)), shape, count)
        assert torch.equal(scratches, ref_scratches)
        assert int(scratches.sum()) > 0 or count == 0


def test_outside_the_kernel_takes_the_torch_path():
    x = torch.zeros(4, 4, requires_grad=True)
    params = FAMILIES["freeform"].draw(Draw(torch.Generator().manual_seed(1)), 30.0, 8.0)
    with torch.enable_grad():
        height, _ = shapes.surface("freeform", x, torch.zeros(4, 4), params)
    assert height.requires_grad  # the torch code ran (the kernel cannot take gradients)
    assert not shapes.KERNEL.accepts(torch.zeros(3, dtype=torch.float64))


def test_the_c_side_refuses_bad_sizes_it_receives():
    """The C entry points check the counts they are given (no buffer is read: the checks come first)."""
    module = require_kernel("shapes").module
    with pytest.raises(ValueError, match="bad family"):
        module.surface(99, 1, 1, 1, 1, 1, 1, 1)
    with pytest.raises(ValueError, match="bad window"):
        module.paint(1, 1, 8, 4, 4, 6, 6, 1, 0, 1, 1, *[0.5] * 10, 1)  # window past the 8 x 8 grid
    params = torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64)  # a shaft of 3 segments, but no segment values
    x = torch.zeros(4)
    with pytest.raises(ValueError, match="needs 12 parameters"):
        module.surface(3, params.data_ptr(), 3, x.data_ptr(), x.data_ptr(), 4, x.data_ptr(), x.data_ptr())
    with pytest.raises(ValueError, match="no compiled surface"):
        shapes._pack("teapot", {})


# ----------------------------------------------------------------------------- heap reuse (heap.py)

def test_renders_reuse_freed_memory_instead_of_faulting_it_in_again():
    import resource
    import sys

    from src.simulate.heap import retain_freed_memory

    if not sys.platform.startswith("linux"):
        pytest.skip("glibc malloc tuning is Linux-only")
    ds = SyntheticFringeDataset("train", seed=2, size=(128, 128), n=6, frames_dtype=torch.uint8)
    assert retain_freed_memory()  # the renderer switched it on (glibc)
    for i in range(2):  # warm-up: the heap grows to a render's peak once
        ds[i]
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for i in range(2, 6):
        ds[i]
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 4
    # without reuse every scene faults its temporaries in anew: about 1160 pages at 128 x 128
    assert faults < 300, f"{faults:.0f} page faults per scene"


def test_heap_reuse_can_be_switched_off():
    import subprocess
    import sys

    code = "from src.simulate.heap import retain_freed_memory; print(retain_freed_memory())"
    env = {**__import__("os").environ, "SHINYSCAN_RETAIN_HEAP": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_objects_past_the_kernels_tables_take_the_torch_path(torch_shapes):
    d = Draw(torch.Generator().manual_seed(5))
    params = FAMILIES["freeform"].draw(d, 30.0, 8.0)
    params["lobes"] = params["lobes"] * 17  # 17+ lobes: more than the kernel's table holds
    x, y = _window_coordinates("freeform", params, 0.3)
    assert not shapes._fits_the_kernel("freeform", params)
    height, _ = shapes.surface("freeform", x, y, params)
    assert torch.equal(height, torch_shapes(shapes.surface, "freeform", x, y, params)[0])
