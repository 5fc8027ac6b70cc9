"""A study's tables from its MLflow runs: which runs make a row, the cells, and what the seeds say.

A *study* is one MLflow experiment (``python -m src.train study=NAME``, e.g. ``sweep=paper_tables``).
Its training runs (tag ``role=train``) are grouped by their ``experiment`` tag and ``budget`` tag
(``RunGroup``): the seeds of one configuration at one budget make one row, so a short trial run
never stands in for the real one. The classic methods come from the study's ``baselines`` run of
the same test set (``src.utils.baselines``).

Cells are the mean ± sample std over a row's runs. Metrics are read from the names the training
runs log: the twin's test split ``test_pipeline/<method>/[<family>/]<metric>`` and a suite's
``test_suite/<suite>/<method>/<metric>`` (``src.evaluation.suites``). ``compare`` says whether two rows
differ by more than the seed noise: Welch's t test of the difference against its standard error.
"""
from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

PREFIX = "test_pipeline"
NETS = ("model", "model_raw", "model_npr")   # evaluation methods that run the network
SUITE_KEYS = {"coverage_raw": "coverage", "coverage_accurate": "accurate", "depth_mae": "depth_mae",
              "depth_ssim": "depth_ssim", "aae": "mae_rad"}   # test-split metric -> its suite metric
CONFIDENCE = 0.95  # a difference counts when Welch's two-sided t test rejects "no difference" at this level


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


@dataclass
class Row:
    """One table row: ``method`` (an evaluation method: ``model``, ``ps3``, ...) of ``group``'s runs."""

    label: str
    method: str
    group: RunGroup

    @property
    def paper_key(self) -> str:
        """Key of the paper's figure for this row: the experiment for a net's default output, the method for a classic one."""
        if self.method == "model":
            return self.group.experiment
        return self.method if self.method not in NETS else ""


def group_runs(runs: Sequence, experiments: Sequence[str]) -> list[RunGroup]:
    """``runs`` grouped by (``experiment`` tag, ``budget`` tag), in the order of ``experiments``."""
    groups: dict[tuple[str, str], RunGroup] = {}
    for name in experiments:
        for run in runs:
            if run.data.tags.get("experiment") == name:
                key = (name, run.data.tags.get("budget", "?"))
                groups.setdefault(key, RunGroup(*key)).runs.append(run)
    return list(groups.values())


def study_groups(groups: Sequence[RunGroup]) -> dict[str, RunGroup]:
    """``{experiment: group}``: an experiment at several budgets is the study's own one, with the most
    runs (seeds; the first such group on a tie)."""
    out: dict[str, RunGroup] = {}
    for group in groups:
        if group.experiment not in out or len(group.runs) > len(out[group.experiment].runs):
            out[group.experiment] = group
    return out


def baseline_groups(groups: Sequence[RunGroup], baselines: Sequence) -> list[RunGroup]:
    """The ``baselines`` runs of the test sets that ``groups``' runs were tested on, one group each."""
    digests = list(dict.fromkeys(r.data.tags.get("test_set") for g in groups for r in g.runs))
    out = []
    for digest in digests:
        found = [b for b in baselines if digest is not None and b.data.tags.get("test_set") == digest]
        if found:
            out.append(RunGroup("baselines", "-", found[:1]))
    return out


def stats(runs: Sequence, key: str | None) -> tuple[float, float, int]:
    """Mean and sample std of metric ``key`` over ``runs`` that logged it (std NaN below two runs)."""
    values = [float(r.data.metrics[key]) for r in runs
              if key is not None and key in r.data.metrics and math.isfinite(r.data.metrics[key])]
    if not values:
        return math.nan, math.nan, 0
    return statistics.fmean(values), sample_std(values), len(values)


def sample_std(values: Sequence[float]) -> float:
    """Sample standard deviation; NaN below two values (one run has no spread)."""
    return statistics.stdev(values) if len(values) > 1 else math.nan


