"""What a run tells MLflow and the console, without training: tags, params,
one console handler, the budget line (the whole sweep: test_train_runs)."""
import logging
from types import SimpleNamespace

from tests._train_helpers import TINY, compose_train


def test_tags_name_switches_model_and_budget_and_params_leave_out_file_groups(tmp_path):
    from src.utils.logging_utils import run_params, run_tags

    cfg = compose_train(["+experiment=ablation_noDC", *TINY, "study=s", "trainer.max_time=00:00:02:00"], tmp_path)
    tags = run_tags(cfg)
    assert {k: tags[k] for k in ("role", "study", "experiment", "model", "module", "mgaf", "dc", "rama", "budget")} == {
        "role": "train", "study": "s", "experiment": "ablation_noDC", "model": "MAFusionNet",
        "module": "RestorationModule", "mgaf": "true", "dc": "false", "rama": "true",
        "budget": "max_time 00:00:02:00, max_epochs 300"}
    assert run_tags(compose_train(["+experiment=baseline_unet", *TINY], tmp_path))["dc"] == "n/a"
    assert run_tags(compose_train(["optimized_metric=val/loss", *TINY], tmp_path))["role"] == "search"  # a trial
    params = run_params(cfg)
    assert params["model.net.use_dc"] == "False" and "seed" in params
    assert not [k for k in params if k.split(".")[0] in ("hydra", "paths", "logger", "callbacks")]
    assert cfg.logger.mlflow.experiment_name == "s" and cfg.logger.mlflow.run_name.startswith("ablation_noDC-s42-")


def test_lightning_lines_reach_the_console_once(monkeypatch):
    import lightning  # noqa: F401  (adds its own console handler)

    from src.utils.logging_utils import single_console

    root, records = logging.getLogger(), []
    handler = logging.Handler()
    handler.emit = records.append
    monkeypatch.setattr(root, "handlers", [handler])
    own = logging.getLogger("lightning")
    monkeypatch.setattr(own, "handlers", list(own.handlers) or [logging.StreamHandler()])
    single_console()
    assert not [h for h in own.handlers if type(h) is logging.StreamHandler]
    logging.getLogger("lightning.pytorch.utilities.rank_zero").info("GPU available: False")
    assert [r.getMessage() for r in records] == ["GPU available: False"]


def test_budget_line_of_a_time_boxed_fit():
    from lightning.pytorch.callbacks import Timer

    from src.utils.callbacks import budget_progress

    timer = Timer(duration="00:00:08:15")
    timer.time_elapsed = lambda stage="train": 185.0
    assert budget_progress(SimpleNamespace(callbacks=[timer])) == "3:05 of 8:15 budget (37%)"
    assert budget_progress(SimpleNamespace(callbacks=[])) is None


def test_system_metrics_reach_the_training_run(tmp_path, monkeypatch):
    """psutil is a dependency, so every training run carries MLflow's system metrics (CPU, memory)."""
    import time

    from lightning.pytorch.loggers import MLFlowLogger
    from mlflow.tracking import MlflowClient

    from src.train import start_system_metrics

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)  # Lightning's logger exports it: undone after the test
    logger = MLFlowLogger(experiment_name="sys", tracking_uri=uri, artifact_location=str(tmp_path / "art"))
    monitor = start_system_metrics([logger], sampling_interval=0.2)
    assert monitor is not None, "psutil missing: MLflow cannot sample system metrics"
    time.sleep(1.0)
    monitor.finish()
    names = set(MlflowClient(uri).get_run(logger.run_id).data.metrics)
    assert {"system/cpu_utilization_percentage", "system/system_memory_usage_megabytes"} <= names, names
    assert start_system_metrics([]) is None  # no MLflow logger: nothing to sample into


def test_a_later_job_adds_metrics_to_a_finished_baselines_run(tmp_path):
    from mlflow.tracking import MlflowClient

    from src.utils.baselines import ExistingRunLogger
    from src.utils.logging_utils import log_metrics

    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    run = client.create_run(client.create_experiment("s", artifact_location=f"file://{tmp_path / 'art'}"))
    client.set_terminated(run.info.run_id)
    log_metrics([ExistingRunLogger(client, run.info.run_id)], {"test_suite/pt/ps3/accurate": 0.7, "test_suite/pt/ps3/wrong": float("nan")})
    done = client.get_run(run.info.run_id)
    assert done.info.status == "FINISHED" and done.data.metrics == {"test_suite/pt/ps3/accurate": 0.7}  # NaN left out
