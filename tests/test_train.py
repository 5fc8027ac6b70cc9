"""Every experiment config trains one fast_dev_run step on the CPU; bad
configs fail before training with a message that says what to change."""
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException

from src.utils.config import ConfigError
from tests._train_helpers import CONF, TINY, compose_train

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
# Experiments that size the data themselves for a GPU: back to tiny CPU settings.
SCALE_DOWN = {
    "paper": ["trainer=cpu", "data.num_workers=0", "data.pin_memory=false", "data.batch_size=2",
              "data.crop_size=32", "~data.scenes.cache", "data.scenes.size=48", "data.scenes.n=10",
              "model.net.widths=[12,24,32,48,64]", "model.net.depths=[1,1,1,1]"],
}
# The paper-scale baselines: the paper's data and trainer, scaled down the same way, their own nets.
SCALE_DOWN |= {f"baseline_{net}_paper": SCALE_DOWN["paper"][:-2] for net in ("gan", "dcmcnet", "unet")}


def test_experiment_list_is_complete():
    required = {"full", "ablation_noMGAF", "ablation_noDC", "ablation_noRAMA", "ablation_noDC_noRAMA",
                "baseline_gan", "baseline_dcmcnet", "baseline_unet", "segmenter", "paper"}
    assert required <= set(EXPERIMENTS)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_fast_dev_run(experiment, tmp_path):
    from src.train import train

    overrides = [f"+experiment={experiment}", *TINY, "trainer.fast_dev_run=true", "logger=none",
                 *SCALE_DOWN.get(experiment, [])]
    cfg = compose_train(overrides, tmp_path)
    assert cfg.experiment_name == experiment.removesuffix("_paper")  # a paper-scale baseline keeps its name
    result = train(cfg)
    assert any(k.endswith("loss") for k in result["metrics"]), result["metrics"]
    if cfg.evaluate.enabled:
        methods = {r["method"] for r in result["records"]}
        assert {"model", "ps3"} <= methods


def test_ablation_switches_reach_the_model(tmp_path):
    cfg = compose_train(["+experiment=ablation_noDC_noRAMA", *TINY], tmp_path)
    assert cfg.model.net.use_dc is False and cfg.model.net.use_rama is False and cfg.augment.name == "mgaf"
    cfg = compose_train(["+experiment=ablation_noMGAF", *TINY], tmp_path)
    assert cfg.augment.transform is None and cfg.model.net.use_dc is True


def test_unknown_experiment_lists_the_choices(tmp_path):
    with pytest.raises(ConfigCompositionException) as err:
        compose_train(["+experiment=ablation_noFOO"], tmp_path)
    message = str(err.value) + str(err.value.__cause__)
    assert "experiment/ablation_noFOO" in message and "ablation_noDC" in message


def test_channel_mismatch_fails_before_training(tmp_path):
    from src.train import train

    cfg = compose_train([*TINY, "+model.net.channels=4"], tmp_path)
    with pytest.raises(ConfigError, match=r"model\.net\.channels=4.*set model\.net\.channels=3"):
        train(cfg)
    assert not (Path(cfg.paths.output_dir) / "checkpoints").exists()
    cfg = compose_train([*TINY, "data.sequence=ps4"], tmp_path)
    with pytest.raises(ConfigError, match="model.sequence=ps3 but data.sequence=ps4"):
        train(cfg)


def test_missing_checkpoint_fails_before_training(tmp_path):
    from src.train import train

    cfg = compose_train([*TINY, f"ckpt_path={tmp_path}/nope.ckpt"], tmp_path)
    with pytest.raises(ConfigError, match="no such checkpoint file"):
        train(cfg)
    cfg = compose_train([*TINY, "ckpt_path=last"], tmp_path)
    with pytest.raises(ConfigError, match="ckpt_path=last: no checkpoints/last.ckpt"):
        train(cfg)


def test_an_output_dir_holding_another_runs_checkpoints_is_refused(tmp_path):
    from src.train import train

    cfg = compose_train(TINY, tmp_path)
    kept = Path(cfg.paths.output_dir) / "checkpoints" / "last.ckpt"
    kept.parent.mkdir(parents=True)
    kept.write_bytes(b"a previous run")
    with pytest.raises(ConfigError, match="paths.output_dir=.*holds another run's checkpoints"):
        train(cfg)
    assert kept.read_bytes() == b"a previous run"


def test_run_folders_are_unique_within_one_second():
    from src.utils import resolvers

    stamp = resolvers.run_stamp()
    assert stamp == resolvers.run_stamp()  # one value per process
    assert stamp.endswith(f"_p{__import__('os').getpid()}") and len(stamp.split("_")[2]) == 6  # microseconds


def test_params_are_flat_and_skip_hydra(tmp_path):
    from src.utils.config import flatten

    cfg = compose_train(TINY, tmp_path)
    params = flatten(cfg)
    assert params["model.net.use_dc"] == "True" and params["augment.name"] == "mgaf"
    assert not any(k.startswith("hydra.") for k in params)


def test_store_and_experiment_exist_before_any_job(tmp_path):
    from mlflow.tracking import MlflowClient

    from src.utils.mlflow_store import PrepareMLflowStore

    cfg = compose_train(TINY, tmp_path)
    PrepareMLflowStore().on_multirun_start(cfg)  # what Hydra calls before launching the sweep's jobs
    experiment = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db").get_experiment_by_name("shinyscan")
    assert experiment is not None and experiment.artifact_location == f"file://{tmp_path}/mlartifacts"


def test_a_time_boxed_fit_validates_and_keeps_its_final_weights(tmp_path):
    """A fit stopped by trainer.max_time between two validations: its final weights are validated
    once and, better than any earlier checkpoint (here there is none), saved and tested."""
    import torch

    from src.train import train

    cfg = compose_train([*TINY, "logger=none", "trainer.max_epochs=100000", "trainer.max_time=00:00:00:03",
                         "trainer.check_val_every_n_epoch=100000", "evaluate.methods=[model,ps3]"], tmp_path)
    result = train(cfg)
    best = Path(result["best_ckpt"])
    assert best.name.endswith("_stop.ckpt") and best.parent == tmp_path / "run" / "checkpoints"
    saved = torch.load(best, map_location="cpu", weights_only=True)
    assert best.name == f"epoch_{saved['epoch']:03d}_stop.ckpt" and saved["global_step"] > 0
    # the camera periods of the training crops are recorded: the toy scenes' fringes are 16 px (data=toy)
    periods = saved["hyper_parameters"]["camera_period"]
    assert periods["tile"] == 32 and periods["low"] <= periods["median"] <= periods["high"]
    assert 14.0 < periods["median"] < 18.0, periods
    assert result["records"], "the pipeline test ran on the stopped weights"
