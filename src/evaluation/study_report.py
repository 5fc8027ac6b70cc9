"""A study's report: its tables, conclusions, curves and heatmaps from the study's MLflow runs
(``python -m src.report``, conf/report.yaml).

``build_report(cfg)`` reads the study's FINISHED training runs and its baselines run, builds every
section (``src.evaluation.study`` for the rows and cells), writes Markdown, CSV and plots into
``cfg.paths.output_dir`` and returns them: the budget and convergence of every row, Table 1
(coverage and accurate coverage), Table 2 (depth MAE and SSIM), Table 3 (the ablations), the
paper's figures beside ours, the conclusions (each component's effect against the seed noise), the
AAE heatmap per test scene (paper fig. 10) and per suite scan, bar plots, ``runs_used.csv``.
"""
from __future__ import annotations

import datetime
import logging
import math
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

from mlflow.exceptions import MlflowException
from omegaconf import DictConfig, OmegaConf

from src.evaluation.study import (NETS, SUITE_KEYS, Column, RunGroup, Row, ablation_rows, baseline_groups, cell, compare,
                                  families_of, group_runs, method_rows, metric_table, sample_std, stats, study_groups,
                                  suite_metric, switch, twin_metric)
from src.evaluation.suites import suite_metric_key
from src.utils.config import ConfigError

log = logging.getLogger(__name__)


MISSING_ARTIFACT = (OSError, MlflowException)  # what MLflow raises for an artifact a run does not have

LOWER, HIGHER = True, False
# (title, test-split metric, scale, digits, lower is better): the conclusions' metrics, suite ones marked
CONCLUSION_METRICS = (("twin AAE (rad)", "aae_ref12", 1.0, 4, LOWER), ("twin depth MAE (mm)", "depth_mae", 1.0, 4, LOWER),
                      ("twin depth SSIM", "depth_ssim", 1.0, 4, HIGHER),
                      ("twin accurate cov. (%)", "coverage_accurate", 100.0, 1, HIGHER))
SUITE_CONCLUSION_METRICS = (("accurate cov. (%)", "coverage_accurate", 100.0, 1, HIGHER), ("AAE vs truth (rad)", "aae", 1.0, 4, LOWER))


def study_runs(client, experiment_id: str, role: str, extra_filter: str | None = None) -> list:
    """Every FINISHED run of ``role`` (``train``, ``baselines``) in the study, oldest first."""
    query = f"tags.role = '{role}' and attributes.status = 'FINISHED'"
    if extra_filter:
        query += f" and {extra_filter}"
    return list(client.search_runs([experiment_id], filter_string=query, order_by=["attributes.start_time ASC"],
                                   max_results=50000))


# ----------------------------------------------------------------------------- sections


def _names(cfg: DictConfig) -> dict[str, str]:
    return {str(k): str(v) for k, v in (cfg.get("names") or {}).items()}


def _paper(cfg: DictConfig, key: str) -> dict[str, float] | None:
    node = OmegaConf.select(cfg, f"paper.{key}", default=None)
    return None if node is None else {str(k): v for k, v in OmegaConf.to_container(node).items()}


def coverage_tables(cfg, rows: Sequence[Row], families: Sequence[str], suite: str | None) -> list[tuple]:
    """Table 1 (coverage, eq. 17) and 1b (accurate coverage) as ``(title, header, rows, plot, errors)``."""
    out = []
    for key, title, paper in (("coverage_raw", "Table 1: coverage (%, eq. 17: object pixels with a point)", "table1_coverage"),
                              ("coverage_accurate", "Table 1b: accurate coverage (%, points within 0.1 rad of the reference)", None)):
        columns = [Column(f"twin {f}", twin_metric(key, f), 100, 1) for f in families]
        columns.append(Column("twin mean", twin_metric(key), 100, 1))
        if suite:
            columns.append(Column(f"{suite}", suite_metric(suite, key), 100, 1))
        header, text, plot, errors = metric_table(rows, columns, _paper(cfg, paper) if paper else None, "paper (mean)")
        out.append((title, header, text, plot, errors))
    return out


