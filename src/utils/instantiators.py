"""Lightning callbacks and loggers from their Hydra config groups
(``conf/callbacks/``, ``conf/logger/``), for every entry point that trains,
evaluates or reports."""
from __future__ import annotations

from collections.abc import Mapping

import hydra
from omegaconf import DictConfig, OmegaConf


def instantiate_loggers(logger_cfg: Mapping | None, run_id: str | None = None) -> list:
    """One logger per ``_target_`` node of ``logger_cfg``; the MLflow logger reopens ``run_id`` when given
    (a resumed fit logs into its first run)."""
    loggers = []
    for name, node in (logger_cfg or {}).items():
        if not isinstance(node, DictConfig) or "_target_" not in node:
            continue
        if name == "mlflow" and run_id is not None:
            node = OmegaConf.merge(node, {"run_id": run_id})
        loggers.append(hydra.utils.instantiate(node))
    return loggers


def instantiate_callbacks(callbacks_cfg: Mapping | None, with_logger: bool = True) -> list:
    """One callback per ``_target_`` node of ``callbacks_cfg``; the learning-rate monitor only when
    something logs (Lightning refuses it otherwise)."""
    callbacks = []
    for node in (callbacks_cfg or {}).values():
        if not isinstance(node, DictConfig) or "_target_" not in node:
            continue
        if not with_logger and node._target_.endswith("LearningRateMonitor"):
            continue
        callbacks.append(hydra.utils.instantiate(node))
    return callbacks
