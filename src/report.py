"""The paper's tables from the MLflow runs.

    python -m src.report                      # newest runs of the local store
    python -m src.report main_run=<run id>    # Tables 1-2 of one run

Table 1: point-cloud coverage per scene family and mean, per method.
Table 2: depth MAE (mm) and depth SSIM per family, mean and std over scenes.
Table 3: the ablations (MGAF / DC / RAMA switches read from each run's params).
Written as Markdown, CSV and bar plots into the run folder and logged as
artifacts of a new MLflow run (tag ``experiment=report``).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import hydra
from omegaconf import DictConfig

import src.utils.resolvers  # noqa: F401
from src.utils.config import ConfigError

log = logging.getLogger("src.report")

PREFIX = "test_pipeline"


def newest_run(client, experiment_id: str, experiment: str):
    """The newest FINISHED run tagged ``experiment`` that has pipeline metrics."""
    runs = client.search_runs([experiment_id], filter_string=f"tags.experiment = '{experiment}' and attributes.status = 'FINISHED'",
                              order_by=["attributes.start_time DESC"], max_results=20)
    for run in runs:
        if any(k.startswith(PREFIX + "/") for k in run.data.metrics):
            return run
    return None


def families_of(metrics: Mapping[str, float], method: str) -> list[str]:
    """Scene families with per-family metrics of ``method`` in a run."""
    names = set()
    for key in metrics:
        parts = key.split("/")
        if len(parts) == 4 and parts[0] == PREFIX and parts[1] == method:
            names.add(parts[2])
    return sorted(names)


def _cell(value: float | None, scale: float = 1.0, fmt: str = "{:.4f}") -> str:
    return "-" if value is None or math.isnan(value) else fmt.format(value * scale)


def table1(metrics: Mapping[str, float], methods: Sequence[str], key: str = "coverage_raw") -> tuple[list[str], list[list[str]], dict]:
    """Coverage (%) per family and mean (``key``: ``coverage_raw`` = eq. 17, or
    ``coverage_accurate``); also returns ``{family: {method: value}}`` for the plot."""
    families = sorted({f for m in methods for f in families_of(metrics, m)})
    header = ["method"] + families + ["mean"]
    rows, plot = [], {f: {} for f in families + ["mean"]}
    for m in methods:
        if f"{PREFIX}/{m}/{key}" not in metrics:
            continue
        row = [m]
        for f in families:
            value = metrics.get(f"{PREFIX}/{m}/{f}/{key}")
            row.append(_cell(value, 100, "{:.1f}"))
            if value is not None:
                plot[f][m] = 100 * value
        mean = metrics[f"{PREFIX}/{m}/{key}"]
        row.append(_cell(mean, 100, "{:.1f}"))
        plot["mean"][m] = 100 * mean
        rows.append(row)
    return header, rows, plot


def table2(metrics: Mapping[str, float], methods: Sequence[str]) -> tuple[list[str], list[list[str]], dict]:
    """Depth MAE and SSIM per family, mean and std."""
    families = sorted({f for m in methods for f in families_of(metrics, m)})
    header = ["method", "metric"] + families + ["mean", "std"]
    rows, plot = [], {f: {} for f in families + ["mean"]}
    for m in methods:
        if f"{PREFIX}/{m}/depth_mae" not in metrics:
            continue
        for key, name in (("depth_mae", "MAE (mm)"), ("depth_ssim", "SSIM")):
            row = [m, name] + [_cell(metrics.get(f"{PREFIX}/{m}/{f}/{key}")) for f in families]
            row += [_cell(metrics.get(f"{PREFIX}/{m}/{key}")), _cell(metrics.get(f"{PREFIX}/{m}/{key}_std"))]
            rows.append(row)
            if key == "depth_mae":
                for f in families:
                    if f"{PREFIX}/{m}/{f}/{key}" in metrics:
                        plot[f][m] = metrics[f"{PREFIX}/{m}/{f}/{key}"]
                plot["mean"][m] = metrics[f"{PREFIX}/{m}/{key}"]
    return header, rows, plot


def _flag(params: Mapping[str, str], key: str, on: str = "True") -> str:
    value = params.get(key)
    return "?" if value is None else ("✓" if value == on else "×")


def table3(runs: Mapping[str, object]) -> tuple[list[str], list[list[str]], dict]:
    """Ablation rows: switches from params, the model's pipeline metrics."""
    header = ["experiment", "MGAF", "DC", "RAMA", "depth MAE (mm)", "depth SSIM", "AAE (rad)", "coverage (%)",
              "accurate cov. (%)", "run"]
    rows, plot = [], {"depth MAE (mm)": {}, "AAE (rad)": {}}
    for name, run in runs.items():
        if run is None:
            rows.append([name, "", "", "", "no finished run", "", "", "", "", ""])
            continue
        p, m = run.data.params, run.data.metrics
        mgaf = "✓" if p.get("augment.name") == "mgaf" else "×"
        rows.append([name, mgaf, _flag(p, "model.net.use_dc"), _flag(p, "model.net.use_rama"),
                     _cell(m.get(f"{PREFIX}/model/depth_mae")), _cell(m.get(f"{PREFIX}/model/depth_ssim")),
                     _cell(m.get(f"{PREFIX}/model/aae_ref12")), _cell(m.get(f"{PREFIX}/model/coverage_raw"), 100, "{:.1f}"),
                     _cell(m.get(f"{PREFIX}/model/coverage_accurate"), 100, "{:.1f}"), run.info.run_id[:8]])
        for key, metric in (("depth MAE (mm)", "depth_mae"), ("AAE (rad)", "aae_ref12")):
            if f"{PREFIX}/model/{metric}" in m:
                plot[key][name] = m[f"{PREFIX}/model/{metric}"]
    return header, rows, plot