def cell(mean: float, std: float = math.nan, scale: float = 1.0, digits: int = 4) -> str:
    """``mean ± std`` scaled, ``-`` for NaN."""
    if mean is None or math.isnan(mean):
        return "-"
    text = f"{mean * scale:.{digits}f}"
    return text if std is None or math.isnan(std) else f"{text} ± {std * scale:.{digits}f}"


def families_of(runs: Sequence, method: str) -> list[str]:
    """Scene families with per-family test-split metrics of ``method`` in any of ``runs``."""
    names = set()
    for run in runs:
        for key in run.data.metrics:
            parts = key.split("/")
            if len(parts) == 4 and parts[0] == PREFIX and parts[1] == method:
                names.add(parts[2])
    return sorted(names)


def display_name(method: str, experiment: str, names: Mapping[str, str]) -> str:
    """``names[experiment]`` for a net's default output (``names[experiment] [method]`` for its other
    outputs), ``names[method]`` for a classic method; the key itself where ``names`` lacks it."""
    if method in NETS:
        base = names.get(experiment, experiment)
        return base if method == "model" else f"{base} [{method}]"
    return names.get(method, method)


def method_rows(methods: Sequence[str], groups: Sequence[RunGroup], baselines: Sequence[RunGroup],
                names: Mapping[str, str] = {}, key: str = "coverage_raw") -> list[Row]:
    """The rows of ``methods`` in table order: per method, every group whose runs logged its test-split
    metric ``key`` (a classic method: the baselines run, or training groups that logged it themselves)."""
    rows = []
    for method in methods:
        metric = f"{PREFIX}/{method}/{key}"
        found = [RunGroup(g.experiment, g.budget, [r for r in g.runs if metric in r.data.metrics]) for g in groups]
        found = [g for g in found if g.runs]
        if not found and method not in NETS:
            found = [g for g in baselines if any(metric in r.data.metrics for r in g.runs)]
        for g in found:  # an experiment at several budgets: the budget tells its rows (and plot bars) apart
            label = display_name(method, g.experiment, names)
            several = sum(h.experiment == g.experiment for h in found) > 1
            rows.append(Row(f"{label} ({g.budget})" if several else label, method, g))
    return rows


def twin_metric(key: str, family: str | None = None) -> Callable[[Row], str]:
    """The test-split metric ``key`` of a row (of one scene ``family``, or the mean)."""
    return lambda row: f"{PREFIX}/{row.method}/{key}" if family is None else f"{PREFIX}/{row.method}/{family}/{key}"


def suite_metric(suite: str, key: str) -> Callable[[Row], str | None]:
    """The suite metric matching test-split metric ``key`` (``SUITE_KEYS``) of a row; None for the net
    outputs a suite does not measure (``model_raw``, ``model_npr``)."""
    from src.evaluation.suites import suite_metric_key

    name = SUITE_KEYS[key]
    return lambda row: None if row.method in NETS[1:] else suite_metric_key(suite, row.method, name)


@dataclass(frozen=True)
class Column:
    """A table column: its title and a row's metric key (None: no value), shown as ``mean ± std`` x ``scale``."""

    title: str
    metric: Callable[[Row], str | None]
    scale: float = 1.0
    digits: int = 4


def metric_table(rows: Sequence[Row], columns: Sequence[Column], paper: Mapping[str, float] | None = None,
                 paper_title: str = "paper", lead: Sequence[str] = ("method", "runs of", "budget", "epochs", "n"),
                 ) -> tuple[list[str], list[list[str]], dict, dict]:
    """Header, text rows, and the plot data ``{column title: {row label: mean}}`` with its std, of
    ``rows`` x ``columns``; ``lead``: the label columns first (``method`` / ``experiment``: the row's
    label, ``runs of``, ``budget``, ``epochs``, ``n``); ``paper``: ``{Row.paper_key: value}``, a last
    column of the paper's figures."""
    header = list(lead) + [c.title for c in columns] + ([paper_title] if paper is not None else [])
    out, plot, errors = [], {c.title: {} for c in columns}, {c.title: {} for c in columns}
    for row in rows:
        values = {"method": row.label, "experiment": row.label, "runs of": row.group.experiment,
                  "budget": row.group.budget, "epochs": row.group.epochs, "n": str(len(row.group.runs))}
        text = [values[name] for name in lead]
        for column in columns:
            mean, std, _ = stats(row.group.runs, column.metric(row))
            text.append(cell(mean, std, column.scale, column.digits))
            if not math.isnan(mean):
                plot[column.title][row.label], errors[column.title][row.label] = mean * column.scale, std * column.scale
        if paper is not None:
            value = paper.get(row.paper_key)
            text.append("-" if value is None else str(value))
        out.append(text)
    return header, out, plot, errors


