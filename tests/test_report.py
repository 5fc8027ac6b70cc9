"""Report tables from run metrics and tags (pure functions; the CLI on a real
two-run sweep runs in test_train_runs)."""
import math
from pathlib import Path
from types import SimpleNamespace

from omegaconf import OmegaConf

from src.evaluation.study import (Column, RunGroup, baseline_groups, compare, group_runs, method_rows, metric_table,
                                  suite_metric, twin_metric)
from src.evaluation.study_report import ablation_table, conclusions


def _run(run_id, experiment="main", budget="max_epochs 45", seed="1", offset=0.0, epochs=45, methods=("model",),
         role="train", test_set="abc", suite_offset=0.0, **tags):
    m = {"epoch": float(epochs - 1)}
    for method, cov, mae in (("model", 0.95, 0.1), ("ps3", 0.7, 0.5)):
        if method not in methods:
            continue
        m[f"test_pipeline/{method}/coverage_raw"] = cov + offset
        m[f"test_pipeline/{method}/coverage_accurate"] = cov - 0.1 + offset
        m[f"test_pipeline/{method}/depth_mae"] = mae + offset
        m[f"test_pipeline/{method}/depth_ssim"] = 1 - mae
        m[f"test_pipeline/{method}/aae_ref12"] = mae / 10 + offset
        m[f"test_suite/pt/{method}/accurate"] = cov - 0.2 + suite_offset
        m[f"test_suite/pt/{method}/mae_rad"] = mae / 5
        for fam, d in (("blade", -0.01), ("gear", 0.01)):
            m[f"test_pipeline/{method}/{fam}/coverage_raw"] = cov + d + offset
            m[f"test_pipeline/{method}/{fam}/depth_mae"] = mae + d + offset
            m[f"test_pipeline/{method}/{fam}/depth_ssim"] = 1 - mae
    tags = {"experiment": experiment, "budget": budget, "seed": seed, "role": role, "test_set": test_set, **tags}
    return SimpleNamespace(data=SimpleNamespace(metrics=m, params={}, tags=tags),
                           info=SimpleNamespace(run_id=run_id, run_name=f"{experiment}-s{seed}"))


COVERAGE = [Column("blade", twin_metric("coverage_raw", "blade"), 100, 1), Column("gear", twin_metric("coverage_raw", "gear"), 100, 1),
            Column("mean", twin_metric("coverage_raw"), 100, 1)]


def _cfg(**extra):
    return OmegaConf.create({"ablations": ["ablation_x", "full", "missing"], "suite": "pt", "reference": "full",
                             "components": {"X": "ablation_x"}, "baseline_nets": ["baseline_y"],
                             "names": {"full": "Net", "baseline_y": "Y"},
                             "paper": {"table3": {"full": [0.05, 0.86]}}, **extra})


def test_runs_of_another_budget_make_their_own_row_never_a_replacement():
    runs = [_run("a", seed="1"), _run("b", seed="2", offset=0.02),
            _run("c", budget="max_epochs 2", epochs=2, offset=-0.5), _run("d", experiment="other")]
    groups = group_runs(runs, ["main"])
    assert [(g.experiment, g.budget, [r.info.run_id for r in g.runs]) for g in groups] == \
        [("main", "max_epochs 45", ["a", "b"]), ("main", "max_epochs 2", ["c"])]
    assert groups[0].epochs == "45" and groups[1].epochs == "2"
    rows = method_rows(["model"], groups, [], {"main": "Net (main job)"})
    header, text, plot, errors = metric_table(rows, COVERAGE)
    assert header == ["method", "runs of", "budget", "epochs", "n", "blade", "gear", "mean"]
    assert [r.label for r in rows] == ["Net (main job) (max_epochs 45)", "Net (main job) (max_epochs 2)"]
    assert text[0] == ["Net (main job) (max_epochs 45)", "main", "max_epochs 45", "45", "2", "95.0 ± 1.4", "97.0 ± 1.4", "96.0 ± 1.4"]
    assert text[1][1:5] == ["main", "max_epochs 2", "2", "1"] and text[1][-1] == "45.0"  # one run: no ± std
    assert {k: round(v, 6) for k, v in plot["mean"].items()} == {"Net (main job) (max_epochs 45)": 96.0,
                                                                 "Net (main job) (max_epochs 2)": 45.0}
    assert round(errors["mean"]["Net (main job) (max_epochs 45)"], 3) == 1.414


