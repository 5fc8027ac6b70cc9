"""Pipeline evaluation: the network and the classic baselines share one code path."""
import math

import pytest
import torch

from src.evaluation.scenes import METHODS, exposure_fused, resolve_methods, summarize


@pytest.fixture(scope="module")
def toy_scenes():
    from src.data.toy import ToyScenes

    return ToyScenes(n=3, size=48).subset([0, 1, 2])


def test_identity_restoration_equals_classic_decoding(toy_scenes):
    from src.evaluation.scenes import evaluate_scenes

    methods = resolve_methods(["model", "ps3", "ps12"], restore=lambda f: f)
    records, kept = evaluate_scenes(toy_scenes, methods, period=16.0, restore=lambda f: f, keep=1)
    by = {(r["scene"], r["method"]): r for r in records}
    for scene in (0, 1, 2):
        assert by[(scene, "model")]["aae_ref12"] == pytest.approx(by[(scene, "ps3")]["aae_ref12"])
        assert by[(scene, "model")]["coverage_accurate"] == pytest.approx(by[(scene, "ps3")]["coverage_accurate"])
    summary = summarize(records)
    # More steps average the clipping out: the 12-step decoding is the more accurate.
    assert summary["ps12"]["aae_ref12"] < summary["ps3"]["aae_ref12"]
    assert torch.equal(kept[0].restored, kept[0].inputs)


def test_model_row_keeps_what_classic_serves_and_model_raw_takes_the_net_everywhere(toy_scenes):
    """A restorer that blurs every pixel: with ``keep_reliable`` the ``model`` row decodes the captured frames
    on the pixels classic 3-step serves (no harm there), ``model_raw`` decodes the blur everywhere."""
    from src.evaluation.scenes import evaluate_scenes

    def blur(frames):
        return torch.nn.functional.avg_pool2d(frames[None], 5, stride=1, padding=2, count_include_pad=False)[0]

    methods = resolve_methods(["model", "model_raw", "ps3"], restore=blur)
    records, kept = evaluate_scenes(toy_scenes, methods, period=16.0, restore=blur, keep=1, keep_reliable=1.5)
    by = {(r["scene"], r["method"]): r for r in records}
    for scene in (0, 1, 2):
        kept_row, raw, classic = (by[(scene, m)] for m in ("model", "model_raw", "ps3"))
        assert raw["aae_ref12"] != pytest.approx(kept_row["aae_ref12"], abs=1e-6)
        assert abs(kept_row["coverage_accurate"] - classic["coverage_accurate"]) < abs(
            raw["coverage_accurate"] - classic["coverage_accurate"]) + 1e-9
    reliable = __import__("src.models.do_no_harm", fromlist=["reliable_pixels"]).reliable_pixels(kept[0].inputs, 1.5)
    assert reliable.any() and torch.equal(kept[0].restored[:, reliable], kept[0].inputs[:, reliable])


def test_saturation_rules_differ_only_on_clipped_pixels(toy_scenes):
    from src.evaluation.scenes import evaluate_scenes

    methods = resolve_methods(["ps3"], None)
    paper, _ = evaluate_scenes(toy_scenes, methods, period=16.0, decode={"saturated": "keep"})
    strict, _ = evaluate_scenes(toy_scenes, methods, period=16.0, decode={"saturated": "drop"})
    assert summarize(paper)["ps3"]["coverage_raw"] > summarize(strict)["ps3"]["coverage_raw"]
    with pytest.raises(ValueError, match="evaluate.decode.saturated"):
        evaluate_scenes(toy_scenes, methods, period=16.0, decode={"saturated": "nope"})


def test_exposure_fusion_takes_the_brightest_unclipped_exposure():
    main = torch.full((4, 2, 2), 1.0)          # time 1.0: clipped everywhere but pixel (0, 0)
    main[:, 0, 0] = 0.5
    short = torch.full((2, 4, 2, 2), 0.3)      # times 0.5 and 0.25
    short[1] = 0.1
    sample = {"shiny/ps4": main, "bracket/ps4": short, "shiny/gray": main[:2].clone(),
              "bracket/gray": short[:, :2].clone(), "bracket/times": torch.tensor([0.5, 0.25]),
              "shiny/white": torch.ones(1, 2, 2)}
    fused = exposure_fused(sample, "ps4")
    assert fused["shiny/ps4"][0, 0, 0] == 0.5 and fused["shiny/ps4"][0, 1, 1] == pytest.approx(0.3)
    assert "shiny/white" not in fused  # no bracket white image: not mixed across exposures


def test_summary_means_stds_and_families():
    records = [{"method": "ps3", "label": "3-step", "scene": i, "family": "blade" if i < 2 else "gear",
                "aae_ref12": float(i + 1)} for i in range(3)]
    records.append({"method": "ps3", "label": "3-step", "scene": 3, "family": "gear", "aae_ref12": math.nan})
    s = summarize(records)["ps3"]
    assert s["aae_ref12"] == pytest.approx(2.0) and s["aae_ref12_std"] == pytest.approx(1.0) and s["scenes"] == 4
    fam = summarize(records, by="family")
    assert fam["blade"]["ps3"]["aae_ref12"] == pytest.approx(1.5) and fam["gear"]["ps3"]["aae_ref12"] == pytest.approx(3.0)


def test_methods_are_checked():
    with pytest.raises(ValueError, match="unknown"):
        resolve_methods(["ps5"], None)
    with pytest.raises(ValueError, match="ckpt_path"):
        resolve_methods(["model"], None)
    assert METHODS["ps12_sat"].saturation_aware and METHODS["me"].multi_exposure


