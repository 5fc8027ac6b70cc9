"""The paper's tables from a study's MLflow runs.

    python -m src.report                                            # the default study (shinyscan)
    python -m src.report study=paper_tables publish=docs/results.md # the paper's study, into the docs
    python -m src.report "filter=tags.budget = 'max_epochs 30'"

Runs are picked by study and tag, never by age (``src.evaluation.study``, ``src.evaluation.study_report``): every FINISHED training
run (tag ``role=train``) of the study whose ``experiment`` tag is listed takes part, and runs of one
experiment with different budgets make separate rows. Each cell is the mean ± std over the runs
(seeds) of its row; the classic baselines come from the study's ``baselines`` run of the same test
set (``src.utils.baselines``), on the twin's test split and on the suite ``suite`` the runs were
also tested on (``evaluate.suites``).

Written into the report's run folder (and, with ``publish``, as that Markdown file with its figures
beside it in ``figures/results/``): the budget and convergence of every row, Table 1 (coverage and
accurate coverage), Table 2 (depth MAE and SSIM), Table 3 (the ablations), the paper's figures in a
column beside ours, the conclusions (each component's effect against its standard error), the AAE
heatmap per test scene (paper fig. 10), bar plots, ``runs_used.csv`` naming every run; all logged
as artifacts of a ``report`` run in the experiment ``<study>-reports``.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import hydra
from omegaconf import DictConfig

import src.utils.resolvers  # noqa: F401
from src.utils.cli import fail, run_hydra_cli
from src.utils.config import ConfigError


def publish_target(cfg: DictConfig) -> Path:
    """``cfg.publish`` as a path (relative ones from the repository root); a ``ConfigError`` unless a ``.md`` file."""
    target = Path(str(cfg.publish))
    if not target.is_absolute():
        target = Path(str(cfg.paths.root_dir)) / target
    if target.suffix != ".md" or target.is_dir():
        raise ConfigError(f"publish={cfg.publish!r}: expected a Markdown file path (e.g. docs/results.md)")
    return target


def publish(cfg: DictConfig, files: Mapping[str, Path], md: str) -> list[Path]:
    """``md`` to ``cfg.publish`` and the figures to ``figures/results/`` beside it, each written atomically."""
    import shutil

    from src.utils.atomic import atomic_write, atomic_write_text

    target = publish_target(cfg)
    # publishing replaces the previous report on purpose (the docs are versioned); the run folder keeps every report
    written = [atomic_write_text(target, md, overwrite=True)]
    for name, path in files.items():
        if path.suffix == ".png":
            written.append(atomic_write(target.parent / "figures" / "results" / name,
                                        lambda tmp, p=path: shutil.copyfile(p, tmp), overwrite=True))
    return written


def run(cfg: DictConfig) -> dict[str, Path]:
    from src.evaluation.study_report import build_report
    from src.utils.instantiators import instantiate_loggers
    from src.utils.logging_utils import log_artifact

    check_options(cfg)
    files, used, md = build_report(cfg)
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
    if cfg.get("publish"):
        written = publish(cfg, files, md)
        print(f"published to {written[0]} (figures in {written[0].parent / 'figures' / 'results'})")
    return files


def check_options(cfg: DictConfig) -> None:
    """The options, before any run is read: ``publish`` names a Markdown file."""
    if cfg.get("publish"):
        publish_target(cfg)


@hydra.main(version_base="1.3", config_path="../conf", config_name="report")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except ConfigError as err:
        fail("report", err)


if __name__ == "__main__":
    run_hydra_cli("report", "report", main, check=check_options)
