"""The paper's tables from a study's MLflow runs.

    python -m src.report                            # the default study (shinyscan)
    python -m src.report study=ablations            # another study (one MLflow experiment each)
    python -m src.report "filter=tags.budget = 'max_time 00:00:20:00, max_epochs 300'"

Runs are picked by study and tag, never by age: every FINISHED training run
(tag ``role=train``) of the study whose ``experiment`` tag is listed takes
part, and runs of one experiment with different budgets make separate rows,
so a short trial run never stands in for the real one. Each cell is the mean
± std over the runs (seeds) of its row; the classic baselines come from the
study's ``baselines`` run of the same test set (``src.utils.baselines``).

Table 1: point-cloud coverage per scene family and mean, per method.
Table 2: depth MAE (mm) and depth SSIM per family and mean.
Table 3: the ablations (MGAF / DC / RAMA switches from each run's tags).
Written as Markdown, CSV and bar plots into the report's run folder, with
``runs_used.csv`` naming every run, and logged as artifacts of a ``report``
run in the experiment ``<study>-reports``.
"""
from __future__ import annotations

import logging
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import hydra
from omegaconf import DictConfig

import src.utils.resolvers  # noqa: F401
from src.utils.config import ConfigError

log = logging.getLogger("src.report")

PREFIX = "test_pipeline"
LABEL_COLUMNS = ["method", "runs of", "budget", "epochs", "n"]


@dataclass
class RunGroup:
    """Runs that make one table row: one ``experiment`` tag at one ``budget`` (or one ``baselines`` run)."""

    experiment: str
    budget: str
    runs: list = field(default_factory=list)

    @property
    def epochs(self) -> str:
        """Epochs trained (last logged ``epoch`` + 1), as a value or a range over the runs."""
        done = sorted({int(r.data.metrics["epoch"]) + 1 for r in self.runs if "epoch" in r.data.metrics})
        if not done:
            return "-"
        return str(done[0]) if len(done) == 1 else f"{done[0]}-{done[-1]}"

    def labels(self, method: str) -> list[str]:
        return [method, self.experiment, self.budget, self.epochs, str(len(self.runs))]


def study_runs(client, experiment_id: str, role: str, extra_filter: str | None = None) -> list:
    """Every FINISHED run of ``role`` (``train``, ``baselines``) in the study, oldest first."""
    query = f"tags.role = '{role}' and attributes.status = 'FINISHED'"
    if extra_filter:
        query += f" and {extra_filter}"
    return list(client.search_runs([experiment_id], filter_string=query, order_by=["attributes.start_time ASC"],
                                   max_results=50000))


def group_runs(runs: Sequence, experiments: Sequence[str]) -> list[RunGroup]:
    """``runs`` grouped by (``experiment`` tag, ``budget`` tag), in the order of ``experiments``."""
    groups: dict[tuple[str, str], RunGroup] = {}
    for name in experiments:
        for run in runs:
            if run.data.tags.get("experiment") == name:
                key = (name, run.data.tags.get("budget", "?"))
                groups.setdefault(key, RunGroup(*key)).runs.append(run)
    return list(groups.values())


def baseline_groups(groups: Sequence[RunGroup], baselines: Sequence) -> list[RunGroup]:
    """The ``baselines`` runs of the test sets that ``groups``' runs were tested on, one group each."""
    digests = list(dict.fromkeys(r.data.tags.get("test_set") for g in groups for r in g.runs))
    out = []
    for digest in digests:
        found = [b for b in baselines if digest is not None and b.data.tags.get("test_set") == digest]
        if found:
            out.append(RunGroup("baselines", "-", found[:1]))
    return out


def stats(runs: Sequence, key: str) -> tuple[float, float, int]:
    """Mean and sample std of metric ``key`` over ``runs`` that logged it (std NaN below two runs)."""
    values = [float(r.data.metrics[key]) for r in runs if key in r.data.metrics and math.isfinite(r.data.metrics[key])]
    if not values:
        return math.nan, math.nan, 0
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else math.nan, len(values)


