"""MLflow tracking store set-up and run look-up.

MLflow 3 refuses plain file stores; the default is a local SQLite file. A
fresh SQLite store must be created (schema migrated) once *before* parallel
jobs open it, or they race in alembic; ``ensure_store`` does that under a
file lock, and the Hydra callback ``PrepareMLflowStore`` calls it when a run
or multirun starts, before any job is launched.
"""
from __future__ import annotations

import fcntl
import logging
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

# The experiment tag MLflow 3's UI reads to open an experiment on the model-training view
# (runs table, metric charts) instead of the GenAI traces view.
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}


def sqlite_path(tracking_uri: str) -> Path | None:
    """Database file of a ``sqlite:///`` URI (None for servers and others)."""
    prefix = "sqlite:///"
    return Path(tracking_uri[len(prefix):]) if tracking_uri.startswith(prefix) else None


@contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def ensure_store(tracking_uri: str, experiment_name: str | None = None,
                 artifact_location: str | None = None) -> str | None:
    """Create/migrate the store and the experiment once; return the experiment id.

    Safe to call from many processes at once on one machine (file lock on
    the SQLite file). For a server URI only the experiment is ensured.
    """
    from mlflow.tracking import MlflowClient

    db = sqlite_path(tracking_uri)

    def work() -> str | None:
        client = MlflowClient(tracking_uri=tracking_uri)
        if experiment_name is None:
            client.search_experiments(max_results=1)
            return None
        _hide_empty_default(client, experiment_name)
        found = client.get_experiment_by_name(experiment_name)
        if found is not None:
            for key, value in EXPERIMENT_KIND.items():
                if found.tags.get(key) != value:
                    client.set_experiment_tag(found.experiment_id, key, value)
            return found.experiment_id
        location = None
        if artifact_location:
            location = Path(artifact_location).resolve().as_uri() if "://" not in artifact_location else artifact_location
        return client.create_experiment(experiment_name, artifact_location=location, tags=EXPERIMENT_KIND)

    if db is None:
        return work()
    with _locked(db):
        return work()


def _hide_empty_default(client, experiment_name: str) -> None:
    """Delete (soft: ``mlflow gc`` purges it) the ``Default`` experiment every new store creates,
    while it holds no run, so the UI lists the studies alone."""
    if experiment_name == "Default":
        return
    default = client.get_experiment_by_name("Default")
    if default is not None and default.lifecycle_stage == "active" and \
            not client.search_runs([default.experiment_id], max_results=1):
        client.delete_experiment(default.experiment_id)


def mlflow_settings(cfg: DictConfig) -> dict[str, Any] | None:
    """``tracking_uri``, ``experiment_name``, ``artifact_location`` of ``logger.mlflow``,
    or None when MLflow is not the logger. Only these keys are resolved: the
    others may point at Hydra's runtime, which callbacks run before."""
    if OmegaConf.select(cfg, "logger.mlflow", default=None) is None:
        return None
    return {key: OmegaConf.select(cfg, f"logger.mlflow.{key}", default=None)
            for key in ("tracking_uri", "experiment_name", "artifact_location")}


class PrepareMLflowStore(Callback):
    """Hydra callback: ensure the MLflow store before the job(s) start."""

    def _prepare(self, config: DictConfig) -> None:
        settings = mlflow_settings(config)
        if not settings:
            return
        ensure_store(settings["tracking_uri"], settings.get("experiment_name"), settings.get("artifact_location"))

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        self._prepare(config)

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        self._prepare(config)
