"""Test suites: the cached suite builder (src/simulate/suites.py) and ``python -m src.eval suites=...``
(src/evaluation/suites.py) on a tiny twin suite and a tiny fringe-head checkpoint."""
from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from omegaconf import OmegaConf

from src.evaluation import suites as suites_mod
from src.evaluation.suites import COLUMNS, FLOOR_CHECKS, SuiteOptions, floor_checks, measure_scan, suite_scans
from src.models.reconstruction import load_config
from src.simulate.config import SimConfig
from src.simulate.suites import SuiteError, TwinSuiteRenderer, build_suite
from src.utils.config import ConfigError
from tests.test_restorer import make_checkpoint

ROOT = Path(__file__).resolve().parents[1]
# the twin at 64x64 projects ~4 camera px per period: the tiny net is told it trained on that
CAMERA_PERIOD = {"low": 2.5, "high": 6.0, "median": 4.0, "tile": 64}

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _sim() -> SimConfig:
    return SimConfig.from_dict(OmegaConf.to_container(OmegaConf.load(ROOT / "conf/simulate/default.yaml")))


def _spec(root: Path, parts: list, seed: int = 7) -> dict:
    return {"tiny": {"root": str(root), "split": "test", "seed": seed, "parts": parts}}


@pytest.fixture(scope="module")
def suite_root(tmp_path_factory) -> Path:
    """Two parts of one scene each (64x64 and 48x64), through the library's suite builder."""
    root = tmp_path_factory.mktemp("suite") / "twin"
    sim = _sim()
    build_suite("tiny", _spec(root, [{"size": [64, 64], "n": 1}, {"size": [48, 64], "n": 1}]),
                TwinSuiteRenderer(sim), sim, "suites", log=lambda _: None)
    return root


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """A random 3-step kernel-head net with the fringe output (so it has a confidence rule)."""
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny_ps3.ckpt", sequence="ps3", frames="N",
                           randomize=True, output="fringe", kernel_size=5, confidence_floor=0.3,
                           camera_period=CAMERA_PERIOD)


def test_builder_writes_parts_keeps_complete_folders_and_refuses_other_settings(tmp_path):
    sim, root = _sim(), tmp_path / "s"
    spec = _spec(root, [{"size": [32, 32], "n": 2}])
    lines: list[str] = []
    (folder,) = build_suite("tiny", spec, TwinSuiteRenderer(sim), sim, "suites", log=lines.append)
    assert folder == root / "32x32" and (folder / "suite.yaml").is_file()
    assert len(suite_scans(folder)) == 2 and len(list(folder.glob("*_diffuse"))) == 2
    first = sorted(p.name for p in folder.iterdir())
    lines.clear()
    build_suite("tiny", spec, TwinSuiteRenderer(sim), sim, "suites", log=lines.append)
    assert any("complete (2 scenes), kept" in line for line in lines), lines
    shutil.rmtree(suite_scans(folder)[1])  # an interrupted run: one folder missing
    lines.clear()
    build_suite("tiny", spec, TwinSuiteRenderer(sim), sim, "suites", log=lines.append)
    assert any("1 of 2 test scene(s)" in line for line in lines), lines
    assert sorted(p.name for p in folder.iterdir()) == first
    with pytest.raises(SuiteError, match="rendered with other settings"):
        build_suite("tiny", spec, TwinSuiteRenderer(sim, noise=False), sim, "suites", log=lambda _: None)
    with pytest.raises(SuiteError, match=r"suite=other: not in suites"):
        build_suite("other", spec, TwinSuiteRenderer(sim), sim, "suites")


