"""What the entry points send to their loggers: the resolved config as
hyperparameters, finite metrics, and files as MLflow artifacts."""
from __future__ import annotations

import math
from pathlib import Path

from omegaconf import DictConfig

from src.utils.config import flatten


def log_hyperparameters(loggers: list, cfg: DictConfig) -> None:
    """The whole config, flattened to dotted keys, once per logger."""
    for lg in loggers:
        lg.log_hyperparams(flatten(cfg))


def log_metrics(loggers: list, metrics: dict[str, float], step: int | None = None) -> None:
    """The finite values of ``metrics`` (None and NaN are left out) to every logger."""
    finite = {k: float(v) for k, v in metrics.items() if v is not None and math.isfinite(float(v))}
    for lg in loggers:
        lg.log_metrics(finite, step=step)


def log_artifact(loggers: list, path: Path, artifact_path: str | None = None) -> None:
    """``path`` into the run of every MLflow logger that has one (other loggers store no files)."""
    from lightning.pytorch.loggers import MLFlowLogger

    for lg in loggers:
        if isinstance(lg, MLFlowLogger) and lg.run_id is not None:
            lg.experiment.log_artifact(lg.run_id, str(path), artifact_path)
