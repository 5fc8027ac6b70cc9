"""Whole processes: a two-job multirun into one SQLite store, eval and
report on it; a run killed with SIGKILL and resumed into the same MLflow run."""
from pathlib import Path

import pytest

from tests._train_helpers import TINY, run_module

SHORT = [*TINY, "trainer.max_epochs=2", "trainer.log_every_n_steps=1"]


def _runs(log_dir: Path):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{log_dir}/mlflow.db")
    experiment = client.get_experiment_by_name("shinyscan")
    return client, (client.search_runs([experiment.experiment_id]) if experiment else [])


@pytest.fixture(scope="module")
def multirun_store(tmp_path_factory):
    """``-m seed=1,2``: two training jobs started back to back into one store."""
    log_dir = tmp_path_factory.mktemp("multirun")
    done = run_module("src.train", ["-m", *SHORT, "seed=1,2", f"paths.log_dir={log_dir}"], timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return log_dir, done


def test_multirun_jobs_share_one_store_and_get_their_own_folders(multirun_store):
    log_dir, done = multirun_store
    client, runs = _runs(log_dir)
    assert len(runs) == 2 and {r.info.status for r in runs} == {"FINISHED"}
    assert {r.data.params["seed"] for r in runs} == {"1", "2"}
    folders = {r.data.tags["output_dir"] for r in runs}
    assert len(folders) == 2 and all(Path(f).is_dir() for f in folders)
    for run in runs:
        assert "test_pipeline/model/aae_ref12" in run.data.metrics and "test_pipeline/ps3/coverage_raw" in run.data.metrics
        history = client.get_metric_history(run.info.run_id, "val/loss")
        assert len(history) == 2  # one value per epoch
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"checkpoints", "figures", "results", "config_resolved.yaml"} <= artifacts
        figures = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "figures")}
        assert {"mgaf_samples.png", "aae_per_scene.png", "restored_fringes.png"} <= figures
    assert "MA-FusionNet" in done.stdout and "3-step" in done.stdout  # the results table


def test_eval_and_report_read_the_store(multirun_store, tmp_path):
    log_dir, _ = multirun_store
    ckpt = next(Path(log_dir).glob("train/multiruns/*/0/checkpoints/last.ckpt"))
    overrides = [o for o in TINY if not o.startswith(("callbacks.", "augment.", "threads", "trainer."))]
    done = run_module("src.eval", [*overrides, f"ckpt_path={ckpt}", f"paths.log_dir={log_dir}"])
    assert done.returncode == 0, done.stderr[-3000:]
    assert "MA-FusionNet" in done.stdout and "12-step" in done.stdout
    report = run_module("src.report", [f"paths.log_dir={log_dir}", "table_experiments=[main]", "ablations=[main,full]"])
    assert report.returncode == 0, report.stderr[-3000:]
    assert "Table 1" in report.stdout and "Table 3" in report.stdout and "ps3" in report.stdout
    out = next(Path(log_dir).glob("report/runs/*"))
    assert {"report.md", "table1_coverage.csv", "table2_depth.csv", "table3_ablations.csv", "coverage.png"} <= {p.name for p in out.iterdir()}
    missing = run_module("src.eval", [*overrides, f"ckpt_path={tmp_path}/none.ckpt", f"paths.log_dir={log_dir}"])
    assert missing.returncode != 0 and "no such checkpoint file" in missing.stderr


def test_killed_run_resumes_into_the_same_mlflow_run(tmp_path):
    import torch

    args = [*TINY, "trainer.max_epochs=4", "evaluate.enabled=false", "test=false", f"paths.log_dir={tmp_path}",
            "+callbacks.killer._target_=tests._train_helpers.KillAtEpoch", "+callbacks.killer.epoch=2"]
    killed = run_module("src.train", args)
    assert killed.returncode == -9, killed.stderr[-2000:]
    _, runs = _runs(tmp_path)
    assert len(runs) == 1 and runs[0].info.status == "RUNNING"  # a real crash: nobody closed the run
    last = next(tmp_path.glob("train/runs/*/checkpoints/last.ckpt"))
    assert torch.load(last, weights_only=True)["epoch"] == 1

    resumed = run_module("src.train", [a for a in args if "killer" not in a] + ["ckpt_path=last"])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    client, runs = _runs(tmp_path)
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    epochs = sorted({int(m.value) for m in client.get_metric_history(runs[0].info.run_id, "epoch")})
    assert epochs == [0, 1, 2, 3]
    folders = sorted(tmp_path.glob("train/runs/*"))
    assert len(folders) == 2 and last.is_file()  # the killed run's folder is kept as it was
    assert torch.load(next(folders[1].glob("checkpoints/last.ckpt")), weights_only=True)["epoch"] == 3


def test_optuna_search_optimises_the_validation_phase_error(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    args = ["hparams_search=optuna", "hydra.sweeper.n_trials=2", "hydra.sweeper.sampler.n_startup_trials=2",
            *TINY, "trainer.max_epochs=1", "logger=none", f"paths.log_dir={tmp_path}"]
    done = run_module("src.train", args)
    assert done.returncode == 0, done.stderr[-3000:]
    import yaml

    results = yaml.safe_load(next(tmp_path.glob("train/multiruns/*/optimization_results.yaml")).read_text())
    assert set(results["best_params"]) == {"model.optimizer.lr", "model.loss.mse", "model.loss.ssim",
                                           "model.loss.grad", "model.loss.npr_weight"}
    assert results["best_value"] > 0  # val/aae_ref12 of the best trial


def test_ddp_two_cpu_ranks_share_one_run_folder(tmp_path):
    # trainer=ddp on the CPU (gloo): Lightning launches rank 1 itself and hands it the run folder.
    args = [*TINY, "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.sync_batchnorm=false",
            "trainer.max_epochs=1", "logger=csv", "evaluate.methods=[model,ps3]", f"paths.log_dir={tmp_path}"]
    done = run_module("src.train", args)
    assert done.returncode == 0, done.stderr[-3000:]
    folders = list(tmp_path.glob("train/runs/*"))
    assert len(folders) == 1 and (folders[0] / "checkpoints" / "last.ckpt").is_file()
    assert "MA-FusionNet" in done.stdout  # rank 0 ran the pipeline test alone
