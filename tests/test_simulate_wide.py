"""The widened twin (conf/simulate/wide.yaml): config checks, each knob's direction, the period range."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import torch

from src.simulate.config import ConfigError, SimConfig
from src.simulate.effects import blooming, interreflection, smooth, veiling_glare
from src.simulate.realism import accurate_coverage
from src.simulate.reflectance import family_lobe
from src.simulate.render import TwinRenderer
from src.simulate.variation import draw_variation, is_varied

ROOT = Path(__file__).resolve().parents[1]
SIZE = (48, 48)
KEYS = ["shiny/ps4", "shiny/white", "diffuse/ps4", "diffuse/white"]


def wide_config() -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("generate", overrides=["simulate=wide"])
    return OmegaConf.to_container(cfg.simulate, resolve=True)


def render(settings: dict, scenes=(0,), noise: bool = False, keys=KEYS, size=SIZE) -> dict:
    return TwinRenderer(SimConfig.from_dict(settings), size).render(0, list(scenes), noise=noise, keys=keys)


def camera_period(phase: torch.Tensor) -> float:
    """Camera pixels per fringe period: 2 pi over the median |grad phase| of one ``(H, W)`` truth map."""
    gx, gy = phase[:-1, 1:] - phase[:-1, :-1], phase[1:, :-1] - phase[:-1, :-1]
    g = torch.sqrt(gx**2 + gy**2)
    return 2 * math.pi / g[torch.isfinite(g)].median().item()


# ----------------------------------------------------------------------------- config


def test_wide_config_composes_validates_and_is_varied():
    cfg = SimConfig.from_dict(wide_config())
    assert is_varied(cfg) and not is_varied(SimConfig())
    assert cfg.material.lobes == ("ggx", "blinn_phong", "ward", "brushed")
    assert isinstance(cfg.camera.exposure, tuple) and cfg.sequence.bits == 6


def test_every_wide_key_is_documented_with_a_range():
    for name in ("default", "wide"):
        for line in (ROOT / f"conf/simulate/{name}.yaml").read_text().splitlines():
            if re.match(r"^\s+\w+: ", line) and ":" in line:
                assert "#" in line, f"conf/simulate/{name}.yaml: key without a comment: {line.strip()}"
    docs = (ROOT / "docs/simulate.md").read_text()
    for key in ("glare", "bloom", "interreflection", "lobes", "anisotropy", "period_scale", "wide"):
        assert key in docs, f"docs/simulate.md does not mention {key}"


@pytest.mark.parametrize("bad, key", [
    ({"camera": {"exposure": [2.0, 1.0]}}, "simulator.camera.exposure"),
    ({"camera": {"exposure": [0.0, 1.0]}}, "simulator.camera.exposure[0]"),
    ({"camera": {"read_noise": [1.0, 2.0, 3.0]}}, "simulator.camera.read_noise"),
    ({"camera": {"gamma": [1.0, -1.0]}}, "simulator.camera.gamma"),
    ({"camera": {"glare": [0.0, 0.9]}}, "simulator.camera.glare"),
    ({"camera": {"bloom": 0.5}}, "simulator.camera.bloom"),
    ({"camera": {"bloom_px": [0.0, 1.0]}}, "simulator.camera.bloom_px"),
    ({"camera": {"interreflection_shift": [0.0, 0.8]}}, "simulator.camera.interreflection_shift"),
    ({"camera": {"glar": [0.0, 0.1]}}, "glar"),
    ({"material": {"lobes": ["phong"], "lobe_weights": [1.0]}}, "simulator.material.lobes"),
    ({"material": {"lobes": ["ggx", "ward"]}}, "simulator.material.lobe_weights"),
    ({"material": {"anisotropy": [0.0, 0.99]}}, "simulator.material.anisotropy"),
    ({"sequence": {"period_scale": [0.6, 2.0]}}, "simulator.sequence.bits"),
    ({"sequence": {"period_scale": [0.0, 2.0], "bits": 6}}, "simulator.sequence.period_scale"),
])
def test_wide_config_errors_name_the_key(bad, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        SimConfig.from_dict(bad)


def test_config_takes_hydra_containers():
    from omegaconf import OmegaConf  # what hydra.utils.instantiate hands a SyntheticScenes

    cfg = SimConfig.from_dict(OmegaConf.create(wide_config()))
    assert cfg == SimConfig.from_dict(wide_config()) and cfg.camera.exposure == (0.5, 1.6)


def test_a_span_of_one_value_is_that_value_byte_for_byte():
    fixed = render({}, noise=True)
    span = render({"camera": {"exposure": [1.0, 1.0], "read_noise": [0.6, 0.6]}}, noise=True)
    for key in KEYS:
        assert torch.equal(fixed[key], span[key]), key


def test_variation_draws_are_per_scene_and_stable():
    cfg = SimConfig.from_dict(wide_config())
    a, b = draw_variation(cfg, 0, 3, SIZE), draw_variation(cfg, 0, 3, SIZE)
    assert a == b and draw_variation(cfg, 0, 4, SIZE) != a
    lo, hi = cfg.camera.exposure
    assert lo <= a.camera.exposure <= hi and cfg.sequence.period_scale[0] <= a.period_scale


# ----------------------------------------------------------------------------- each knob's direction


def _mean(sample: dict, key: str) -> float:
    return float(sample[key].float().mean())


@pytest.mark.parametrize("knob", ["exposure", "gain"])
def test_exposure_and_gain_brighten(knob):
    dim = render({"camera": {knob: [0.5, 0.55]}})
    bright = render({"camera": {knob: [2.0, 2.1]}})
    assert _mean(bright, "shiny/ps4") > 1.5 * _mean(dim, "shiny/ps4")
    assert (bright["shiny/white"] >= 1.0).float().mean() > (dim["shiny/white"] >= 1.0).float().mean()


def test_gamma_darkens_the_fringes():
    low, high = render({"camera": {"gamma": [0.9, 0.92]}}), render({"camera": {"gamma": [1.4, 1.42]}})
    assert _mean(high, "diffuse/ps4") < _mean(low, "diffuse/ps4")
    assert torch.equal(high["diffuse/white"], low["diffuse/white"])  # P = 1: gamma leaves white as it is


@pytest.mark.parametrize("knob", ["read_noise", "shot_noise"])
def test_noise_spans_raise_the_noise(knob):
    clean = render({"camera": {knob: [0.0, 0.001]}})
    quiet, loud = (render({"camera": {knob: v}}, noise=True) for v in ([0.0, 0.001], [3.0, 3.1] if knob == "read_noise"
                                                                         else [0.3, 0.31]))
    err = [float((s["diffuse/ps4"] - clean["diffuse/ps4"]).abs().mean()) for s in (quiet, loud)]
    assert err[1] > 2 * err[0]


def _modulation(sample: dict, key: str) -> float:
    f = sample[key].float()  # 4-step: B = sqrt((I4 - I2)^2 + (I1 - I3)^2) / 2
    return float(torch.sqrt((f[:, 3] - f[:, 1]) ** 2 + (f[:, 0] - f[:, 2]) ** 2).mean())


def test_defocus_span_lowers_the_modulation():
    sharp, soft = render({"camera": {"defocus_px": [0.0, 0.01]}}), render({"camera": {"defocus_px": [8.0, 8.1]}})
    assert _modulation(soft, "diffuse/ps4") < 0.9 * _modulation(sharp, "diffuse/ps4")


def test_camera_blur_span_smooths_the_image():
    def roughness(s):
        f = s["diffuse/ps4"].float()
        return float((f[..., 1:] - f[..., :-1]).abs().mean())

    sharp, blurred = render({"camera": {"camera_blur_px": [0.0, 0.01]}}), render({"camera": {"camera_blur_px": [2.0, 2.1]}})
    assert roughness(blurred) < 0.8 * roughness(sharp)


def test_ambient_lifts_the_dark_frames():
    dark, lit = render({"camera": {"ambient": [0.0, 0.0]}}), render({"camera": {"ambient": [0.3, 0.3]}})
    assert _mean(lit, "diffuse/ps4") > _mean(dark, "diffuse/ps4") + 0.02


def test_glare_lifts_the_dark_and_dims_the_bright():
    plain, hazy = render({}), render({"camera": {"glare": [0.4, 0.4]}})
    f0, f1 = plain["shiny/ps4"].float().flatten(), hazy["shiny/ps4"].float().flatten()
    assert f1.quantile(0.05) > f0.quantile(0.05)
    assert f1.std() < f0.std()


def test_bloom_grows_the_clipped_area():
    settings = {"camera": {"exposure": [3.0, 3.0]}}
    plain, bloomed = render(settings), render({"camera": {"exposure": [3.0, 3.0], "bloom": [1.0, 1.0]}})
    clipped = [float((s["shiny/white"] >= 1.0).float().mean()) for s in (plain, bloomed)]
    assert clipped[0] > 0 and clipped[1] > clipped[0]


def test_interreflection_adds_light_to_the_shiny_twin_only():
    plain, bounced = render({}), render({"camera": {"interreflection": [0.3, 0.3]}})
    assert _mean(bounced, "shiny/ps4") > _mean(plain, "shiny/ps4")
    assert torch.equal(bounced["diffuse/ps4"], plain["diffuse/ps4"])


@pytest.mark.parametrize("lobe", ["blinn_phong", "ward", "brushed"])
def test_other_highlight_families_change_the_shiny_twin_only(lobe):
    ggx = render({}, scenes=(0, 1))
    other = render({"material": {"lobes": [lobe], "lobe_weights": [1.0]}}, scenes=(0, 1))
    assert not torch.equal(other["shiny/ps4"], ggx["shiny/ps4"])
    assert (other["diffuse/ps4"].float() - ggx["diffuse/ps4"].float()).abs().max() <= 2 / 255  # plane lobe only


def test_lobes_peak_at_the_mirror_direction_and_brushed_is_anisotropic():
    n = torch.tensor([[0.0, 0.0, 1.0]])
    v = torch.tensor([[0.0, 0.0, 1.0]])
    t = torch.tensor([[1.0, 0.0, 0.0]])
    rough, f0 = torch.tensor([0.3]), torch.tensor([0.9])

    def lobe(family, light):
        light = light / light.norm(dim=-1, keepdim=True)
        return float(family_lobe(family, n, v, light, rough, f0, t, 0.6)[1])

    for family in ("ggx", "blinn_phong", "ward", "brushed"):
        assert lobe(family, torch.tensor([[0.0, 0.0, 1.0]])) > lobe(family, torch.tensor([[0.3, 0.0, 1.0]])) > 0
    # the brushed lobe is wider along the tangent (x) than across it (y)
    for family in ("ward", "brushed"):
        assert lobe(family, torch.tensor([[0.3, 0.0, 1.0]])) > 2 * lobe(family, torch.tensor([[0.0, 0.3, 1.0]]))


def test_effect_stages_keep_light_and_act_locally():
    x = torch.zeros(1, 1, 32, 32)
    x[..., 16, 16] = 1000.0
    assert abs(float(smooth(x, 3.0).sum()) - 1000.0) < 60  # renormalised edges, pooled blur: light about kept
    assert abs(float(veiling_glare(x, 0.2, 8.0).sum()) - 1000.0) < 60
    bloomed = blooming(x, 0.5, 1.0)
    assert bloomed[..., 16, 17] > 0 and bloomed[..., 0, 0] == 0
    shifted = interreflection(torch.zeros_like(x), x, 1.0, 0.6, (0, 8))
    assert int(shifted[0, 0].flatten().argmax()) == 16 * 32 + 24


# ----------------------------------------------------------------------------- period and phase


def test_projected_period_scales_the_camera_period_and_decodes_with_the_nominal_period():
    keys = ["diffuse/ps12", "diffuse/gray", "diffuse/gray_inverse", "diffuse/complementary", "diffuse/white",
            "diffuse/black"]
    periods, coverage = [], []
    for scale in (0.6, 3.0):
        s = render({"sequence": {"period_scale": [scale, scale], "bits": 6}}, keys=keys, size=(64, 64))
        periods.append(camera_period(s["truth/phase"][0]))
        coverage.append(float(accurate_coverage(s, "diffuse", "ps12", period=40.0)[0][0]))
    assert 4.0 < periods[1] / periods[0] < 6.0
    assert min(coverage) > 0.95  # truth/phase, the Gray code and period 40 agree at every projected period


def test_wide_twin_covers_6_to_100_camera_px_per_period_at_128():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small per-scene renders: one thread is the fastest on a shared machine
    try:
        sample = render(wide_config(), scenes=range(24), keys=[], size=(128, 128))  # truth only
    finally:
        torch.set_num_threads(threads)
    periods = [camera_period(p) for p in sample["truth/phase"]]
    assert min(periods) <= 7.0 and max(periods) >= 90.0, sorted(periods)


def test_exported_scans_carry_the_scene_s_projected_period():
    from src.simulate.dataset import SyntheticFringeDataset
    from src.simulate.export import to_scans

    ds = SyntheticFringeDataset("test", seed=0, size=(32, 32), n=1,
                                config={"sequence": {"period_scale": [2.5, 2.5], "bits": 6}})
    sample = {k: v[0] for k, v in ds.render_batch([0], bracket_full=True).items()}
    shiny, diffuse = to_scans(ds, sample)
    assert shiny.sequences["ps3"].period == pytest.approx(100.0) == diffuse.sequences["ps12"].period


def test_train_selects_the_wide_twin_with_simulate_wide():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from src.data.synthetic import SyntheticScenes

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        plain = compose("train").data.scenes.simulator
        wide = compose("train", overrides=["simulate=wide"]).data.scenes.simulator
    def plain_dict(node):
        return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node

    main = plain_dict(plain)  # the main job's twin: the default bench over 0.8-2x its projected period
    expected = OmegaConf.to_container(OmegaConf.load(ROOT / "conf/simulate/default.yaml"))
    expected["sequence"].update(bits=6, period_scale=[0.8, 2.0])
    assert main == expected
    assert SyntheticScenes(n=2, size=(32, 32), cache="none", simulator=main).renderer.varied
    settings = plain_dict(wide)
    assert settings == wide_config()
    assert SyntheticScenes(n=2, size=(32, 32), cache="none", simulator=settings).renderer.varied


def test_torch_image_stage_agrees_with_the_compiled_one_on_the_wide_twin():
    """The torch stage is the GPU path: noise-free, it forms the same frames to a grey level."""
    from src.simulate import sensor

    if not sensor.native_available():
        pytest.skip("the compiled sensor kernel is not built: nothing to compare the torch stage with")
    settings = wide_config()
    compiled = render(settings, scenes=(0, 1, 2))
    previous = sensor.set_native_sensor(False)
    try:
        torch_stage = render(settings, scenes=(0, 1, 2))
    finally:
        sensor.set_native_sensor(previous)
    for key in KEYS:
        diff = (compiled[key] - torch_stage[key]).abs()
        assert float(diff.max()) <= 1.5 / 255 and float((diff > 0).float().mean()) < 0.01, key


def test_shards_keep_the_projected_period(tmp_path):
    from src.simulate.dataset import SyntheticFringeDataset
    from src.simulate.shards import ShardDataset, write_shards

    ds = SyntheticFringeDataset("train", seed=0, size=(16, 16), n=2, keys=["shiny/ps3"],
                                config={"sequence": {"period_scale": [2.0, 8.0], "bits": 6}})
    write_shards(tmp_path, [ds], shard_size=2, log=lambda _: None)
    direct = ds.render_batch([0, 1])["truth/period_scale"]
    stored = torch.stack([ShardDataset(tmp_path, "train")[i]["truth/period_scale"] for i in range(2)])
    assert torch.equal(stored, direct) and 2.0 <= float(stored.min()) <= float(stored.max()) <= 8.0