def depth_tables(cfg, rows: Sequence[Row], families: Sequence[str], suite: str | None) -> list[tuple]:
    """Table 2a (depth MAE, mm) and 2b (depth SSIM)."""
    out = []
    for key, title, paper in (("depth_mae", "Table 2a: depth MAE (mm, over the points both maps have)", "table2_depth_mae"),
                              ("depth_ssim", "Table 2b: depth SSIM (holes score 0)", "table2_depth_ssim")):
        columns = [Column(f"twin {f}", twin_metric(key, f)) for f in families] + [Column("twin mean", twin_metric(key))]
        if suite:
            columns.append(Column(f"{suite}", suite_metric(suite, key)))
        header, text, plot, errors = metric_table(rows, columns, _paper(cfg, paper), "paper (all scenes)")
        out.append((title, header, text, plot, errors))
    return out


def ablation_table(cfg, groups: Sequence[RunGroup], suite: str | None) -> tuple:
    """Table 3: one row per ablation experiment and budget, its switches, the model's metrics, the paper's."""
    rows, missing = ablation_rows(groups, list(cfg.ablations))
    columns = [Column("twin depth MAE (mm)", twin_metric("depth_mae")), Column("twin depth SSIM", twin_metric("depth_ssim")),
               Column("twin AAE (rad)", twin_metric("aae_ref12")),
               Column("twin accurate cov. (%)", twin_metric("coverage_accurate"), 100, 1)]
    if suite:
        columns += [Column(f"{suite} accurate cov. (%)", suite_metric(suite, "coverage_accurate"), 100, 1),
                    Column(f"{suite} AAE (rad)", suite_metric(suite, "aae"))]
    header, text, plot, errors = metric_table(rows, columns, None, lead=("experiment", "budget", "epochs", "n"))
    paper = _paper(cfg, "table3") or {}
    header = header[:1] + ["MGAF", "DC", "RAMA"] + header[1:] + ["paper MAE", "paper SSIM"]
    for row, line in zip(rows, text):
        first = row.group.runs[0]
        figures = paper.get(row.group.experiment) or [None, None]
        line[1:1] = [switch(first, "mgaf"), switch(first, "dc"), switch(first, "rama")]
        line += ["-" if v is None else str(v) for v in figures]
    text += [[name, "", "", "", "", "", "0", "no finished run"] + [""] * (len(header) - 8) for name in missing]
    return ("Table 3: ablations (the model's default output)", header, text, plot, errors)


def conclusions(cfg, groups: Sequence[RunGroup], suite: str | None) -> tuple[list[str], list[list[str]], list[str]]:
    """Each component (its ablation against ``cfg.reference``) and each baseline net against the
    reference, on ``CONCLUSION_METRICS`` (and the suite's): a table and one sentence per comparison."""
    by_name = study_groups(groups)
    reference = by_name.get(cfg.reference)
    header = ["comparison", "metric", str(cfg.reference), "other", "Δ (other - reference)", "SE of Δ", "t", "verdict"]
    rows, sentences = [], []
    if reference is None:
        return header, rows, [f"No finished run of the reference experiment `{cfg.reference}`: no conclusions."]
    metrics = [(t, f"test_pipeline/model/{k}", s, d, low) for t, k, s, d, low in CONCLUSION_METRICS]
    if suite:
        metrics += [(f"{suite} {t}", suite_metric_key(suite, "model", SUITE_KEYS[k]), s, d, low)
                    for t, k, s, d, low in SUITE_CONCLUSION_METRICS]
    # (title, experiment, what "the other run is better" means, what "worse" means)
    plans = [(f"without {c}", e, "removing it is better: it hurts", "removing it is worse: it helps")
             for c, e in (cfg.components or {}).items()]
    plans += [(f"{_names(cfg).get(e, e)} instead", e, "the baseline is better", "the baseline is worse")
              for e in (cfg.baseline_nets or [])]
    for title, experiment, better, worse in plans:
        other = by_name.get(experiment)
        if other is None:
            sentences.append(f"- **{title}** (`{experiment}`): no finished run.")
            continue
        counts = {better: 0, worse: 0}
        for name, metric, scale, digits, low in metrics:
            result = compare(reference, other, metric, low, better, worse)
            rows.append([title, name, cell(result.a, math.nan, scale, digits), cell(result.b, math.nan, scale, digits),
                         cell(result.delta, math.nan, scale, digits), cell(result.se, math.nan, scale, digits),
                         cell(result.threshold, math.nan, 1, 1), result.verdict])
            counts[result.verdict] = counts.get(result.verdict, 0) + 1
        rest = len(metrics) - counts[better] - counts[worse]
        seeds = f"n = {len(other.runs)} vs {len(reference.runs)}"
        if experiment in (cfg.components or {}).values():
            sentences.append(f"- **{title}** (`{experiment}`, {seeds}): the component helps on {counts[worse]} of "
                             f"{len(metrics)} metrics, hurts on {counts[better]}, and is within seed noise (or unmeasured) on {rest}.")
        else:
            sentences.append(f"- **{title}** (`{experiment}`, {seeds}): `{cfg.reference}` is better on {counts[worse]} "
                             f"of {len(metrics)} metrics, worse on {counts[better]}, and within seed noise (or unmeasured) on {rest}.")
    return header, rows, sentences