def switch(run, tag: str) -> str:
    """An ablation switch tag (``mgaf``, ``dc``, ``rama``) as ✓ / × / n/a."""
    return {"true": "✓", "false": "×", "n/a": "n/a"}.get(run.data.tags.get(tag), "?")


def ablation_rows(groups: Sequence[RunGroup], experiments: Sequence[str]) -> tuple[list[Row], list[str]]:
    """A row per (experiment, budget) of ``experiments``, their ``model`` output; and the experiments with no finished run."""
    rows = [Row(g.experiment if sum(h.experiment == g.experiment for h in groups) == 1 else f"{g.experiment} ({g.budget})",
                "model", g) for g in groups if g.experiment in experiments]
    missing = [e for e in experiments if not any(g.experiment == e for g in groups)]
    return rows, missing


@dataclass(frozen=True)
class Comparison:
    """``b`` against ``a`` on one metric: ``delta`` = mean(b) - mean(a), its standard error, the t
    threshold it was held to (``delta`` counts beyond ``threshold * se``), and what it says."""

    metric: str
    a: float
    b: float
    delta: float
    se: float
    threshold: float
    verdict: str


def welch_threshold(sa: float, na: int, sb: float, nb: int, confidence: float = CONFIDENCE) -> float:
    """The two-sided Student t quantile at Welch-Satterthwaite's degrees of freedom for the difference
    of two means (sample stds ``sa``, ``sb`` over ``na``, ``nb`` runs); about 2.8 for 3 seeds each."""
    from scipy.stats import t

    va, vb = sa * sa / na, sb * sb / nb
    if va + vb == 0:
        return float(t.ppf(0.5 + confidence / 2, na + nb - 2))
    df = (va + vb) ** 2 / (va * va / (na - 1) + vb * vb / (nb - 1))
    return float(t.ppf(0.5 + confidence / 2, df))


def compare(a: RunGroup, b: RunGroup, metric: str, lower_is_better: bool, better: str, worse: str) -> Comparison:
    """Whether ``b`` differs from ``a`` on ``metric`` by more than the seed noise: Welch's t test,
    ``|delta| > t * SE`` with ``SE = sqrt(s_a^2 / n_a + s_b^2 / n_b)`` (``welch_threshold``);
    ``better`` / ``worse`` name what ``b`` is when it does."""
    ma, sa, na = stats(a.runs, metric)
    mb, sb, nb = stats(b.runs, metric)
    delta = mb - ma
    if na < 2 or nb < 2:
        return Comparison(metric, ma, mb, delta, math.nan, math.nan, "no seed noise to compare with (fewer than 2 runs)")
    se = math.sqrt(sa * sa / na + sb * sb / nb)
    threshold = welch_threshold(sa, na, sb, nb)
    if math.isnan(delta):
        return Comparison(metric, ma, mb, delta, se, threshold, "not measured")
    if abs(delta) <= threshold * se:
        return Comparison(metric, ma, mb, delta, se, threshold, f"within seed noise (|Δ| <= {threshold:.1f} SE)")
    improved = (delta < 0) == lower_is_better
    return Comparison(metric, ma, mb, delta, se, threshold, better if improved else worse)


__all__ = ["Column", "Comparison", "RunGroup", "Row", "ablation_rows", "baseline_groups", "cell", "compare",
           "display_name", "families_of", "group_runs", "method_rows", "metric_table", "sample_std", "stats", "study_groups", "suite_metric",
           "switch", "twin_metric", "welch_threshold"]
