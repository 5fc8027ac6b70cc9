"""Lightning callbacks of the training job."""
from __future__ import annotations

import math
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import RichProgressBar
from lightning.pytorch.loggers import MLFlowLogger


def mlflow_logger_of(loggers) -> MLFlowLogger | None:
    """The first MLflow logger of ``loggers``, or None."""
    return next((lg for lg in loggers if isinstance(lg, MLFlowLogger)), None)


def mlflow_logger(trainer: L.Trainer) -> MLFlowLogger | None:
    return mlflow_logger_of(trainer.loggers)


def budget_timer(trainer: L.Trainer):
    """The trainer's ``Timer`` callback (what enforces ``max_time``), or None."""
    from lightning.pytorch.callbacks import Timer

    return next((c for c in trainer.callbacks if isinstance(c, Timer)), None)


class RunIdInCheckpoint(L.Callback):
    """Write the MLflow run id into every checkpoint (``checkpoint["mlflow"]``)
    so that ``ckpt_path=last`` continues logging into the same run."""

    def on_save_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]) -> None:
        logger = mlflow_logger(trainer)
        if logger is not None and logger.run_id is not None:
            checkpoint["mlflow"] = {"run_id": str(logger.run_id), "experiment_id": str(logger.experiment_id)}


class BudgetCosineLR(L.Callback):
    """Cosine learning-rate decay over the run's budget: its ``max_time`` when set, else its steps.

    A time-boxed run (the CPU main job stops on ``trainer.max_time``) has no
    known step count for an epoch-based scheduler, and a constant rate leaves
    the weights at whatever noisy point the clock stops them. This sets every
    parameter group's rate before each step to
    ``base * (floor + (1 - floor) * (1 + cos(pi * progress)) / 2)``, progress
    being the share of the budget spent (training time from Lightning's
    ``Timer``, so a resumed run continues the curve). The base rates are saved
    with the checkpoint. A module that configures its own scheduler keeps it:
    the callback then does nothing.

    Args:
        floor: the final rate as a share of the base rate.
    """

    def __init__(self, floor: float = 0.02) -> None:
        if not 0.0 <= floor <= 1.0:
            raise ValueError(f"BudgetCosineLR: floor must be in [0, 1], got {floor}")
        self.floor = float(floor)
        self.base_lrs: list[list[float]] | None = None
        self.active = True

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.active = not trainer.lr_scheduler_configs
        if self.active and self.base_lrs is None:
            self.base_lrs = [[float(g["lr"]) for g in opt.param_groups] for opt in trainer.optimizers]

    def progress(self, trainer: L.Trainer) -> float:
        timer = budget_timer(trainer)
        if timer is not None and timer._duration:
            return min(1.0, timer.time_elapsed("train") / timer._duration)
        total = trainer.estimated_stepping_batches
        if not total or total == float("inf"):
            return 0.0
        return min(1.0, trainer.global_step / float(total))

    def factor(self, progress: float) -> float:
        return self.floor + (1.0 - self.floor) * 0.5 * (1.0 + math.cos(math.pi * progress))

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any, batch_idx: int) -> None:
        if not self.active or self.base_lrs is None:
            return
        scale = self.factor(self.progress(trainer))
        for opt, bases in zip(trainer.optimizers, self.base_lrs):
            for group, base in zip(opt.param_groups, bases):
                group["lr"] = base * scale

    def state_dict(self) -> dict[str, Any]:
        return {"base_lrs": self.base_lrs, "floor": self.floor}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.base_lrs = state_dict.get("base_lrs")


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def budget_progress(trainer: L.Trainer) -> str | None:
    """``"1:30 of 8:15 budget (18%)"`` for a fit bounded by ``trainer.max_time``, else None."""
    timer = budget_timer(trainer)
    if timer is None or not timer._duration:
        return None
    spent = min(timer.time_elapsed("train"), timer._duration)
    return f"{_clock(spent)} of {_clock(timer._duration)} budget ({100 * spent / timer._duration:.0f}%)"


class BudgetProgressBar(RichProgressBar):
    """Lightning's Rich progress bar, with the training bar's title measuring a time-boxed fit
    against its budget (``Epoch 34 · 3:05 of 8:15 budget (37%)``) rather than against
    ``max_epochs``, which a ``max_time`` fit never reaches. Epoch-bounded fits keep ``Epoch 3/99``."""

    def _get_train_description(self, current_epoch: int) -> str:
        progress = budget_progress(self.trainer)
        if progress is None:
            return super()._get_train_description(current_epoch)
        return f"Epoch {current_epoch} · {progress}"

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)
        if self.progress is not None and self.train_progress_bar_id is not None and budget_timer(trainer) is not None:
            description = self._get_train_description(trainer.current_epoch)
            if self.theme.description:
                description = f"[{self.theme.description}]{description}"
            self.progress.update(self.train_progress_bar_id, description=description)
