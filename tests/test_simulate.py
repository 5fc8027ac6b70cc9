"""Digital twin: config, splits, rig, patterns, reflectance, sensor, tracing, dataset contract, determinism."""

from __future__ import annotations

import hashlib
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from src.simulate.config import ConfigError, SimConfig
from src.simulate.dataset import SyntheticFringeDataset
from src.simulate.fringes import FrameLayout, pattern_stack, phase_shift_stack, stripe_edge_distance
from src.simulate.heightfield import GridFrame, object_boxes, shadow, trace
from src.simulate.reference import form_images_numpy
from src.simulate.reflectance import fresnel_schlick, ggx_distribution, shading
from src.simulate.rig import build_rig, projector_centre
from src.simulate.scenes import build_maps
from src.simulate.seeding import SceneIndex, SplitError
from src.simulate.sensor import finish
from src.structured_light import geometry
from src.structured_light.patterns import gray_code_intensity, phase_shift_intensity

ROOT = Path(__file__).resolve().parent.parent
SIZE = (48, 64)  # non-square on purpose


@pytest.fixture(scope="module")
def dataset():
    return SyntheticFringeDataset("train", seed=3, size=SIZE, n=4)


@pytest.fixture(scope="module")
def sample(dataset):
    return dataset[0]


# ----------------------------------------------------------------------------- config


def test_config_defaults_match_the_hydra_group():
    on_disk = yaml.safe_load((ROOT / "conf/simulate/default.yaml").read_text())
    assert on_disk == SimConfig().to_dict()
    assert SimConfig.from_dict(on_disk) == SimConfig()