def test_classic_methods_come_from_the_baselines_run_of_the_same_test_set_with_suite_and_paper_columns():
    groups = group_runs([_run("a"), _run("b", seed="2")], ["main"])
    baselines = baseline_groups(groups, [_run("x", role="baselines", test_set="other", methods=("ps3",)),
                                         _run("y", role="baselines", methods=("ps3",), experiment="baselines")])
    assert [r.info.run_id for g in baselines for r in g.runs] == ["y"]
    rows = method_rows(["model", "model_raw", "ps3", "ps12"], groups, baselines, {"ps3": "3-step"})  # ps12, model_raw: logged nowhere
    assert [(r.label, r.group.experiment) for r in rows] == [("main", "main"), ("3-step", "baselines")]
    columns = [Column("mean", twin_metric("coverage_raw"), 100, 1), Column("pt", suite_metric("pt", "coverage_accurate"), 100, 1)]
    header, text, _, _ = metric_table(rows, columns, {"ps3": 70.8}, "paper")
    assert header[-3:] == ["mean", "pt", "paper"]
    assert text[0][-3:] == ["95.0 ± 0.0", "75.0 ± 0.0", "-"] and text[1][-3:] == ["70.0", "50.0", "70.8"]


def test_ablation_table_reads_switches_from_tags_names_missing_experiments_and_the_paper():
    runs = [_run("a", experiment="ablation_x", mgaf="false", dc="true", rama="false"),
            _run("b", experiment="ablation_x", seed="2", mgaf="false", dc="true", rama="false"),
            _run("c", experiment="full", mgaf="true", dc="true", rama="true")]
    title, header, rows, plot, _ = ablation_table(_cfg(), group_runs(runs, ["ablation_x", "full", "missing"]), "pt")
    assert header[:7] == ["experiment", "MGAF", "DC", "RAMA", "budget", "epochs", "n"]
    assert header[-2:] == ["paper MAE", "paper SSIM"]
    assert rows[0][:8] == ["ablation_x", "×", "✓", "×", "max_epochs 45", "45", "2", "0.1000 ± 0.0000"]
    assert rows[0][-2:] == ["-", "-"] and rows[1][-2:] == ["0.05", "0.86"]
    assert rows[2][0] == "missing" and "no finished run" in rows[2] and len(rows[2]) == len(header)
    assert plot["twin depth MAE (mm)"] == {"ablation_x": 0.1, "full": 0.1}


def test_compare_counts_a_difference_only_beyond_two_standard_errors():
    full = RunGroup("full", "b", [_run("a", offset=0.0), _run("b", offset=0.01), _run("c", offset=-0.01)])
    close = RunGroup("x", "b", [_run("d", offset=0.005), _run("e", offset=-0.005), _run("f", offset=0.012)])
    far = RunGroup("x", "b", [_run("g", offset=0.2), _run("h", offset=0.21), _run("i", offset=0.19)])
    key = "test_pipeline/model/depth_mae"
    assert compare(full, close, key, True, "better", "worse").verdict.startswith("within seed noise")
    result = compare(full, far, key, True, "better", "worse")
    assert result.verdict == "worse" and math.isclose(result.delta, 0.2) and math.isclose(result.se, math.sqrt(2 * 0.01 ** 2 / 3))
    assert compare(full, RunGroup("x", "b", far.runs[:1]), key, True, "b", "w").verdict.startswith("no seed noise")


def test_conclusions_judge_each_component_and_baseline_net_against_the_reference():
    full = [_run(f"f{k}", experiment="full", offset=o) for k, o in enumerate((0.0, 0.01, -0.01))]
    worse = [_run(f"x{k}", experiment="ablation_x", offset=0.3 + o) for k, o in enumerate((0.0, 0.01, -0.01))]
    groups = group_runs(full + worse, ["full", "ablation_x", "baseline_y"])
    header, rows, sentences = conclusions(_cfg(), groups, "pt")
    assert header[2] == "full" and header[-2] == "t" and len(rows) == 6  # 4 twin metrics + 2 suite metrics, one comparison
    by_metric = {r[1]: r[-1] for r in rows}
    assert by_metric["twin AAE (rad)"] == "removing it is worse: it helps"
    assert by_metric["twin accurate cov. (%)"] == "removing it is better: it hurts"  # offset raises coverage too
    assert by_metric["pt accurate cov. (%)"].startswith("within seed noise")
    assert "helps on 2 of 6 metrics, hurts on 1, and is within seed noise (or unmeasured) on 3" in sentences[0]
    assert "no finished run" in sentences[1]