def test_floor_checks_on_suite_means():
    means = {"model": {"accurate": 0.80, "wrong": 0.05, "retention": 0.97, "retention_unclipped": 0.999},
             "ps3": {"accurate": 0.65, "wrong": 0.06}, "ps4": {"accurate": 0.70}}
    # (d) is over the unclipped pixels (the "neither clipped nor dark"), not every pixel
    assert floor_checks(means) == {"a_vs_ps4": True, "b_where_lost": True, "c_wrong": True, "d_retention": True}
    means["model"] |= {"accurate": 0.74, "wrong": 0.07, "retention": 0.999, "retention_unclipped": 0.99}
    assert floor_checks(means) == {"a_vs_ps4": True, "b_where_lost": False, "c_wrong": False, "d_retention": False}
    means["ps3"]["accurate"] = 0.90  # classic 3-step loses < 15 % of the object: (b) does not apply
    del means["ps4"]
    assert floor_checks(means) == {"a_vs_ps4": None, "b_where_lost": None, "c_wrong": False, "d_retention": False}


def test_model_runs_at_reconstruct_defaults_and_classic_under_the_paper_rule(suite_root, ckpt, monkeypatch):
    seen = []
    real = suites_mod.reconstruct
    monkeypatch.setattr(suites_mod, "reconstruct", lambda cfg: seen.append(cfg) or real(cfg))
    scan = suite_scans(suite_root / "64x64")[0]
    row = measure_scan(scan, ckpt)
    # the model first (a scan it cannot serve costs no classic decode), its ungated pass last
    model, classic, refined = [seen[0], seen[5]], seen[1:4], seen[4]
    assert len(seen) == 6
    assert [c.sequence for c in classic] == ["ps3", "ps4", "ps12"] and len(model) == 2
    for cfg in [*classic, refined]:
        assert cfg.ckpt is None and cfg.fuse_exposures is False
        assert cfg.decode.min_modulation == 1.5 and cfg.decode.saturated == "keep"
        assert cfg.decode.min_gray_contrast == 0.0 and cfg.decode.order_repair is False  # the tiny ckpt's Gray rule
    assert all(cfg.refine.enabled is False for cfg in classic)  # the paper's rule: no refinement
    assert refined.sequence == "ps3" and refined.refine == load_config().refine  # ps3_fit: reconstruct's default
    defaults = load_config(scan=str(scan), out="unused", depth=False, ckpt=str(ckpt))  # nothing else set
    assert model[0] == defaults
    assert model[1] == OmegaConf.merge(defaults, {"confidence_floor": 0.0})
    for key in ("model/accurate", "model/wrong", "model/retention", "model/retention_unclipped", "ps3/accurate",
                "ps3_fit/accurate", "ps3_fit/retention_unclipped", "model/ceiling",
                "ps12/mae_rad", "model/period_px", "model/zoom", "model/seconds"):
        assert math.isfinite(row[key]), key
    assert 0 <= row["model/accurate"] + row["model/wrong"] <= 1 + 1e-9
    assert row["size"] == "64x64"


def _eval_cfg(tmp_path: Path, overrides: list[str], data: list[str] | None = None):
    """src.eval's config: the suites alone (``~data``), or beside the test split of ``data`` overrides."""
    from tests._train_helpers import compose_train

    head = ["~data"] if data is None else list(data)
    return compose_train([*head, "logger=csv", *overrides], tmp_path, config_name="eval")


