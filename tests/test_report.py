"""Report tables from run metrics and tags (pure functions; the CLI on a real
two-run sweep runs in test_train_runs)."""
from types import SimpleNamespace

from src.report import RunGroup, baseline_groups, group_runs, table1, table2, table3


def _run(run_id, experiment="main", budget="max_epochs 45", seed="1", offset=0.0, epochs=45, methods=("model",),
         role="train", test_set="abc", **tags):
    m = {"epoch": float(epochs - 1)}
    for method, cov, mae in (("model", 0.95, 0.1), ("ps3", 0.7, 0.5)):
        if method not in methods:
            continue
        m[f"test_pipeline/{method}/coverage_raw"] = cov + offset
        m[f"test_pipeline/{method}/depth_mae"] = mae + offset
        m[f"test_pipeline/{method}/depth_ssim"] = 1 - mae
        m[f"test_pipeline/{method}/aae_ref12"] = mae / 10
        for fam, d in (("blade", -0.01), ("gear", 0.01)):
            m[f"test_pipeline/{method}/{fam}/coverage_raw"] = cov + d + offset
            m[f"test_pipeline/{method}/{fam}/depth_mae"] = mae + d + offset
            m[f"test_pipeline/{method}/{fam}/depth_ssim"] = 1 - mae
    tags = {"experiment": experiment, "budget": budget, "seed": seed, "role": role, "test_set": test_set, **tags}
    return SimpleNamespace(data=SimpleNamespace(metrics=m, params={}, tags=tags),
                           info=SimpleNamespace(run_id=run_id, run_name=f"{experiment}-s{seed}"))


def test_runs_of_another_budget_make_their_own_row_never_a_replacement():
    runs = [_run("a", seed="1"), _run("b", seed="2", offset=0.02),
            _run("c", budget="max_epochs 2", epochs=2, offset=-0.5), _run("d", experiment="other")]
    groups = group_runs(runs, ["main"])
    assert [(g.experiment, g.budget, [r.info.run_id for r in g.runs]) for g in groups] == \
        [("main", "max_epochs 45", ["a", "b"]), ("main", "max_epochs 2", ["c"])]
    assert groups[0].epochs == "45" and groups[1].epochs == "2"
    header, rows, plot, errors, order = table1(groups, [], ["model"])
    assert header == ["method", "runs of", "budget", "epochs", "n", "blade", "gear", "mean"]
    assert rows[0] == ["model", "main", "max_epochs 45", "45", "2", "95.0 ± 1.4", "97.0 ± 1.4", "96.0 ± 1.4"]
    assert rows[1][:5] == ["model", "main", "max_epochs 2", "2", "1"] and rows[1][-1] == "45.0"  # one run: no ± std
    assert order == ["model (main, max_epochs 45)", "model (main, max_epochs 2)"]
    assert plot["mean"][order[0]] == 96.0 and round(errors["mean"][order[0]], 3) == 1.414


def test_classic_methods_come_from_the_baselines_run_of_the_same_test_set():
    groups = group_runs([_run("a"), _run("b", seed="2")], ["main"])
    baselines = baseline_groups(groups, [_run("x", role="baselines", test_set="other", methods=("ps3",)),
                                         _run("y", role="baselines", methods=("ps3",), experiment="baselines")])
    assert [r.info.run_id for g in baselines for r in g.runs] == ["y"]
    _, rows, _, _, order = table1(groups, baselines, ["model", "ps3", "ps12"])  # ps12 logged nowhere: no row
    assert [r[:2] for r in rows] == [["model", "main"], ["ps3", "baselines"]] and order[1] == "ps3"
    assert rows[1][-1] == "70.0"


def test_table2_depth_mean_and_std_over_seeds():
    groups = group_runs([_run("a"), _run("b", seed="2", offset=0.02)], ["main"])
    header, rows, plot, _, _ = table2(groups, [], ["model"])
    assert header[-4:] == ["metric", "blade", "gear", "mean"]
    assert rows[0][5] == "MAE (mm)" and rows[0][-1] == "0.1100 ± 0.0141"
    assert rows[1][5] == "SSIM" and rows[1][-1] == "0.9000 ± 0.0000"


def test_table3_reads_switches_from_tags_and_names_missing_experiments():
    runs = [_run("a", experiment="ablation_x", mgaf="false", dc="true", rama="false"),
            _run("b", experiment="ablation_x", seed="2", mgaf="false", dc="true", rama="false")]
    header, rows, plot, _, order = table3(group_runs(runs, ["ablation_x", "missing"]), ["ablation_x", "missing"])
    assert header[:7] == ["experiment", "MGAF", "DC", "RAMA", "budget", "epochs", "n"]
    assert rows[0][:7] == ["ablation_x", "×", "✓", "×", "max_epochs 45", "45", "2"]
    assert rows[0][7] == "0.1000 ± 0.0000"
    assert rows[1][0] == "missing" and "no finished run" in rows[1]
    assert plot["depth MAE (mm)"] == {"ablation_x": 0.1} and order == ["ablation_x"]


def test_run_group_epochs_range():
    group = RunGroup("main", "max_time 00:00:08:15", [_run("a", epochs=30), _run("b", epochs=34)])
    assert group.epochs == "30-34"