# ----------------------------------------------------------------------------- convergence


def _history(client, run, key: str) -> list[tuple[int, float]]:
    return [(m.step, m.value) for m in client.get_metric_history(run.info.run_id, key)]


def convergence(client, groups: Sequence[RunGroup], key: str, names: Mapping[str, str]) -> tuple[list[str], list[list[str]], dict]:
    """The validation curve ``key`` of every training group: a table (value at the first validation, at
    two thirds of the fit, at the end; the change over the last third) and ``{label: [(step, mean, std)]}``."""
    header = ["experiment", "budget", "epochs", "n", "fit s per run", f"{key} first", f"{key} at 2/3", f"{key} last",
              "change over the last third (%)"]
    rows, curves = [], {}
    for group in groups:
        per_step: dict[int, list[float]] = {}
        for run in group.runs:
            for step, value in _history(client, run, key):
                per_step.setdefault(step, []).append(value)
        steps = sorted(s for s, v in per_step.items() if len(v) == len(group.runs))
        fit, fit_std, _ = stats(group.runs, "time_fit_s")
        label = names.get(group.experiment, group.experiment)
        if sum(g.experiment == group.experiment for g in groups) > 1:  # one curve per budget
            label = f"{label} ({group.budget})"
        if not steps:
            rows.append([label, group.budget, group.epochs, str(len(group.runs)), cell(fit, fit_std, 1, 0), "-", "-", "-", "-"])
            continue
        mean = {s: sum(per_step[s]) / len(per_step[s]) for s in steps}
        std = {s: sample_std(per_step[s]) for s in steps}
        curves[label] = [(s, mean[s], std[s]) for s in steps]
        two_thirds = min(steps, key=lambda s: abs(s - steps[-1] * 2 / 3))
        change = 100 * (mean[steps[-1]] - mean[two_thirds]) / abs(mean[two_thirds]) if mean[two_thirds] else math.nan
        rows.append([label, group.budget, group.epochs, str(len(group.runs)), cell(fit, fit_std, 1, 0),
                     cell(mean[steps[0]]), cell(mean[two_thirds]), cell(mean[steps[-1]], std[steps[-1]]), cell(change, math.nan, 1, 1)])
    return header, rows, curves