def test_per_scene_values_read_quoted_and_unquoted_labels(tmp_path):
    from src.evaluation.study_report import _scene_values

    path = tmp_path / "results.csv"
    path.write_text('method,label,scene,aae_ref12\nmodel,"Net, every pixel",3,0.5\n'
                    'model_raw,Net, every pixel,4,0.25\nps3,3-step,4,\n')
    values = _scene_values(path, "aae_ref12")
    assert sorted(values) == [("model", "3"), ("model_raw", "4"), ("ps3", "4")]
    assert values[("model", "3")] == 0.5 and values[("model_raw", "4")] == 0.25 and math.isnan(values[("ps3", "4")])
    assert _scene_values(path, "other") == {}


def test_suite_heatmap_rows_average_a_nets_seeds_and_take_classic_rows_from_one_run(tmp_path):
    import json

    from src.evaluation.study import Row
    from src.evaluation.study_report import suite_scene_aae

    def suites_json(offset):
        rows = [{"scan": f"/x/test_000{k}_gear_shiny", "model/mae_rad": 0.1 * k + offset, "ps3/mae_rad": 0.3} for k in (1, 2)]
        return json.dumps({"suites": [{"name": "pt", "rows": rows}, {"name": "other", "rows": []}]})

    class Client:
        def download_artifacts(self, run_id, path, dst):
            if run_id == "none":
                raise OSError("no such artifact")
            out = Path(dst) / path
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(suites_json({"a": 0.0, "b": 0.1}[run_id]))
            return str(out)

    net = RunGroup("full", "b", [_run("a"), _run("b"), _run("none")])
    classic = RunGroup("baselines", "-", [_run("base", role="baselines")])
    rows = [Row("Net", "model", net), Row("Net [model_raw]", "model_raw", net), Row("3-step", "ps3", classic)]
    heat = suite_scene_aae(Client(), rows, "pt", net.runs)
    assert list(heat) == ["Net", "3-step"]
    assert [round(v, 6) for v in heat["Net"]] == [0.15, 0.25] and heat["3-step"] == [0.3, 0.3]


def test_welch_threshold_is_the_t_quantile_at_welch_satterthwaite_degrees_of_freedom():
    from src.evaluation.study import welch_threshold

    assert round(welch_threshold(1.0, 3, 1.0, 3), 3) == 2.776  # equal variances, 3 + 3 runs: df 4
    assert round(welch_threshold(1.0, 30, 1.0, 30), 2) == 2.00
    assert welch_threshold(1.0, 3, 0.001, 3) > welch_threshold(1.0, 3, 1.0, 3)  # one noisy side: df -> 2


def test_budget_sentences_set_a_longer_run_against_the_studys_seeds():
    from src.evaluation.study_report import budget_sentences

    groups = group_runs([_run("a", budget="max_epochs 30"), _run("b", budget="max_epochs 30", seed="2"),
                         _run("c", budget="max_epochs 120", offset=0.01), _run("d", experiment="other")], ["main", "other"])
    (sentence,) = budget_sentences(groups, "pt", "test_pipeline/model/aae_ref12")
    assert sentence.startswith("- `main` at `max_epochs 120` (1 run(s)) against `max_epochs 30` (2)")
    assert "twin accurate cov. (%) 86.0 against 85.0" in sentence and "pt accurate cov. (%) 75.0 against 75.0" in sentence


def test_report_refuses_a_publish_target_that_is_not_markdown_before_reading_any_run(tmp_path):
    from tests._train_helpers import run_module

    done = run_module("src.report", [f"paths.log_dir={tmp_path}", "study=none", f"publish={tmp_path}/results"])
    assert done.returncode == 2 and "report: error: publish=" in done.stderr and "Markdown" in done.stderr
    assert not (tmp_path / "mlflow.db").exists()  # refused before the store was opened