def _cell(mean: float, std: float = math.nan, scale: float = 1.0, digits: int = 4) -> str:
    if math.isnan(mean):
        return "-"
    text = f"{mean * scale:.{digits}f}"
    return text if math.isnan(std) else f"{text} ± {std * scale:.{digits}f}"


def families_of(runs: Sequence, method: str) -> list[str]:
    """Scene families with per-family metrics of ``method`` in any of ``runs``."""
    names = set()
    for run in runs:
        for key in run.data.metrics:
            parts = key.split("/")
            if len(parts) == 4 and parts[0] == PREFIX and parts[1] == method:
                names.add(parts[2])
    return sorted(names)


def method_rows(method: str, groups: Sequence[RunGroup], baselines: Sequence[RunGroup], key: str) -> list[RunGroup]:
    """The groups that hold ``method``'s metric ``key``: the training groups for a network, the
    baselines run (or, for runs logged with their baselines, the training groups) for a classic method."""
    metric = f"{PREFIX}/{method}/{key}"
    found = [RunGroup(g.experiment, g.budget, [r for r in g.runs if metric in r.data.metrics]) for g in groups]
    found = [g for g in found if g.runs]
    if not found:
        found = [g for g in baselines if any(metric in r.data.metrics for r in g.runs)]
    return found


def _label(method: str, group: RunGroup) -> str:
    return method if group.experiment == "baselines" else f"{method} ({group.experiment}, {group.budget})"


def table1(groups: Sequence[RunGroup], baselines: Sequence[RunGroup], methods: Sequence[str],
           key: str = "coverage_raw") -> tuple[list[str], list[list[str]], dict, dict, list[str]]:
    """Coverage (%) per family and mean ± std over seeds (``key``: ``coverage_raw`` = eq. 17, or
    ``coverage_accurate``). Returns header, rows, ``{family: {label: mean}}``, the same for the std
    and the row labels in table order (for the plot)."""
    every = [r for g in [*groups, *baselines] for r in g.runs]
    families = sorted({f for m in methods for f in families_of(every, m)})
    header = LABEL_COLUMNS + families + ["mean"]
    rows, plot, errors, order = [], {f: {} for f in families + ["mean"]}, {f: {} for f in families + ["mean"]}, []
    for method in methods:
        for group in method_rows(method, groups, baselines, key):
            label = _label(method, group)
            row = group.labels(method)
            for family in families + ["mean"]:
                metric = f"{PREFIX}/{method}/{key}" if family == "mean" else f"{PREFIX}/{method}/{family}/{key}"
                mean, std, _ = stats(group.runs, metric)
                row.append(_cell(mean, std, 100, 1))
                if not math.isnan(mean):
                    plot[family][label], errors[family][label] = 100 * mean, 100 * std
            rows.append(row)
            order.append(label)
    return header, rows, plot, errors, order


def table2(groups: Sequence[RunGroup], baselines: Sequence[RunGroup],
           methods: Sequence[str]) -> tuple[list[str], list[list[str]], dict, dict, list[str]]:
    """Depth MAE (mm) and SSIM per family and mean ± std over seeds; plot data of the MAE."""
    every = [r for g in [*groups, *baselines] for r in g.runs]
    families = sorted({f for m in methods for f in families_of(every, m)})
    header = LABEL_COLUMNS + ["metric"] + families + ["mean"]
    rows, plot, errors, order = [], {f: {} for f in families + ["mean"]}, {f: {} for f in families + ["mean"]}, []
    for method in methods:
        for group in method_rows(method, groups, baselines, "depth_mae"):
            label = _label(method, group)
            for key, name in (("depth_mae", "MAE (mm)"), ("depth_ssim", "SSIM")):
                row = group.labels(method) + [name]
                for family in families + ["mean"]:
                    metric = f"{PREFIX}/{method}/{key}" if family == "mean" else f"{PREFIX}/{method}/{family}/{key}"
                    mean, std, _ = stats(group.runs, metric)
                    row.append(_cell(mean, std))
                    if key == "depth_mae" and not math.isnan(mean):
                        plot[family][label], errors[family][label] = mean, std
                rows.append(row)
            order.append(label)
    return header, rows, plot, errors, order