def budget_sentences(groups: Sequence[RunGroup], suite: str | None, key: str) -> list[str]:
    """For every experiment trained at several budgets: its other budgets against the one with the most
    runs (the study's), on the final ``key``, twin accurate coverage and the suite's."""
    metrics = [(key, key, 1.0, 4), ("twin accurate cov. (%)", "test_pipeline/model/coverage_accurate", 100.0, 1)]
    if suite:
        metrics.append((f"{suite} accurate cov. (%)", suite_metric_key(suite, "model", "accurate"), 100.0, 1))
    out = []
    for name, base in study_groups(groups).items():
        for other in (g for g in groups if g.experiment == name and g is not base):
            parts = []
            for title, metric, scale, digits in metrics:
                a, _, _ = stats(base.runs, metric)
                b, _, _ = stats(other.runs, metric)
                parts.append(f"{title} {cell(b, math.nan, scale, digits)} against {cell(a, math.nan, scale, digits)}")
            out.append(f"- `{name}` at `{other.budget}` ({len(other.runs)} run(s)) against `{base.budget}` "
                       f"({len(base.runs)}): " + "; ".join(parts) + ".")
    return out


# ----------------------------------------------------------------------------- per-scene heatmap


def scene_aae(client, rows: Sequence[Row], metric: str = "aae_ref12") -> dict[str, list[float]]:
    """``{row label: [AAE per test scene, mean over the row's runs]}`` from the runs' ``results/results.csv``."""
    tables: dict[str, dict[tuple[str, str], float]] = {}
    out: dict[str, list[float]] = {}
    scenes: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for row in rows:
            per_scene: dict[str, list[float]] = {}
            for run in row.group.runs:
                if run.info.run_id not in tables:
                    try:
                        path = client.download_artifacts(run.info.run_id, "results/results.csv", tmp)
                    except MISSING_ARTIFACT as err:  # a run without the artifact (e.g. an older run) leaves its cells empty
                        log.warning("run %s: no results/results.csv (%s)", run.info.run_id, err)
                        tables[run.info.run_id] = {}
                        continue
                    tables[run.info.run_id] = _scene_values(Path(path), metric)
                    Path(path).unlink()
                for (method, scene), value in tables[run.info.run_id].items():
                    if method == row.method:
                        per_scene.setdefault(scene, []).append(value)
                        if scene not in scenes:
                            scenes.append(scene)
            out[row.label] = per_scene
    order = sorted(scenes, key=lambda s: (len(s), s))
    return {label: [_mean(values.get(s, [])) for s in order] for label, values in out.items() if values}


def suite_scene_aae(client, rows: Sequence[Row], suite: str, donors: Sequence) -> dict[str, list[float]]:
    """``{row label: [phase MAE vs truth per suite scan, mean over the row's runs]}`` from the training
    runs' ``results/suites.json`` (their model's rows; a classic row from the first of ``donors``, the
    study's training runs, whose files hold every classic method's per-scan values too)."""
    import json

    cache: dict[str, dict] = {}

    def scans(run_id: str) -> dict[str, dict]:
        if run_id not in cache:
            cache[run_id] = {}
            with tempfile.TemporaryDirectory() as tmp:
                try:
                    path = Path(client.download_artifacts(run_id, "results/suites.json", tmp))
                except MISSING_ARTIFACT as err:  # a run tested on no suite
                    log.warning("run %s: no results/suites.json (%s)", run_id, err)
                    return cache[run_id]
                for entry in json.loads(path.read_text()).get("suites", []):
                    if entry.get("name") == suite:
                        cache[run_id] = {Path(r["scan"]).name: r for r in entry.get("rows", [])}
        return cache[run_id]

    out: dict[str, dict[str, list[float]]] = {}
    for row in rows:
        if row.method in NETS[1:]:  # net outputs a suite does not measure
            continue
        runs = row.group.runs if row.method == "model" else list(donors)[:1]
        for run in runs:
            for name, values in scans(run.info.run_id).items():
                value = values.get(f"{row.method}/mae_rad")
                if value is not None:
                    out.setdefault(row.label, {}).setdefault(name, []).append(float(value))
    names = sorted({n for per in out.values() for n in per})
    return {label: [_mean(per.get(n, [])) for n in names] for label, per in out.items()}


