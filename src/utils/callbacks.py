"""Lightning callbacks of the training job."""
from __future__ import annotations

from typing import Any

import lightning as L
from lightning.pytorch.loggers import MLFlowLogger


def mlflow_logger(trainer: L.Trainer) -> MLFlowLogger | None:
    for logger in trainer.loggers:
        if isinstance(logger, MLFlowLogger):
            return logger
    return None


class RunIdInCheckpoint(L.Callback):
    """Write the MLflow run id into every checkpoint (``checkpoint["mlflow"]``)
    so that ``ckpt_path=last`` continues logging into the same run."""

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]) -> None:
        logger = mlflow_logger(trainer)
        if logger is not None and logger.run_id is not None:
            checkpoint["mlflow"] = {"run_id": str(logger.run_id), "experiment_id": str(logger.experiment_id)}