def _csv(header, rows) -> str:
    return "\n".join(",".join(str(c) for c in r) for r in [header, *rows]) + "\n"


def build_report(cfg: DictConfig) -> dict[str, Path]:
    from mlflow.tracking import MlflowClient

    from src.utils.atomic import atomic_write_text
    from src.utils.figures import bar_plot
    from src.utils.tables import markdown_table

    client = MlflowClient(tracking_uri=cfg.tracking_uri)
    experiment = client.get_experiment_by_name(cfg.mlflow_experiment)
    if experiment is None:
        raise ConfigError(f"MLflow experiment {cfg.mlflow_experiment!r} not found at {cfg.tracking_uri}: "
                          "train first (python -m src.train) or set tracking_uri / mlflow_experiment")
    if cfg.main_run:
        main = client.get_run(cfg.main_run)
    else:
        main = next((r for r in (newest_run(client, experiment.experiment_id, e) for e in cfg.table_experiments) if r), None)
    if main is None:
        raise ConfigError(f"no finished run with pipeline metrics among experiments {list(cfg.table_experiments)}: "
                          "run python -m src.train first, or pass main_run=<run id>")
    out = Path(cfg.paths.output_dir)
    files: dict[str, Path] = {}
    methods = list(cfg.methods)
    h1, r1, p1 = table1(main.data.metrics, methods)
    h1a, r1a, p1a = table1(main.data.metrics, methods, "coverage_accurate")
    h2, r2, p2 = table2(main.data.metrics, methods)
    ablations = {name: newest_run(client, experiment.experiment_id, name) for name in cfg.ablations}
    h3, r3, p3 = table3(ablations)
    source = f"run {main.info.run_id} (experiment {main.data.tags.get('experiment')})"
    md = (f"# Results\n\nTables 1-2 from {source}.\n\n## Table 1: coverage (%) per scene family\n\n" + markdown_table(h1, r1)
          + "\n## Table 1b: accurate coverage (%, points within 0.1 rad of the reference)\n\n" + markdown_table(h1a, r1a)
          + "\n## Table 2: depth MAE (mm) and SSIM per scene family\n\n" + markdown_table(h2, r2)
          + "\n## Table 3: ablations (model metrics of each experiment's newest run)\n\n" + markdown_table(h3, r3))
    files["report.md"] = atomic_write_text(out / "report.md", md)
    tables = {"table1_coverage": (h1, r1), "table1b_accurate_coverage": (h1a, r1a), "table2_depth": (h2, r2),
              "table3_ablations": (h3, r3)}
    for name, (h, r) in tables.items():
        files[f"{name}.csv"] = atomic_write_text(out / f"{name}.csv", _csv(h, r))
    if r1:
        files["coverage.png"] = bar_plot(p1, out / "coverage.png", "coverage (%)")
    if r1a:
        files["accurate_coverage.png"] = bar_plot(p1a, out / "accurate_coverage.png", "accurate coverage (%)")
    if r2:
        files["depth_mae.png"] = bar_plot(p2, out / "depth_mae.png", "depth MAE (mm)")
    if any(p3.values()):
        files["ablations.png"] = bar_plot({k: v for k, v in p3.items() if v}, out / "ablations.png", "value")
    print(md)
    return files


def run(cfg: DictConfig) -> dict[str, Path]:
    from src.utils.instantiators import instantiate_loggers
    from src.utils.logging_utils import log_artifact

    files = build_report(cfg)
    loggers = instantiate_loggers(cfg.get("logger"))
    for path in files.values():
        log_artifact(loggers, path, "report")
    for lg in loggers:
        lg.finalize("success")
    return files


@hydra.main(version_base="1.3", config_path="../conf", config_name="report")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
