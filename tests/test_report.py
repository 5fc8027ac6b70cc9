"""Report tables from run metrics (pure functions; the full CLI runs in test_train_runs)."""
from types import SimpleNamespace

from src.report import table1, table2, table3


def _metrics():
    m = {}
    for method, cov, mae in (("model", 0.95, 0.1), ("ps3", 0.7, 0.5)):
        m[f"test_pipeline/{method}/coverage_raw"] = cov
        m[f"test_pipeline/{method}/depth_mae"] = mae
        m[f"test_pipeline/{method}/depth_mae_std"] = mae / 10
        m[f"test_pipeline/{method}/depth_ssim"] = 1 - mae
        for fam, d in (("blade", -0.01), ("gear", 0.01)):
            m[f"test_pipeline/{method}/{fam}/coverage_raw"] = cov + d
            m[f"test_pipeline/{method}/{fam}/depth_mae"] = mae + d
            m[f"test_pipeline/{method}/{fam}/depth_ssim"] = 1 - mae
    return m


def test_table1_coverage_per_family_and_mean():
    header, rows, plot = table1(_metrics(), ["model", "ps3", "ps12"])
    assert header == ["method", "blade", "gear", "mean"]
    assert rows == [["model", "94.0", "96.0", "95.0"], ["ps3", "69.0", "71.0", "70.0"]]  # ps12 not logged: no row
    assert plot["mean"]["ps3"] == 70.0


def test_table2_depth_mean_and_std():
    header, rows, _ = table2(_metrics(), ["model", "ps3"])
    assert header[-2:] == ["mean", "std"]
    mae_row = rows[2]
    assert mae_row[:2] == ["ps3", "MAE (mm)"] and mae_row[-2:] == ["0.5000", "0.0500"]


def test_table3_reads_switches_from_params():
    run = SimpleNamespace(data=SimpleNamespace(params={"augment.name": "none", "model.net.use_dc": "True",
                                                       "model.net.use_rama": "False"}, metrics=_metrics()),
                          info=SimpleNamespace(run_id="abcdef123456"))
    header, rows, plot = table3({"ablation_x": run, "missing": None})
    assert rows[0][:4] == ["ablation_x", "×", "✓", "×"] and rows[0][4] == "0.1000"
    assert rows[1][4] == "no finished run"
    assert plot["depth MAE (mm)"] == {"ablation_x": 0.1}


def test_table1_accurate_coverage_key():
    m = _metrics()
    m["test_pipeline/ps3/coverage_accurate"] = 0.5
    m["test_pipeline/ps3/blade/coverage_accurate"] = 0.4
    header, rows, _ = table1(m, ["model", "ps3"], "coverage_accurate")
    assert rows == [["ps3", "40.0", "-", "50.0"]]