def _scene_values(path: Path, metric: str) -> dict[tuple[str, str], float]:
    """``{(method, scene): value of metric}`` of a ``results.csv``. Files whose ``label`` column holds
    unquoted commas (``src.evaluation.scenes.records_csv`` quotes them; older files do not) are read
    by taking the surplus fields as part of the label, the only free-text column."""
    import csv

    with open(path, newline="") as fh:
        lines = list(csv.reader(fh))
    if not lines or metric not in lines[0]:
        return {}
    header = lines[0]
    label = header.index("label") if "label" in header else None
    out = {}
    for fields in lines[1:]:
        extra = len(fields) - len(header)
        if extra > 0 and label is not None:
            fields = fields[:label] + [",".join(fields[label:label + extra + 1])] + fields[label + extra + 1:]
        if len(fields) != len(header):
            continue
        record = dict(zip(header, fields))
        out[(record["method"], record["scene"])] = float(record[metric] or "nan")
    return out


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


# ----------------------------------------------------------------------------- the report


def runs_used(sections: Mapping[str, Sequence[RunGroup]]) -> list[list[str]]:
    """``[table, experiment, budget, seed, run name, run id]`` of every run a table used."""
    return [[table, group.experiment, group.budget, run.data.tags.get("seed", "-"), run.info.run_name or "-", run.info.run_id]
            for table, groups in sections.items() for group in groups for run in group.runs]


def _header(cfg: DictConfig, used: list, groups: Sequence[RunGroup]) -> str:
    from src.utils.machine import describe_machine

    budgets = sorted({g.budget for g in groups})
    commands = list((cfg.get("commands") or {}).get(cfg.study) or [])
    runs = ", ".join(f"`{g.experiment}` at `{g.budget}` (seeds {', '.join(sorted(r.data.tags.get('seed', '?') for r in g.runs))})"
                     for g in groups)
    lines = [f"# Results of study `{cfg.study}`", "",
             "Written by `src.report` from the study's MLflow runs, never by hand; rerun to refresh.", ""]
    lines += [f"- Made by: {'; '.join(f'`{c}`' for c in commands)}."] if commands else []
    lines += [f"- Report: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC on {describe_machine()}, "
              f"from {len({r[-1] for r in used})} runs (`runs_used.csv`); training budget "
              f"{', '.join(f'`{b}`' for b in budgets)}.",
              f"- Training runs: {runs}.",
              "- Each cell: mean ± sample std over the row's runs (n, one per seed). The classic rows come from "
              "the study's one `baselines` run of the same test set, so they carry no std.",
              "- The paper's figures are for its own captures (4 scenes, real blades), beside ours for the "
              "ranking, not the absolute values."]
    return "\n".join(lines) + "\n"