def test_eval_with_suites_writes_one_table_row_per_suite_and_logs_the_means(suite_root, ckpt, tmp_path):
    from src.eval import run

    suites = f"{{all: {suite_root}, p64: {suite_root / '64x64'}}}"
    cfg = _eval_cfg(tmp_path, [f"ckpt_path={ckpt}", f"suites={suites}",  # one pass: a few seconds
                               "suite_options.model={self_ensemble: false, order_ensemble: false}"])
    run(cfg)
    out = Path(cfg.paths.output_dir) / "suites"
    md = (out / "suites.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| suite"))
    for title in [c[2] for c in COLUMNS] + [t for t, _ in FLOOR_CHECKS.values()]:
        assert f" {title} |" in header, title
    rows = [line for line in md.splitlines() if line.startswith("| all ") or line.startswith("| p64 ")]
    assert len(rows) == 2 and "| 48x64, 64x64 | 2 |" in rows[0] and "| 64x64 | 1 |" in rows[1]
    assert all(line.split("|")[-5:-1] and set(c.strip() for c in line.split("|")[-5:-1]) <= {"PASS", "FAIL", "n/a"}
               for line in rows)
    table = list(csv.DictReader((out / "suites.csv").open()))
    assert [r["suite"] for r in table] == ["all", "p64"]
    data = json.loads((out / "suites.json").read_text())
    by_name = {s["name"]: s for s in data["suites"]}
    scans = by_name["all"]["rows"]
    mean = sum(r["model/accurate"] for r in scans) / 2
    assert by_name["all"]["means"]["model"]["accurate"] == pytest.approx(mean)
    assert float(table[0]["model/accurate"]) == pytest.approx(mean)
    for row in scans:  # the ceiling keeps the model's phase where it keeps the frames, and adds the rest
        assert row["model/accurate"] - 1e-9 <= row["model/ceiling"] <= 1.0
    logged = next(Path(cfg.paths.output_dir).rglob("metrics.csv")).read_text().splitlines()[0].split(",")
    for name in ("test_suite/all/model/accurate", "test_suite/all/model/retention", "test_suite/all/ps4/accurate",
                 "test_suite/p64/ps3/wrong", "test_suite/p64/model/mae_rad", "test_suite/all/floor/c_wrong"):
        assert name in logged, name


def test_missing_or_empty_suite_folder_is_an_error_naming_key_folder_and_command(tmp_path, ckpt):
    from src.eval import run
    from src.evaluation.suite_runs import suite_build_command

    missing = tmp_path / "nowhere"
    with pytest.raises(ConfigError, match=rf"suites.twin: {missing} does not exist; build it with `python -m src.generate"):
        run(_eval_cfg(tmp_path, [f"ckpt_path={ckpt}", f"suites={{twin: {missing}}}"]))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match=rf"suites.pt: {empty} holds no scan folder"):
        run(_eval_cfg(tmp_path, [f"ckpt_path={ckpt}", f"suites={{pt: {empty}}}"]))
    assert suite_build_command(Path("data/suites/twin_rigs/256x256")) == "python -m src.generate suite=rigs"
    assert suite_build_command(Path("data/suites/pathtraced_validation/256x256")) == \
        "python -m src.generate renderer=pathtraced suite=validation"
    with pytest.raises(ValueError, match="unknown reconstruct option"):
        SuiteOptions(model={"self_ensembel": False})


def test_suite_scans_are_the_shiny_folders_below_including_symlinked_ones(suite_root, tmp_path):
    assert [p.relative_to(suite_root).as_posix() for p in suite_scans(suite_root)] == \
        ["48x64/test_0000_gear_shiny", "64x64/test_0000_gear_shiny"]
    (tmp_path / "linked").symlink_to(suite_root / "64x64" / "test_0000_gear_shiny")
    (tmp_path / "again").symlink_to(suite_root / "64x64" / "test_0000_gear_shiny")  # the same scan once
    assert [p.name for p in suite_scans(tmp_path)] == ["again"]
    diffuse_only = tmp_path / "matte"
    diffuse_only.mkdir()
    (diffuse_only / "d").symlink_to(suite_root / "64x64" / "test_0000_gear_diffuse")
    assert [p.name for p in suite_scans(diffuse_only)] == ["d"]  # no *_shiny: every scan folder


def test_a_part_of_explicit_scene_ids_is_the_data_modules_test_split_byte_for_byte(tmp_path):
    """``scenes``: the test split of a ``SyntheticScenes`` data module as scan folders, the same frames and truth."""
    from src.data.datamodule import FringeDataModule
    from src.data.synthetic import SyntheticScenes
    from src.structured_light.io import read_scan

    dm = FringeDataModule(SyntheticScenes(n=30, size=(32, 32), seed=0), split={"train": 0.7, "val": 0.2, "test": 0.1},
                          split_seed=3, test_keys=["shiny/ps3", "truth/phase"])
    dm.setup("test")
    ids = dm.indices["test"]
    sim = SimConfig.from_dict({})  # the data module's simulator: the defaults
    spec = {"own": {"root": str(tmp_path), "split": "test", "seed": 0, "scenes": ids,
                    "parts": [{"size": [32, 32], "n": len(ids)}]}}
    (folder,) = build_suite("own", spec, TwinSuiteRenderer(sim), sim, "suites", log=lambda _: None)
    scans = suite_scans(folder)
    assert len(scans) == len(ids) == 3
    for scan, sample in zip(scans, dm.test_scenes()):
        read = read_scan(scan)
        assert read.phase_shift["ps3"].float().equal(sample["shiny/ps3"].float()), scan.name
        assert np.array_equal(read.truth["phase"], sample["truth/phase"].numpy(), equal_nan=True), scan.name
    assert yaml.safe_load((folder / "suite.yaml").read_text())["scenes"] == ids