ABLATION_METRICS = (("depth MAE (mm)", "depth_mae", 1.0, 4), ("depth SSIM", "depth_ssim", 1.0, 4),
                    ("AAE (rad)", "aae_ref12", 1.0, 4), ("coverage (%)", "coverage_raw", 100.0, 1),
                    ("accurate cov. (%)", "coverage_accurate", 100.0, 1))


def _switch(run, tag: str, param: str, on: str = "True") -> str:
    value = run.data.tags.get(tag)
    if value is None:  # a run logged before the switches were tags
        value = run.data.params.get(param)
        value = None if value is None else str(value == on).lower()
    return {"true": "✓", "false": "×", "n/a": "n/a"}.get(value, "?")


def table3(groups: Sequence[RunGroup], names: Sequence[str]) -> tuple[list[str], list[list[str]], dict, dict, list[str]]:
    """Ablation rows, one per (experiment, budget): switches from tags, the model's pipeline metrics
    as mean ± std over seeds; an experiment without finished runs says so."""
    header = ["experiment", "MGAF", "DC", "RAMA", "budget", "epochs", "n"] + [m[0] for m in ABLATION_METRICS]
    plot, errors, order, rows = {"depth MAE (mm)": {}, "AAE (rad)": {}}, {"depth MAE (mm)": {}, "AAE (rad)": {}}, [], []
    for name in names:
        found = [g for g in groups if g.experiment == name]
        if not found:
            rows.append([name, "", "", "", "", "", "0", "no finished run"] + [""] * (len(ABLATION_METRICS) - 1))
            continue
        for group in found:
            first = group.runs[0]
            row = [name, _switch(first, "mgaf", "augment.name", "mgaf"), _switch(first, "dc", "model.net.use_dc"),
                   _switch(first, "rama", "model.net.use_rama"), group.budget, group.epochs, str(len(group.runs))]
            label = name if len(found) == 1 else f"{name} ({group.budget})"
            for title, metric, scale, digits in ABLATION_METRICS:
                mean, std, _ = stats(group.runs, f"{PREFIX}/model/{metric}")
                row.append(_cell(mean, std, scale, digits))
                if title in plot and not math.isnan(mean):
                    plot[title][label], errors[title][label] = mean, std
            rows.append(row)
            order.append(label)
    return header, rows, plot, errors, order


def _csv(header, rows) -> str:
    def quote(cell) -> str:
        text = str(cell)
        return f'"{text}"' if "," in text else text

    return "\n".join(",".join(quote(c) for c in r) for r in [header, *rows]) + "\n"


def runs_used(sections: Mapping[str, Sequence[RunGroup]]) -> list[list[str]]:
    """``[table, experiment, budget, seed, run name, run id]`` of every run a table used."""
    rows = []
    for table, groups in sections.items():
        for group in groups:
            for run in group.runs:
                rows.append([table, group.experiment, group.budget, run.data.tags.get("seed", "-"),
                             run.info.run_name or "-", run.info.run_id])
    return rows


