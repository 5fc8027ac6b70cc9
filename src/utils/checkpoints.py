"""Checkpoint paths: resolve ``ckpt_path`` (a file, a run folder, or
``last``: the newest run's own last.ckpt) before anything expensive starts,
and read the MLflow run a checkpoint belongs to."""
from __future__ import annotations

from pathlib import Path

from src.utils.config import ConfigError


def run_folders(log_dir: str | Path, task_name: str = "train") -> list[Path]:
    """Every run folder of ``task_name`` under ``log_dir`` (runs and multirun jobs), oldest first by start time.

    A run's start is the time of its ``.hydra/`` record (written when the run starts), else the folder's own.
    """
    root = Path(log_dir) / task_name
    folders = [p for p in root.glob("runs/*") if p.is_dir()]
    folders += [p for p in root.glob("multiruns/*/*") if p.is_dir() and p.name != ".hydra"]

    def started(folder: Path) -> float:
        record = folder / ".hydra"
        return (record if record.exists() else folder).stat().st_mtime

    return sorted(folders, key=started)


def find_last_checkpoint(log_dir: str | Path, task_name: str = "train", exclude: str | Path | None = None) -> Path:
    """``checkpoints/last.ckpt`` of the newest run of ``task_name`` other than ``exclude`` (the current run).

    Never another run's checkpoint: when the newest run has none (it ended before its first
    epoch did), ``ConfigError`` names that run and what to pass instead.
    """
    skip = Path(exclude).resolve() if exclude else None
    runs = [p for p in run_folders(log_dir, task_name) if skip is None or p.resolve() != skip]
    if not runs:
        raise ConfigError(f"ckpt_path=last: no checkpoints/last.ckpt under {Path(log_dir) / task_name} (no earlier "
                          "run of this task); train first, or pass ckpt_path=<file.ckpt | run folder>")
    newest = runs[-1]
    last = newest / "checkpoints" / "last.ckpt"
    if not last.is_file():
        raise ConfigError(f"ckpt_path=last: the newest run {newest} has no checkpoints/last.ckpt (it stopped "
                          "before its first epoch ended); resuming never takes another run's checkpoint: pass "
                          "ckpt_path=<run folder> to resume a particular run")
    return last


def resolve_checkpoint(ckpt_path: str | None, log_dir: str | Path, task_name: str = "train",
                       exclude: str | Path | None = None) -> Path | None:
    """``None`` -> None; ``last`` -> ``last.ckpt`` of the newest run of this task other than ``exclude``
    (``find_last_checkpoint``); a folder -> its ``checkpoints/last.ckpt``; a file -> itself. Anything
    else is a ``ConfigError`` that says what to pass instead."""
    if ckpt_path in (None, "", "null"):
        return None
    if str(ckpt_path) == "last":
        return find_last_checkpoint(log_dir, task_name, exclude)
    path = Path(ckpt_path)
    if path.is_dir():
        path = path / "checkpoints" / "last.ckpt" if (path / "checkpoints").is_dir() else path / "last.ckpt"
    if not path.is_file():
        raise ConfigError(f"ckpt_path={ckpt_path}: no such checkpoint file ({path}); pass an existing .ckpt, "
                          "a run folder with checkpoints/last.ckpt, 'last' for the newest run, or null")
    return path


def checkpoint_mlflow_run(path: Path) -> str | None:
    """The MLflow run id stored by ``RunIdInCheckpoint``, if any."""
    import torch

    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    info = ckpt.get("mlflow") if isinstance(ckpt, dict) else None
    return str(info["run_id"]) if isinstance(info, dict) and info.get("run_id") else None