def build_report(cfg: DictConfig) -> tuple[dict[str, Path], list[list[str]], str]:
    """Tables, plots and ``runs_used.csv`` into the run folder; returns the files, the runs used and the Markdown."""
    from mlflow.tracking import MlflowClient

    from src.utils.atomic import atomic_write_text
    from src.utils.figures import aae_heatmap, bar_plot, curve_plot
    from src.utils.tables import csv_text, markdown_table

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
    every_group = group_runs(train_runs, list(dict.fromkeys([*cfg.table_experiments, *cfg.ablations])))
    names, suite = _names(cfg), cfg.get("suite")
    rows = method_rows(list(cfg.methods), main, baselines, names)
    families = sorted({f for m in cfg.methods for f in families_of([r for g in [*main, *baselines] for r in g.runs], m)})
    used = runs_used({"tables 1-2": main, "tables 1-2 baselines": baselines, "table 3": ablations})

    out = Path(cfg.paths.output_dir)
    files: dict[str, Path] = {}
    conv_header, conv_rows, curves = convergence(client, every_group, cfg.convergence_metric, names)
    if curves:
        files["convergence.png"] = curve_plot(curves, out / "convergence.png", "optimizer step",
                                              f"{cfg.convergence_metric} (mean over seeds, log)", better="lower",
                                              log=True)
    sections = [*coverage_tables(cfg, rows, families, suite), *depth_tables(cfg, rows, families, suite),
                ablation_table(cfg, ablations, suite)]
    c_header, c_rows, sentences = conclusions(cfg, every_group, suite)
    heat = scene_aae(client, rows)
    if heat:
        files["aae_per_scene.png"] = aae_heatmap(heat, out / "aae_per_scene.png")
    heat_suite = suite_scene_aae(client, rows, suite, [r for g in main for r in g.runs]) if suite else {}
    if heat_suite:
        files[f"aae_per_scene_{suite}.png"] = aae_heatmap(heat_suite, out / f"aae_per_scene_{suite}.png",
                                                          f"{suite} scan")

    md = _header(cfg, used, every_group)
    md += ("\n## Budget and convergence\n\nEvery net trains under the same budget on the same data. The validation "
           f"curve ({cfg.convergence_metric}, the phase error of the restored fringes on the validation split) says "
           "how far from convergence that budget stops: a last third that still lowers it by several percent "
           "is below convergence.\n\n" + markdown_table(conv_header, conv_rows))
    md += "\n![validation curves](figures/results/convergence.png)\n" if curves else ""
    longer = budget_sentences(every_group, suite, cfg.convergence_metric)
    md += ("\nThe same net at another budget (the last validation, then the test metrics):\n\n" + "\n".join(longer) + "\n"
           if longer else "")
    for title, header, text, _, _ in sections:
        md += f"\n## {title}\n\n" + markdown_table(header, text)
    md += ("\n## Conclusions\n\nEach component is judged by its ablation against the full net, each baseline net "
           f"against the full net, metric by metric: a difference counts when Welch's two-sided t test over the "
           "seeds rejects \"no difference\" at 95 % (|Δ| above t x SE, t about 2.8 for 3 seeds each); otherwise it is "
           "within seed noise at this scale.\n\n" + "\n".join(sentences) + "\n\n"
           + markdown_table(c_header, c_rows))
    if heat:
        md += ("\n## AAE per test scene (paper fig. 10)\n\nMean over seeds; darker is a larger phase error (eq. 16, "
               "against the 12-step reference).\n\n![AAE per test scene](figures/results/aae_per_scene.png)\n")
    if heat_suite:
        md += (f"\nThe same on the suite `{suite}`: phase MAE against the truth over each method's own points, "
               f"per scan.\n\n![AAE per {suite} scan](figures/results/aae_per_scene_{suite}.png)\n")
    md += "\n## Plots\n\n" + "".join(f"![{n}](figures/results/{n})\n" for n in
                                       ("coverage.png", "accurate_coverage.png", "depth_mae.png", "ablations.png"))
    plots = (("coverage.png", sections[0], "coverage (%)", "higher"), ("accurate_coverage.png", sections[1], "accurate coverage (%)", "higher"),
             ("depth_mae.png", sections[2], "depth MAE (mm)", "lower"), ("ablations.png", sections[4], "AAE (rad)", "lower"))
    for name, (_, _, _, plot, errors), ylabel, better in plots:
        values = {k: v for k, v in plot.items() if v and (name != "ablations.png" or "AAE" in k)}
        if values:
            order = list(dict.fromkeys(label for column in values.values() for label in column))
            files[name] = bar_plot(values, out / name, ylabel, order=order, errors=errors, better=better)
    md = md.replace("figures/results/", "") if not cfg.get("publish") else md
    files["report.md"] = atomic_write_text(out / "report.md", md)
    tables = {"convergence": (conv_header, conv_rows), "conclusions": (c_header, c_rows),
              "runs_used": (["table", "experiment", "budget", "seed", "run name", "run id"], used)}
    for k, (title, header, text, _, _) in enumerate(sections):
        tables[f"table{['1', '1b', '2a', '2b', '3'][k]}"] = (header, text)
    for name, (h, r) in tables.items():
        files[f"{name}.csv"] = atomic_write_text(out / f"{name}.csv", csv_text(h, r))
    print(md)
    return files, used, md
