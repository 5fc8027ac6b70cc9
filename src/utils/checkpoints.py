"""Checkpoint paths: resolve ``ckpt_path`` (a file, a run folder, or
``last``) before anything expensive starts, and read the MLflow run a
checkpoint belongs to."""
from __future__ import annotations

from pathlib import Path

from src.utils.config import ConfigError


def find_last_checkpoint(log_dir: str | Path, task_name: str = "train") -> Path | None:
    """The newest ``checkpoints/last.ckpt`` under ``<log_dir>/<task_name>/`` (runs and multiruns)."""
    root = Path(log_dir) / task_name
    candidates = list(root.glob("runs/*/checkpoints/last.ckpt")) + list(root.glob("multiruns/*/*/checkpoints/last.ckpt"))
    return max(candidates, key=lambda p: p.stat().st_mtime) if candidates else None


def resolve_checkpoint(ckpt_path: str | None, log_dir: str | Path, task_name: str = "train") -> Path | None:
    """``None`` -> None; ``last`` -> newest last.ckpt of this task; a folder ->
    its ``checkpoints/last.ckpt``; a file -> itself. Anything else is a
    ``ConfigError`` that says what to pass instead."""
    if ckpt_path in (None, "", "null"):
        return None
    if str(ckpt_path) == "last":
        found = find_last_checkpoint(log_dir, task_name)
        if found is None:
            raise ConfigError(f"ckpt_path=last: no checkpoints/last.ckpt under {Path(log_dir) / task_name}; "
                              "train first, or pass ckpt_path=<file.ckpt | run folder>")
        return found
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
