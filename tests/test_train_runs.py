"""Whole processes: a two-job multirun into one SQLite store (what a study
looks like in MLflow, and on the console), eval and report on it; a run
killed with SIGKILL and resumed into the same MLflow run."""
import re
from pathlib import Path

import pytest

from tests._train_helpers import TINY, run_module

SHORT = [*TINY, "trainer.max_epochs=2", "trainer.log_every_n_steps=1"]
# The sweep keeps the progress bar (TINY drops it) to show the budget on the console.
SWEEP = [*(o for o in SHORT if not o.startswith("callbacks.rich_progress_bar")), "trainer.max_time=00:00:05:00",
         "study=tiny"]
MODEL_METRICS = ("train/", "val/", "time_", "test_pipeline/model/", "test_pipeline/model_npr/")


def ui_chart_sections(keys) -> list[str]:
    """The chart sections of a run as the MLflow 3.18 UI orders them (``extractChartSectionName`` and
    ``getBaseChartAndSectionConfigs`` in its bundle): the key's prefix before the last ``/``, named
    sections in JavaScript's default sort (code units: Python's for ASCII), then the unprefixed keys
    ("Model metrics"), then ``system/*``."""
    names = {k.rsplit("/", 1)[0] if "/" in k else "" for k in keys}
    named = sorted(n for n in names if n not in ("", "system"))
    return named + [label for n, label in (("", "Model metrics"), ("system", "System metrics")) if n in names]


def _runs(log_dir: Path, study: str = "shinyscan", role: str | None = None):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{log_dir}/mlflow.db")
    experiment = client.get_experiment_by_name(study)
    query = f"tags.role = '{role}'" if role else ""
    return client, (client.search_runs([experiment.experiment_id], query) if experiment else [])


@pytest.fixture(scope="module")
def multirun_store(tmp_path_factory):
    """``-m seed=1,2``: two training jobs of study ``tiny`` started back to back into one store."""
    log_dir = tmp_path_factory.mktemp("multirun")
    done = run_module("src.train", ["-m", *SWEEP, "seed=1,2", f"paths.log_dir={log_dir}"], timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return log_dir, done


def test_multirun_jobs_share_one_store_and_get_their_own_folders(multirun_store):
    log_dir, done = multirun_store
    client, runs = _runs(log_dir, "tiny", "train")
    assert len(runs) == 2 and {r.info.status for r in runs} == {"FINISHED"}
    assert {r.data.params["seed"] for r in runs} == {"1", "2"}
    folders = {r.data.tags["output_dir"] for r in runs}
    assert len(folders) == 2 and all(Path(f).is_dir() for f in folders)
    for run in runs:
        assert "test_pipeline/model/aae_ref12" in run.data.metrics
        history = client.get_metric_history(run.info.run_id, "val/loss")
        assert len(history) == 2  # one value per epoch
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"checkpoints", "figures", "results", "config_resolved.yaml", "overrides.yaml", "train.log"} <= artifacts
        figures = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "figures")}
        assert {"mgaf_samples.png", "aae_per_scene.png", "restored_fringes.png"} <= figures
    assert "MA-FusionNet" in done.stdout and "3-step" in done.stdout  # the results table
    # the second job prints the classic rows of the first's baselines run
    assert done.stdout.count("4-step") == 2 and "not evaluated again" in done.stdout