def test_the_own_suite_is_the_synthetic_data_modules_test_split():
    from src.data.split import split_by_scene
    from src.generate import data_split_suite

    data = OmegaConf.load(ROOT / "conf/data/synthetic.yaml")
    spec = data_split_suite("own", {"root": "r", "from_data": "synthetic"})
    expected = split_by_scene(list(range(data.scenes.n)), OmegaConf.to_container(data.split), data.split_seed)["test"]
    assert spec["scenes"] == expected and spec["seed"] == data.scenes.seed
    assert spec["parts"] == [{"size": list(data.scenes.size), "n": len(expected)}]
    with pytest.raises(ValueError, match="from_data=nope: no "):
        data_split_suite("own", {"root": "r", "from_data": "nope"})


def test_eval_with_data_evaluates_the_test_split_and_the_suites(suite_root, ckpt, tmp_path):
    from src.eval import run

    one_pass = ["evaluate.self_ensemble=false", "evaluate.order_ensemble=false"]
    data = ["data.scenes.n=10", "data.scenes.size=[64,64]", "data.scenes.cache=none", "data.eval_batch_size=2",
            "evaluate.methods=[model,ps3]", "evaluate.figure_scenes=0", *one_pass]
    cfg = _eval_cfg(tmp_path, [f"ckpt_path={ckpt}", f"suites={{p64: {suite_root / '64x64'}}}",
                               "suite_options.model={self_ensemble: false, order_ensemble: false}",
                               "suite_options.unsure=false"], data=data)
    records = run(cfg)
    out = Path(cfg.paths.output_dir)
    assert records and (out / "test" / "results.md").is_file() and (out / "suites" / "suites.md").is_file()
    logged = next(out.rglob("metrics.csv")).read_text().splitlines()[0].split(",")
    assert "test_suite/p64/model/accurate" in logged and any(k.startswith("test_pipeline/model/") for k in logged)
    assert "test_suite/p64/model/unsure_precision" not in logged  # unsure=false: not measured


class _Recorder:
    """A logger that keeps what ``log_metrics`` sends it."""

    def __init__(self) -> None:
        self.metrics: dict = {}

    def log_metrics(self, metrics: dict, step=None) -> None:
        self.metrics.update(metrics)


def test_run_suites_sends_classic_metrics_to_the_baselines_loggers_and_measures_depth(suite_root, ckpt, tmp_path):
    from src.evaluation.suite_runs import run_suites

    model, classic = _Recorder(), _Recorder()
    options = SuiteOptions(unsure=False, depth=True, model={"self_ensemble": False, "order_ensemble": False})
    run_suites({"p64": suite_root / "64x64"}, ckpt, options, [model], tmp_path, classic_loggers=[classic])
    assert model.metrics and not any(k.split("/")[2] in options.classic for k in model.metrics)
    assert {k.split("/")[2] for k in classic.metrics} == set(options.classic)
    logged = {**model.metrics, **classic.metrics}
    for key in ("test_suite/p64/model/depth_mae", "test_suite/p64/ps3/depth_mae", "test_suite/p64/ps12/depth_ssim"):
        assert math.isfinite(logged[key]) and logged[key] >= 0, key
    for method in ("model", "ps3"):
        assert logged[f"test_suite/p64/{method}/coverage"] == pytest.approx(
            logged[f"test_suite/p64/{method}/accurate"] + logged[f"test_suite/p64/{method}/wrong"])
    assert 0 <= logged["test_suite/p64/model/depth_ssim"] <= 1
    assert (tmp_path / "suites" / "suites.json").is_file()


