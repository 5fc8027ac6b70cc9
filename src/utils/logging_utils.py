"""What the entry points send to their loggers and the console: the resolved
config as flat hyperparameters, the run's tags, finite metrics, files as
MLflow artifacts, and one console handler for Lightning's messages."""
from __future__ import annotations

import logging
import math
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from src.utils.config import flatten

# Config groups kept out of the params: they say where files go, not what was trained
# (the whole config is the run's config_resolved.yaml artifact).
UNLOGGED_GROUPS = ("hydra", "paths", "logger", "callbacks")


def run_params(cfg: DictConfig) -> dict[str, str]:
    """The config flattened to dotted keys, without ``UNLOGGED_GROUPS``."""
    return {k: v for k, v in flatten(cfg).items() if k.split(".", 1)[0] not in UNLOGGED_GROUPS}


def log_hyperparameters(loggers: list, cfg: DictConfig) -> None:
    """``run_params(cfg)``, once per logger."""
    params = run_params(cfg)
    for lg in loggers:
        lg.log_hyperparams(params)


def budget_of(cfg: DictConfig) -> str:
    """The training budget as one string: ``max_time`` (``DD:HH:MM:SS``, when set) and ``max_epochs``,
    whichever stops the fit first (``max_time 00:00:08:15, max_epochs 300``)."""
    max_time = OmegaConf.select(cfg, "trainer.max_time", default=None)
    if isinstance(max_time, DictConfig):
        max_time = OmegaConf.to_container(max_time)
    parts = [f"max_time {max_time}"] if max_time else []
    max_epochs = OmegaConf.select(cfg, "trainer.max_epochs", default=None)
    if max_epochs is not None and max_epochs != -1:
        parts.append(f"max_epochs {max_epochs}")
    return ", ".join(parts) or "unbounded"


def run_tags(cfg: DictConfig, role: str | None = None) -> dict[str, str]:
    """What tells runs of a study apart in the MLflow runs table: role (default ``train``, or ``search``
    for a hyperparameter-search trial, which ``src.report`` leaves out), study, experiment, seed, the
    net's and the Lightning module's classes, the ablation switches (MGAF, DC, RAMA; ``n/a`` where the
    net has none) and budget."""
    role = role or ("search" if cfg.get("optimized_metric") else "train")
    net = OmegaConf.select(cfg, "model.net._target_", default=None) or OmegaConf.select(cfg, "model._target_", default="")

    def switch(key: str) -> str:
        value = OmegaConf.select(cfg, key, default=None)
        return "n/a" if value is None else str(bool(value)).lower()

    module = OmegaConf.select(cfg, "model._target_", default="")
    augment = OmegaConf.select(cfg, "augment.name", default=None)
    return {"role": role, "study": str(cfg.get("study", "")), "experiment": str(cfg.get("experiment_name", "")),
            "seed": str(cfg.get("seed", "")), "model": str(net).rsplit(".", 1)[-1],
            "module": str(module).rsplit(".", 1)[-1],
            "mgaf": "n/a" if augment is None else str(augment == "mgaf").lower(),
            "dc": switch("model.net.use_dc"), "rama": switch("model.net.use_rama"),
            "budget": budget_of(cfg), "frames": str(OmegaConf.select(cfg, "model.frames", default=""))}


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


def single_console() -> None:
    """Lightning adds its own console handler to the ``lightning`` logger and also lets its records
    reach the root logger, so under Hydra (which configures the root) every Lightning message prints
    twice. When the root has handlers, drop Lightning's and let its records go to the root alone."""
    if not logging.getLogger().hasHandlers():
        return
    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        logger = logging.getLogger(name)
        for handler in list(logger.handlers):
            if type(handler) is logging.StreamHandler:
                logger.removeHandler(handler)
        logger.propagate = True