def test_a_study_reads_at_a_glance_in_mlflow(multirun_store):
    """One experiment per study, of the model-training kind, no empty Default; runs named by experiment,
    seed and time, tagged with switches, model and budget; flat params once; the classic baselines in one
    run of their own, not in the training runs."""
    log_dir, _ = multirun_store
    client, runs = _runs(log_dir, "tiny", "train")
    experiment = client.get_experiment_by_name("tiny")
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    default = client.get_experiment_by_name("Default")
    assert default is None or default.lifecycle_stage == "deleted"
    _, baselines = _runs(log_dir, "tiny", "baselines")
    assert len(baselines) == 1 and baselines[0].info.run_name.startswith("baselines-")
    baseline = baselines[0]
    for run in runs:
        tags = run.data.tags
        assert re.fullmatch(rf"main-s{tags['seed']}-\d{{4}}-\d{{6}}", run.info.run_name), run.info.run_name
        assert {k: tags[k] for k in ("study", "experiment", "model", "mgaf", "dc", "rama", "budget")} == {
            "study": "tiny", "experiment": "main", "model": "MAFusionNet", "mgaf": "true", "dc": "true", "rama": "true",
            "budget": "max_time 00:00:05:00, max_epochs 2"}
        assert tags["test_set"] == baseline.data.tags["test_set"] and tags["baselines_run"] == baseline.info.run_id
        extra = [k for k in run.data.metrics if not k.startswith(MODEL_METRICS) and k not in ("epoch", "lr-Adam")]
        assert not extra, extra  # no classic baseline (ps3, ps12, ...) in a training run
        sections = ui_chart_sections(run.data.metrics)  # the run opens on the model's test metrics and curves
        assert sections[0] == "test_pipeline/model" and "train" in sections and "val" in sections, sections
        unprefixed = sections.index("Model metrics")
        assert all(s.startswith(("test_pipeline/model", "test_suite/", "train", "val")) for s in sections[:unprefixed])
        assert all(k in ("epoch", "lr-Adam") or k.startswith("time_") for k in run.data.metrics if "/" not in k)
        params = run.data.params
        assert not [k for k in params if "/" in k or k.split(".")[0] in ("hydra", "paths", "logger", "callbacks")]
    methods = {k.split("/")[1] for k in baseline.data.metrics}
    assert methods == {"ps3", "ps4", "ps12"} and "data.scenes.n" in baseline.data.params


def test_console_prints_each_line_once_and_the_time_budget(multirun_store):
    _, done = multirun_store
    console = done.stdout + done.stderr
    assert console.count("GPU available") == 2, console[-3000:]  # one line per job, not two
    assert re.search(r"Epoch \d+ · \d+:\d\d of 5:00 budget \(\d+%\)", console), console[-3000:]
    assert not re.search(r"Epoch \d+/\d+", console)


def test_eval_and_report_read_the_store(multirun_store, tmp_path):
    log_dir, _ = multirun_store
    ckpt = next(Path(log_dir).glob("train/multiruns/*/0/checkpoints/last.ckpt"))
    overrides = [o for o in TINY if not o.startswith(("callbacks.", "augment.", "threads", "trainer."))]
    done = run_module("src.eval", [*overrides, f"ckpt_path={ckpt}", f"paths.log_dir={log_dir}"])
    assert done.returncode == 0, done.stderr[-3000:]
    assert "MA-FusionNet" in done.stdout and "12-step" in done.stdout
    report = run_module("src.report", [f"paths.log_dir={log_dir}", "study=tiny", "table_experiments=[main]",
                                       "ablations=[main,full]"])
    assert report.returncode == 0, report.stderr[-3000:]
    assert "Table 1" in report.stdout and "Table 3" in report.stdout
    budget = "max_time 00:00:05:00, max_epochs 2"
    assert f"| MA-FusionNet (main job) | main | {budget} | 2 | 2 |" in report.stdout  # both seeds in one row, with their budget
    assert "| classic 3-step | baselines | - | - | 1 |" in report.stdout
    assert f"| main | ✓ | ✓ | ✓ | {budget} | 2 | 2 |" in report.stdout and "| full |" in report.stdout
    out = next(Path(log_dir).glob("report/runs/*"))
    assert f"report written to {out}" in report.stdout
    assert {"report.md", "table1.csv", "table1b.csv", "table2a.csv", "table2b.csv", "table3.csv", "conclusions.csv",
            "convergence.csv", "convergence.png", "aae_per_scene.png", "coverage.png", "runs_used.csv"} <= {p.name for p in out.iterdir()}
    client, train_runs = _runs(log_dir, "tiny", "train")
    _, reports = _runs(log_dir, "tiny-reports", "report")
    assert len(reports) == 1 and {r.info.run_id for r in train_runs} <= set(reports[0].data.tags["runs"].split(","))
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