def test_training_refuses_test_suites_that_do_not_exist_before_any_work(tmp_path):
    from src.train import check_options
    from tests._train_helpers import TINY, compose_train

    cfg = compose_train([*TINY, f"evaluate.suites={{pt: {tmp_path / 'none'}}}"], tmp_path)
    with pytest.raises(ConfigError, match=r"evaluate\.suites\.pt: .*none does not exist; build it with"):
        check_options(cfg)
    cfg = compose_train([*TINY, "evaluate.suites=[a, b]"], tmp_path)
    with pytest.raises(ConfigError, match=r"evaluate\.suites=.*expected a mapping"):
        check_options(cfg)
    cfg = compose_train([*TINY, f"evaluate.suites={{pt: {tmp_path}}}", "evaluate.suite_options.classic=[ps4]"], tmp_path)
    with pytest.raises(ConfigError, match=r"evaluate\.suite_options: .*needs ps3"):
        check_options(cfg)


def test_a_scan_the_checkpoint_cannot_serve_is_refused_with_its_reason_and_the_rest_is_measured(
        suite_root, ckpt, tmp_path, monkeypatch):
    from src.evaluation.suites import evaluate_suites, suite_table, write_suite_results
    from src.models.reconstruction import ScanPeriodRefused

    options = SuiteOptions(classic=("ps3",), unsure=False, refined_classic=False,
                           model={"self_ensemble": False, "order_ensemble": False})
    # trained on 30-40 px periods: the ~4 px scans would need ~8x enlargement (at most 4x)
    far = make_checkpoint(tmp_path / "far.ckpt", sequence="ps3", frames="N", randomize=True, output="fringe",
                          kernel_size=5, confidence_floor=0.3,
                          camera_period={"low": 30.0, "high": 40.0, "median": 35.0, "tile": 64})
    calls, real_phase = [], suites_mod._phase
    monkeypatch.setattr(suites_mod, "_phase", lambda *a, **k: calls.append(k.get("ckpt")) or real_phase(*a, **k))
    (res,) = evaluate_suites({"far": suite_root}, far, options)
    assert calls == [str(far)] * 2  # the model is asked first: a refused scan costs no classic decode
    monkeypatch.setattr(suites_mod, "_phase", real_phase)
    assert res.rows == [] and [Path(r["scan"]).parent.name for r in res.refused] == ["48x64", "64x64"]
    assert all("enlarged" in r["reason"] and str(far) in r["reason"] for r in res.refused)
    assert set(res.checks.values()) == {None}  # nothing measured: no check applies
    assert suite_table([res])[1][0][:4] == ["far", "48x64, 64x64", "0", "2"]

    real = suites_mod.measure_scan

    def refuse_48(scan, *args, **kwargs):
        if Path(scan).parent.name == "48x64":
            raise ScanPeriodRefused(f"ckpt: {scan}: camera period not measurable", (48, 64))
        return real(scan, *args, **kwargs)

    monkeypatch.setattr(suites_mod, "measure_scan", refuse_48)
    both = evaluate_suites({"all": suite_root, "p64": suite_root / "64x64"}, ckpt, options)
    assert [(len(r.rows), len(r.refused)) for r in both] == [(1, 1), (1, 0)]
    timeless = [{m: {k: v for k, v in values.items() if k != "seconds"} for m, values in r.means.items()} for r in both]
    assert timeless[0] == timeless[1]  # the refused scan is in no mean
    assert both[0].checks == both[1].checks
    write_suite_results(tmp_path / "out", both)
    md = (tmp_path / "out" / "suites.md").read_text()
    assert "Refused scans" in md and "48x64/test_0000_gear_shiny: camera period not measurable" in md
    data = json.loads((tmp_path / "out" / "suites.json").read_text())
    assert [len(s["refused"]) for s in data["suites"]] == [1, 0]
    assert list(csv.DictReader((tmp_path / "out" / "suites.csv").open()))[0]["refused"] == "1"
