"""The classic baselines (3-, 4-, 12-step, multi-exposure: no network) once per
test set: their numbers depend only on the test scenes and the decode
settings, so a study logs them into one ``baselines`` run per test set
(tags ``role=baselines``, ``test_set=<digest>``) instead of into every
training run. A training run carries the same ``test_set`` tag, which is how
``src.report`` pairs a model's numbers with its baselines."""
from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence

from omegaconf import DictConfig, OmegaConf

from src.utils.config import flatten, to_container

# Evaluation settings that change a classic method's numbers on given scenes.
DIGEST_KEYS = ("decode", "validity", "max_scenes")


def test_set_digest(scenes: Sequence[Mapping], evaluate_cfg: Mapping) -> str:
    """16 hex digits over every array of the evaluated scenes (``max_scenes`` of them) and ``DIGEST_KEYS``."""
    limit = evaluate_cfg.get("max_scenes")
    digest = hashlib.blake2b(digest_size=8)
    for scene in list(scenes)[: int(limit)] if limit else scenes:
        for key in sorted(scene):
            value = scene[key]
            digest.update(key.encode())
            if hasattr(value, "detach"):
                value = value.detach().cpu().contiguous().numpy()
            digest.update(value.tobytes() if hasattr(value, "tobytes") else repr(value).encode())
    settings = {k: to_container(evaluate_cfg.get(k)) for k in DIGEST_KEYS}
    digest.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return digest.hexdigest()


def find_baselines_run(logger, digest: str):
    """The FINISHED ``baselines`` run of ``digest`` in ``logger``'s experiment, or None."""
    runs = logger.experiment.search_runs(
        [logger.experiment_id], max_results=1, order_by=["attributes.start_time ASC"],
        filter_string=f"tags.role = 'baselines' and tags.test_set = '{digest}' and attributes.status = 'FINISHED'")
    return runs[0] if runs else None


def open_baselines_run(logger_node: DictConfig, cfg: DictConfig, digest: str):
    """A new MLflow logger, in the study's experiment, for the ``baselines`` run of ``digest``; its params
    are the data and evaluation settings that made the test set."""
    import hydra

    tags = {"role": "baselines", "study": str(cfg.get("study", "")), "experiment": "baselines", "test_set": digest}
    node = OmegaConf.to_container(logger_node, resolve=True)
    node.update(run_name=f"baselines-{digest[:8]}", run_id=None, tags=tags)
    logger = hydra.utils.instantiate(node)
    logger.log_hyperparams(flatten({"data": cfg.data, "evaluate": cfg.evaluate}))
    return logger



class ExistingRunLogger:
    """``log_metrics`` into an existing (e.g. finished) MLflow run by id: a later job adding what a
    study's ``baselines`` run lacks (``src.utils.logging_utils.log_metrics`` takes it like a logger)."""

    def __init__(self, client, run_id: str) -> None:
        self.client, self.run_id = client, run_id

    def log_metrics(self, metrics: dict, step: int | None = None) -> None:
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self.client.log_batch(self.run_id, metrics=[Metric(k, float(v), now, step or 0) for k, v in metrics.items()])


def baselines_means(run, methods: Sequence[str]) -> dict[str, dict[str, float]]:
    """``{method: {metric: mean over the test scenes}}`` of ``methods`` from a ``baselines`` run's
    ``test_pipeline/<method>/<metric>`` values (per-family values left out)."""
    out: dict[str, dict[str, float]] = {}
    for key, value in run.data.metrics.items():
        parts = key.split("/")
        if len(parts) == 3 and parts[0] == "test_pipeline" and parts[1] in methods:
            out.setdefault(parts[1], {})[parts[2]] = float(value)
    return {m: out[m] for m in methods if m in out}