@pytest.mark.parametrize("bad, key", [
    ({"camera": {"exposure": 0.0}}, "simulator.camera.exposure"),
    ({"camera": {"exposure": -1.0}}, "simulator.camera.exposure"),
    ({"camera": {"bracket": [0.5, 0.0]}}, "simulator.camera.bracket[1]"),
    ({"camera": {"exposur": 1.0}}, "exposur"),
    ({"material": {"roughness": [0.5, 0.1]}}, "simulator.material.roughness"),
    ({"scene": {"families": ["spoon"]}}, "simulator.scene.families"),
    ({"scene": {"plane_distance": [600.0, 700.0]}}, "simulator.scene.plane_distance"),
    ({"sequence": {"bits": 4}}, "simulator.sequence.bits"),
    ({"scene": {"objects": [True, 2]}}, "simulator.scene.objects"),
])
def test_config_errors_name_the_key(bad, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        SimConfig.from_dict(bad)


# ----------------------------------------------------------------------------- splits


def test_scene_index_splits_are_disjoint_and_70_20_10():
    index = SceneIndex()
    scenes = {name: [index.scene(name, i) for i in range(300)] for name in ("train", "val", "test")}
    assert not set(scenes["train"]) & set(scenes["test"]) and not set(scenes["val"]) & set(scenes["test"])
    for name, ids in scenes.items():
        assert all(index.local(g) == (name, i) for i, g in enumerate(ids))
    counts = {n: sum(index.split_of(g) == n for g in range(1000)) for n in ("train", "val", "test")}
    assert counts == {"train": 700, "val": 200, "test": 100}


def test_split_without_scenes_is_an_error():
    with pytest.raises(SplitError, match="'val' has no scenes"):
        SyntheticFringeDataset("val", size=SIZE, n=2, splits={"train": 0.9, "val": 0.0, "test": 0.1})
    with pytest.raises(SplitError, match="unknown"):
        SyntheticFringeDataset("holdout", size=SIZE, n=2)
    with pytest.raises(SplitError, match="at least one sample"):
        SyntheticFringeDataset("test", size=SIZE, n=0)


# ----------------------------------------------------------------------------- rig


def test_rig_is_the_paper_bench_scaled():
    rig = build_rig(SimConfig().rig, (256, 256))
    assert rig.camera.size == (256, 256) and rig.projector.size == (1280, 720)
    assert rig.camera.K[0, 0].item() == pytest.approx(12 / 0.0045 * 256 / 1240)
    assert projector_centre(rig).tolist() == pytest.approx([160.0, 0.0, 0.0], abs=1e-9)
    # the optical axes cross at the working distance: that point is the projector's principal point
    uv = geometry.project(rig.projector, torch.tensor([[0.0, 0.0, 420.0]], dtype=torch.float64), rig.R, rig.T)
    assert uv[0].tolist() == pytest.approx([639.5, 359.5], abs=1e-6)


# ----------------------------------------------------------------------------- patterns


def test_phase_shift_stack_equals_the_core_patterns():
    x = torch.linspace(0, 1279, 4000).view(1, 40, 100)
    fast = phase_shift_stack(x, torch.ones_like(x), (3, 4, 12), 40.0, offset=0.3)
    core = torch.cat([phase_shift_intensity(x, n, 40.0, 0.3) for n in (3, 4, 12)], dim=-3)
    assert (fast - core).abs().max() < 2e-5


def test_blurred_gray_code_edges_sit_on_the_core_transitions():
    x = torch.arange(0, 1280, 0.25).view(1, 1, -1)
    sharp = gray_code_intensity(x, 5, 40.0)[0, :, 0]  # (5, N)
    for b in range(5):
        flips = torch.nonzero(sharp[b, 1:] != sharp[b, :-1]).squeeze(1)
        dist = stripe_edge_distance(x[0, 0, flips + 1], 40.0 * 2 ** (4 - b))
        assert flips.numel() > 0 and dist.max() <= 0.25 + 1e-6
    soft = pattern_stack(x, torch.full_like(x, 1.0), FrameLayout((3,), 5), 40.0)
    gray = soft["gray"][0, :, 0]
    assert torch.allclose(soft["gray_inverse"], 1 - soft["gray"])
    r = torch.remainder(x[0, 0], 40.0)
    far = torch.minimum(r, 40.0 - r) > 4  # 4 sigma from every edge (all edges sit on multiples of the period)
    assert torch.allclose(gray[:, far], sharp[:, far], atol=1e-4)
    near = (torch.minimum(r, 40.0 - r) < 0.3) & (x[0, 0] > 1) & (x[0, 0] < 1279)  # inner edges only
    assert ((gray[:, near] - 0.5).abs() < 0.45).any(0).all()  # every edge is softened by one bit


# ----------------------------------------------------------------------------- reflectance


def test_lambertian_white_facing_the_projector_is_one():
    n = torch.tensor([[0.0, 0.0, -1.0]])
    one = torch.ones(1)
    s = shading(n, n, n, one, one, 0 * one, 0.5 * one, 0.04 * one)  # camera and light along the normal
    assert s.item() == pytest.approx(1.0)


def test_ggx_is_normalised_and_fresnel_limits():
    theta = torch.linspace(0, math.pi / 2, 200001, dtype=torch.float64)
    for alpha in (0.05, 0.3, 0.8):
        integrand = ggx_distribution(torch.cos(theta), torch.tensor(alpha, dtype=torch.float64)) * torch.cos(theta) * torch.sin(theta)
        assert (2 * math.pi * torch.trapezoid(integrand, theta)).item() == pytest.approx(1.0, rel=1e-3)
    f0 = torch.tensor(0.6)
    assert fresnel_schlick(torch.tensor(1.0), f0).item() == pytest.approx(0.6)
    assert fresnel_schlick(torch.tensor(0.0), f0).item() == pytest.approx(1.0)


# ----------------------------------------------------------------------------- sensor


def test_sensor_quantises_clips_and_has_the_stated_noise():
    cam = SimConfig().camera
    signal = torch.tensor([-3.0, 0.4, 17.6, 254.4, 300.0]).view(1, 5, 1, 1)
    out = finish(signal.clone(), None, 1.0, cam)
    assert (out.flatten() * 255).tolist() == pytest.approx([0, 0, 18, 254, 255])
    level = 100.0
    flat = torch.full((1, 1, 400, 400), level)
    z = torch.randn(flat.shape, generator=torch.Generator().manual_seed(0))
    noisy = finish(flat.clone(), z, 2.0, cam) * 255
    expected = math.sqrt((2.0 * cam.read_noise) ** 2 + 2.0 * cam.shot_noise * level)
    assert noisy.std().item() == pytest.approx(math.sqrt(expected**2 + 1 / 12), rel=0.03)  # + rounding


def test_torch_images_match_the_numpy_reference():
    ds = SyntheticFringeDataset("test", seed=0, size=SIZE, n=2)
    r = ds.renderer
    planned = [r.plan(0, ds.index.scene("test", i)) for i in range(2)]
    plans = [p for p, _ in planned]
    maps = [build_maps(p, d, r.config) for p, d in planned]
    sh = r.shade(plans, maps, r.geometry(plans, maps))
    torch_frames = r.form_images(sh, None)
    arrays = {k: getattr(sh, k).numpy() for k in ("shiny", "shiny_ambient", "diffuse", "diffuse_ambient", "projector_x")}
    numpy_frames = form_images_numpy(arrays, r.config, None)
    assert set(numpy_frames) == set(torch_frames) - {"bracket/times"}
    for key, reference in numpy_frames.items():
        diff = np.abs(torch_frames[key].numpy() - reference) * 255
        assert diff.max() <= 1.0 + 1e-4 and (diff > 0.5).mean() < 1e-3, key  # float32 vs float64 at .5 ties


def test_rendering_a_subset_of_keys_gives_the_same_bytes():
    ds = SyntheticFringeDataset("train", seed=5, size=SIZE, n=2)
    full = ds.render_batch([0, 1])
    keys = ["shiny/ps3", "diffuse/ps3", "bracket/gray", "npr"]
    part = ds.renderer.render(ds.seed, [ds.index.scene("train", i) for i in (0, 1)], keys=keys)
    for key in keys:
        assert torch.equal(part[key], full[key]), key
    assert "shiny/ps12" not in part and "diffuse/gray" not in part


# ----------------------------------------------------------------------------- tracing


def _box_scene(G=65, texel=1.0, top=10.0):
    h = torch.zeros(1, 1, G, G)
    h[..., 20:45, 20:45] = top
    frame = GridFrame(torch.tensor([[-32.0, -32.0]]), torch.tensor([texel]), G)
    return h, frame


def test_trace_finds_a_box_top_and_the_plane_and_culling_changes_nothing():
    h, frame = _box_scene()
    origin = torch.tensor([[0.0, 0.0, 400.0]])
    xy = torch.stack(torch.meshgrid(torch.linspace(-30, 30, 31), torch.linspace(-30, 30, 31), indexing="xy"), -1)
    target = torch.cat([xy.reshape(-1, 2), torch.zeros(31 * 31, 1)], -1)[None]
    dirs = target - origin[:, None, :]
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    hmax = torch.tensor([10.5])
    t = trace(h, frame, origin, dirs, hmax, steps=28, refine=5)
    z = origin[:, None, 2] + t * dirs[..., 2]
    inside = (target[0, :, :2].abs() < 11.5).all(-1)  # well inside the top (texels 20..44 -> -12..12 mm)
    outside = (target[0, :, :2].abs() > 14).any(-1)
    assert torch.allclose(z[0, inside], torch.tensor(10.0), atol=1e-3)
    assert torch.allclose(z[0, outside], torch.tensor(0.0), atol=1e-3)
    ids = (h[:, 0] > 0).float()
    boxes = object_boxes(ids, frame, 1)
    t_culled = trace(h, frame, origin, dirs, hmax, steps=28, refine=5, boxes=boxes)
    hit = inside | ~outside
    assert torch.allclose(t_culled[0, hit], t[0, hit], atol=1e-4)
    # a light low on the +x side shadows the plane on the -x side of the box
    points = torch.tensor([[[-16.0, 0.0, 0.0], [16.0, 0.0, 0.0], [0.0, 0.0, 10.0]]])
    light = torch.tensor([[300.0, 0.0, 200.0]])
    assert shadow(h, frame, points, light, hmax).tolist() == [[True, False, False]]


# ----------------------------------------------------------------------------- dataset contract


CONTRACT = {
    **{f"{twin}/{seq}": (n,) for twin in ("shiny", "diffuse") for seq, n in
       [("ps3", 3), ("ps4", 4), ("ps12", 12), ("gray", 5), ("gray_inverse", 5), ("complementary", 1),
        ("white", 1), ("black", 1)]},
    "bracket/ps4": (2, 4), "bracket/gray": (2, 5),
}


def test_sample_keys_shapes_and_dtypes_follow_the_contract(dataset, sample):
    H, W = SIZE
    for key, lead in CONTRACT.items():
        v = sample[key]
        assert v.shape == (*lead, H, W) and v.dtype == torch.float32, key
        assert 0.0 <= v.min() and v.max() <= 1.0, key
        assert torch.equal(torch.round(v * 255), v * 255) or (torch.round(v * 255) - v * 255).abs().max() < 1e-3, key
    assert sample["bracket/times"].tolist() == pytest.approx([0.1, 4.0])
    for key in ("truth/phase", "truth/depth"):
        assert sample[key].shape == (H, W) and sample[key].dtype == torch.float32
    assert sample["truth/mask"].dtype == torch.bool and sample["npr"].dtype == torch.bool
    assert sample["family"].shape == () and sample["family"].dtype == torch.long
    assert sample["index"].item() == dataset.index.scene("train", 0)
    assert not (sample["npr"] & ~sample["truth/mask"]).any()
    assert isinstance(dataset.rig, geometry.Rig) and dataset.period == 40.0 and dataset.bits == 5
    assert dataset.sequence_steps == {"ps3": 3, "ps4": 4, "ps12": 12}
    assert list(dataset.families) == ["blade", "gear", "machined", "freeform"]
    assert len(dataset.scene_ids) == len(set(dataset.scene_ids)) == 4


def test_truth_is_consistent_with_the_measurement_geometry(dataset, sample):
    """Triangulating the true projector column with the core must give back the true depth."""
    x = sample["truth/phase"] * (dataset.period / (2 * math.pi))
    points = geometry.triangulate(dataset.rig, x[None].double())
    ok = torch.isfinite(x)
    assert ok.float().mean() > 0.5
    err = (points[0, ..., 2].float() - sample["truth/depth"])[ok].abs()
    assert err.max() < 0.05  # mm


def test_noise_free_matte_twin_decodes_to_the_truth():
    from src.structured_light.decode import decode_sequence

    ds = SyntheticFringeDataset("test", seed=1, size=SIZE, n=2, noise=False)
    b = ds.render_batch([0, 1])
    res = decode_sequence(b["diffuse/ps12"], b["diffuse/gray"], period=40.0, inverse=b["diffuse/gray_inverse"],
                          complementary=b["diffuse/complementary"])
    ref = torch.isfinite(b["truth/phase"]) & b["truth/mask"]
    err = (res.phase - b["truth/phase"])[ref & res.valid].abs()
    assert err.numel() > 0.9 * ref.sum() and err.median() < 0.01 and (err < 0.1).float().mean() > 0.99


def test_shadows_get_no_fringe(dataset):
    b = dataset.render_batch(range(4))
    shadow_px = ~torch.isfinite(b["truth/phase"])
    assert shadow_px.any(), "some pixels of 4 scenes lie in the projector's shadow or outside its field"
    mod = (b["diffuse/ps4"].amax(1) - b["diffuse/ps4"].amin(1)) * 255
    assert mod[shadow_px].max() <= 6  # only noise, no fringe
    assert mod[~shadow_px & b["truth/mask"]].median() > 20


# ----------------------------------------------------------------------------- determinism


def _digest(sample: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(sample):
        h.update(key.encode())
        h.update(sample[key].contiguous().numpy().tobytes())
    return h.hexdigest()


def test_same_seed_and_index_give_identical_bytes_across_runs_threads_and_processes(sample):
    again = SyntheticFringeDataset("train", seed=3, size=SIZE, n=4)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert _digest(again[0]) == _digest(sample)
    finally:
        torch.set_num_threads(threads)
    code = ("import torch, hashlib; torch.set_num_threads(1)\n"
            "from src.simulate.dataset import SyntheticFringeDataset\n"
            "from tests.test_simulate import _digest\n"
            f"print(_digest(SyntheticFringeDataset('train', seed=3, size={SIZE}, n=4)[0]))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _digest(sample)
    assert _digest(again[1]) != _digest(sample)
    assert _digest(SyntheticFringeDataset("train", seed=4, size=SIZE, n=1)[0]) != _digest(sample)