def build_report(cfg: DictConfig) -> tuple[dict[str, Path], list[list[str]]]:
    """Tables, plots and ``runs_used.csv`` into the run folder; returns the files and the runs used."""
    from mlflow.tracking import MlflowClient

    from src.utils.atomic import atomic_write_text
    from src.utils.figures import bar_plot
    from src.utils.tables import markdown_table

    client = MlflowClient(tracking_uri=cfg.tracking_uri)
    experiment = client.get_experiment_by_name(cfg.study)
    if experiment is None:
        raise ConfigError(f"study={cfg.study!r}: no such MLflow experiment at {cfg.tracking_uri}; train first "
                          "(python -m src.train study=...) or set tracking_uri / study")
    train_runs = study_runs(client, experiment.experiment_id, "train", cfg.get("filter"))
    main = group_runs(train_runs, list(cfg.table_experiments))
    if not main:
        raise ConfigError(f"study {cfg.study!r} has no finished training run tagged with one of the experiments "
                          f"table_experiments={list(cfg.table_experiments)}"
                          + (f" and filter {cfg.filter!r}" if cfg.get("filter") else "")
                          + f"; its experiments: {sorted({r.data.tags.get('experiment', '?') for r in train_runs})}")
    baselines = baseline_groups(main, study_runs(client, experiment.experiment_id, "baselines"))
    ablations = group_runs(train_runs, list(cfg.ablations))
    methods = list(cfg.methods)
    h1, r1, p1, e1, o1 = table1(main, baselines, methods)
    h1a, r1a, p1a, e1a, o1a = table1(main, baselines, methods, "coverage_accurate")
    h2, r2, p2, e2, o2 = table2(main, baselines, methods)
    h3, r3, p3, e3, o3 = table3(ablations, list(cfg.ablations))
    used = runs_used({"tables 1-2": main, "tables 1-2 baselines": baselines, "table 3": ablations})

    out = Path(cfg.paths.output_dir)
    cells = "Each cell: mean ± std over the row's runs (n; one per seed)."
    md = (f"# Results of study `{cfg.study}`\n\n{cells} Runs: `runs_used.csv`.\n\n"
          "## Table 1: coverage (%) per scene family\n\n" + markdown_table(h1, r1)
          + "\n## Table 1b: accurate coverage (%, points within 0.1 rad of the reference)\n\n" + markdown_table(h1a, r1a)
          + "\n## Table 2: depth MAE (mm) and SSIM per scene family\n\n" + markdown_table(h2, r2)
          + "\n## Table 3: ablations (the model's metrics)\n\n" + markdown_table(h3, r3))
    files = {"report.md": atomic_write_text(out / "report.md", md)}
    tables = {"table1_coverage": (h1, r1), "table1b_accurate_coverage": (h1a, r1a), "table2_depth": (h2, r2),
              "table3_ablations": (h3, r3),
              "runs_used": (["table", "experiment", "budget", "seed", "run name", "run id"], used)}
    for name, (h, r) in tables.items():
        files[f"{name}.csv"] = atomic_write_text(out / f"{name}.csv", _csv(h, r))
    plots = (("coverage.png", p1, e1, o1, "coverage (%)", "higher"),
             ("accurate_coverage.png", p1a, e1a, o1a, "accurate coverage (%)", "higher"),
             ("depth_mae.png", p2, e2, o2, "depth MAE (mm)", "lower"),
             ("ablations.png", {k: v for k, v in p3.items() if v}, e3, o3, "value", "lower"))
    for name, values, errors, order, ylabel, better in plots:
        if any(values.values()):
            files[name] = bar_plot(values, out / name, ylabel, order=order, errors=errors, better=better)
    print(md)
    return files, used


def run(cfg: DictConfig) -> dict[str, Path]:
    from src.utils.instantiators import instantiate_loggers
    from src.utils.logging_utils import log_artifact

    files, used = build_report(cfg)
    tags = {"role": "report", "study": str(cfg.study), "runs": ",".join(r[-1] for r in used)[:5000]}
    loggers = instantiate_loggers(cfg.get("logger"), tags=tags)
    for lg in loggers:
        lg.log_hyperparams({"study": cfg.study, "table_experiments": list(cfg.table_experiments),
                            "ablations": list(cfg.ablations), "filter": cfg.get("filter"), "runs_used": len(used)})
    for path in files.values():
        log_artifact(loggers, path, "report")
    for lg in loggers:
        lg.finalize("success")
    out = Path(cfg.paths.output_dir)
    print(f"report written to {out}: " + ", ".join(sorted(files)))
    return files


@hydra.main(version_base="1.3", config_path="../conf", config_name="report")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