def test_decode_group_is_the_one_place_for_the_decode_rules():
    """Every conf/decode/ option instantiates into DecodeOptions; train, eval, the model configs
    and reconstruct compose the group instead of writing thresholds of their own."""
    from pathlib import Path

    import hydra
    from hydra import compose, initialize_config_dir

    from src.reconstruct import load_config
    from src.structured_light.decode_options import DecodeOptions

    conf = Path(__file__).resolve().parent.parent / "conf"
    names = sorted(p.stem for p in (conf / "decode").glob("*.yaml"))
    assert {"paper", "strict", "saturation_aware", "training"} <= set(names)
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        train = compose("train")
        evaluate = compose("eval", overrides=["ckpt_path=x"])
        options = {name: hydra.utils.instantiate(compose("eval", overrides=["ckpt_path=x", f"decode@evaluate.decode={name}"]).evaluate.decode)
                   for name in names}
    assert all(isinstance(o, DecodeOptions) for o in options.values())
    paper = options["paper"]
    assert paper.min_modulation == 1.5 and paper.saturated == "keep" and paper.min_gray_contrast == 2.0 and paper.order_repair
    assert options["strict"] == DecodeOptions()  # the plain rule is the dataclass' default
    assert options["saturation_aware"] == DecodeOptions(saturated="fit")
    assert options["training"] == paper.replace(saturated="drop")
    assert DecodeOptions.from_config(train.evaluate.decode) == DecodeOptions.from_config(evaluate.evaluate.decode) == paper
    assert DecodeOptions.from_config(train.model.decode) == options["training"]
    assert DecodeOptions.from_config(load_config().decode) == options["saturation_aware"]
    assert DecodeOptions.from_config(load_config(decode="paper").decode) == paper
    for cfg in (train.evaluate, evaluate.evaluate, train.model):
        assert "validity" not in cfg and "min_modulation" not in cfg


def test_fit_rows_refine_the_captured_phase_and_equal_their_plain_twins_without_it(toy_scenes):
    """``ps3_fit`` / ``model_fit``: the phase refinement on the capture's own pixels; with an identity restorer
    and ``keep_reliable`` (and no agreement rule: the restorer's phase is the capture's) the two decode the
    same phase, and ``refine=None`` gives back ``ps3`` and ``model``."""
    from src.evaluation.scenes import evaluate_scenes
    from src.structured_light.phase_refine import PhaseRefineOptions

    gen = torch.Generator().manual_seed(0)
    scenes = []
    for sample in toy_scenes:  # dim, noisy 3-step frames: modulation ~6 grey levels, 1 grey level of noise
        frames = sample["shiny/ps3"].float()
        dim = 0.1 + (frames - frames.mean(0)) * 0.1 + torch.randn(frames.shape, generator=gen) / 255
        scenes.append({**sample, "shiny/ps3": dim.clamp(0, 1)})
    methods = resolve_methods(["model_fit", "model", "ps3", "ps3_fit"], restore=lambda f: f)
    records, _ = evaluate_scenes(scenes, methods, period=16.0, restore=lambda f: f, keep=0, keep_reliable=1.5,
                                 refine=PhaseRefineOptions(agree_gap=None))
    plain, _ = evaluate_scenes(scenes, methods, period=16.0, restore=lambda f: f, keep=0, keep_reliable=1.5,
                               refine=None)
    by = {(r["scene"], r["method"]): r for r in records}
    off = {(r["scene"], r["method"]): r for r in plain}
    changed = 0
    for scene in (0, 1, 2):
        fit, classic = by[(scene, "ps3_fit")], by[(scene, "ps3")]
        assert by[(scene, "model_fit")]["aae_ref12"] == pytest.approx(fit["aae_ref12"])
        assert off[(scene, "ps3_fit")]["aae_ref12"] == pytest.approx(classic["aae_ref12"])
        assert fit["coverage_raw"] == pytest.approx(classic["coverage_raw"])  # no point added or removed
        changed += fit["aae_ref12"] != pytest.approx(classic["aae_ref12"], abs=1e-7)
    assert changed >= 1  # the toy scenes have dim, noisy pixels the fit is sure of
    assert summarize(records)["ps3_fit"]["aae_ref12"] < summarize(records)["ps3"]["aae_ref12"]


def test_model_fit_row_confirms_fits_with_the_nets_own_phase(toy_scenes):
    """``model_fit`` at the default refinement hands the net's own (pre-``keep_reliable``) phase to the
    agreement rule: a restorer that returns the noise-free frames lowers the phase error where the fit
    alone is not sure, and adds or removes no point."""
    from src.evaluation.scenes import evaluate_scenes

    gen = torch.Generator().manual_seed(0)
    scenes, clean = [], []
    for sample in toy_scenes:  # dim, noisy 3-step frames, and the noise-free ones a perfect net would give
        frames = sample["shiny/ps3"].float()
        clean.append((0.1 + (frames - frames.mean(0)) * 0.1).clamp(0, 1))
        scenes.append({**sample, "shiny/ps3": (clean[-1] + torch.randn(frames.shape, generator=gen) / 255).clamp(0, 1)})
    perfect = iter(clean)  # evaluate_scenes restores each scene once, in order
    methods = resolve_methods(["model_fit", "ps3_fit"], restore=lambda f: f)
    records, _ = evaluate_scenes(scenes, methods, period=16.0, restore=lambda f: next(perfect), keep=0,
                                 keep_reliable=1.5)
    by = {(r["scene"], r["method"]): r for r in records}
    for scene in (0, 1, 2):
        assert by[(scene, "model_fit")]["coverage_raw"] == pytest.approx(by[(scene, "ps3_fit")]["coverage_raw"])
    summary = summarize(records)
    assert summary["model_fit"]["aae_ref12"] < summary["ps3_fit"]["aae_ref12"] - 1e-4
