"""Train a restoration (or segmentation / GAN) model, then test it through the
whole measurement pipeline.

    python -m src.train                                   # the main job (CPU-sized)
    python -m src.train +experiment=ablation_noDC         # one experiment
    python -m src.train -m +experiment=ablation_noMGAF,ablation_noDC,ablation_noRAMA,ablation_noDC_noRAMA,full
    python -m src.train hparams_search=optuna             # learning rate and loss weights
    python -m src.train ckpt_path=last                    # continue the newest killed run

Everything goes to a unique run folder under ``outputs/train/`` and to the
MLflow store ``outputs/mlflow.db`` (docs/training.md).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

import src.utils.resolvers  # noqa: F401  (registers ${project_root:} and ${run_stamp:})
from src.structured_light.decode_options import DecodeOptions
from src.utils.checkpoints import checkpoint_mlflow_run, resolve_checkpoint
from src.utils.cli import fail, run_hydra_cli
from src.utils.config import ConfigError, enabled, require_choice, require_number
from src.utils.instantiators import instantiate_callbacks, instantiate_loggers
from src.utils.logging_utils import log_artifact, log_hyperparameters, log_metrics, run_tags, single_console

log = logging.getLogger("src.train")


# ----------------------------------------------------------------- checks
def check_options(cfg: DictConfig) -> None:
    """Types and ranges of the options, on the composed config, before anything is built (< 1 s)."""
    for key in ("data.batch_size", "data.eval_batch_size", "trainer.check_val_every_n_epoch",
                "trainer.log_every_n_steps", "evaluate.tile", "evaluate.max_scenes", "threads", "data.crop_size"):
        require_number(cfg, key, 1, integer=True, null=key not in ("data.batch_size", "data.eval_batch_size"))
    for key in ("trainer.max_epochs", "trainer.max_steps"):
        require_number(cfg, key, -1, integer=True, null=True)  # -1: no limit
    for key in ("trainer.min_epochs", "data.num_workers", "evaluate.overlap", "evaluate.figure_scenes", "seed"):
        require_number(cfg, key, 0, integer=True, null=key != "seed")
    require_number(cfg, "model.optimizer.lr", 0, null=True)
    require_number(cfg, "trainer.gradient_clip_val", 0, null=True)
    require_choice(cfg, "monitor.mode", ("min", "max"))
    for key in ("model.decode", "evaluate.decode"):  # conf/decode/ entries: checked as DecodeOptions before any data is built
        try:
            DecodeOptions.from_config(OmegaConf.select(cfg, key, default=None), key)
        except (TypeError, ValueError) as err:
            raise ConfigError(str(err)) from None
    for key in ("train", "test", "lightning_test"):
        require_choice(cfg, key, (True, False))
    max_time = OmegaConf.select(cfg, "trainer.max_time")
    if max_time is not None and not (isinstance(max_time, str) and len(max_time.split(":")) == 4
                                     and all(p.isdigit() for p in max_time.split(":"))):
        raise ConfigError(f"trainer.max_time={max_time!r}: expected \"DD:HH:MM:SS\" or null")
    ckpt_path = OmegaConf.select(cfg, "ckpt_path", default=None)  # None too while it is still ??? (eval)
    if ckpt_path is not None and not isinstance(ckpt_path, str):
        raise ConfigError(f"ckpt_path={ckpt_path!r}: expected a .ckpt file, a run folder, 'last' or null")
    check_test_suites(cfg)


def check_test_suites(cfg: DictConfig) -> dict[str, Path]:
    """``evaluate.suites`` (folders of scan folders the trained model is also tested on) and their
    ``evaluate.suite_options``: checked, and every folder holding scans, before anything is built."""
    suites = OmegaConf.select(cfg, "evaluate.suites", default=None)
    if suites is None:
        return {}
    from src.evaluation.suite_runs import check_suites, suite_folders, suite_options

    folders = suite_folders(suites, "evaluate.suites")
    suite_options(OmegaConf.select(cfg, "evaluate.suite_options", default=None), key="evaluate.suite_options")
    check_suites(folders, "evaluate.suites")
    return folders


def check_config(cfg: DictConfig) -> Path | None:
    """Fail before any data is rendered: option types and ranges, checkpoint path and integrity,
    sequence/channel agreement between data and model. Returns the resolved checkpoint."""
    check_options(cfg)
    ckpt = resolve_checkpoint(cfg.get("ckpt_path"), cfg.paths.log_dir, cfg.task_name,
                              exclude=OmegaConf.select(cfg, "paths.output_dir", throw_on_resolution_failure=False))
    if ckpt is not None:
        from src.models.checkpoints import CheckpointError, load_checkpoint

        try:
            load_checkpoint(ckpt)
        except CheckpointError as err:
            raise ConfigError(f"ckpt_path: {err}") from None
    data_seq = OmegaConf.select(cfg, "data.sequence")
    model_seq = OmegaConf.select(cfg, "model.sequence")
    if data_seq and model_seq and data_seq != model_seq:
        raise ConfigError(f"model.sequence={model_seq} but data.sequence={data_seq}: the model must restore the "
                          f"sequence the data serves; set data.sequence={model_seq} or model.sequence={data_seq}")
    channels = OmegaConf.select(cfg, "model.net.channels")
    frames = OmegaConf.select(cfg, "model.frames", default=1)
    if channels is not None and data_seq:
        steps = int(str(data_seq)[2:])
        expected = steps if frames in ("N", "n", "all", steps) else 1
        if int(channels) != expected:
            raise ConfigError(f"model.net.channels={channels} does not match the data: data.sequence={data_seq} gives "
                              f"{steps} frames and model.frames={frames}, so the net must take {expected} channel(s); "
                              f"set model.net.channels={expected} (or model.frames / data.sequence)")
    return ckpt


# ------------------------------------------------------------- building
def build_datamodule(cfg: DictConfig):
    mgaf = hydra.utils.instantiate(cfg.augment.transform) if enabled(cfg.get("augment")) and cfg.augment.get("transform") else None
    masks = {}
    if mgaf is not None and mgaf.mask_source == "segmenter":
        from src.models.segmenter_mask import add_segmenter_masks

        masks["segmenter_masks"] = add_segmenter_masks
    return hydra.utils.instantiate(cfg.data, mgaf=mgaf, **masks, _recursive_=True)


def check_model_fits_data(model, datamodule) -> None:
    """One tiny forward pass on a real training crop: a net whose input
    channels do not match the data fails here, with what to change."""
    import torch

    batch = next(iter(datamodule.train_dataloader()))
    key = getattr(model, "input_key", None)
    if key is None:
        return
    if key not in batch:
        raise ConfigError(f"the model reads batch key {key!r} but the data gives {sorted(batch)}; "
                          "check data.sequence / data.keys against model.sequence")
    frames = batch[key][:1].float()
    try:
        with torch.no_grad():
            model.eval()
            model(frames)
    except (RuntimeError, ValueError) as err:
        raise ConfigError(f"model does not accept the data's {key} frames {tuple(frames.shape)}: {err}. "
                          "Set model.sequence / model.frames / model.net.channels to match data.sequence") from err
    finally:
        model.train()


def mgaf_examples(datamodule, count: int) -> list[dict]:
    """A few (target, reference, mask, fused) tuples for the MGAF figure."""
    import random

    from src.data.mgaf import foreground_mask

    mgaf = datamodule.mgaf
    rng = random.Random(0)
    out = []
    order = sorted(range(len(mgaf.pool)), key=lambda i: -int(mgaf.regions[i].sum()))
    for index in order[:count]:
        fused, info = mgaf.fuse_index(index, rng)
        if info["reference"] is None:
            continue
        target = mgaf.pool[index]
        out.append({"target": target[mgaf.frames_key][0], "reference": mgaf.pool[info["reference"]][mgaf.frames_key][0],
                    "mask": foreground_mask(target, mgaf.mask_source, mgaf.frames_key, mgaf.mask_threshold),
                    "region": info["region"], "fused": fused[mgaf.frames_key][0]})
    return out


# ----------------------------------------------------------------- main
def train(cfg: DictConfig) -> dict[str, Any]:
    """Fit, test and evaluate; returns ``{"metrics", "best_ckpt", "output_dir", "records"}``."""
    started = time.perf_counter()
    ckpt = check_config(cfg)
    import lightning as L
    import torch

    single_console()
    output_dir = Path(cfg.paths.output_dir)
    if ckpt is None and (output_dir / "checkpoints").exists():
        raise ConfigError(f"paths.output_dir={output_dir}: holds another run's checkpoints; give a new folder, or "
                          "ckpt_path=<that run> to resume it")
    output_dir.mkdir(parents=True, exist_ok=True)  # paths.output_dir may be given; Hydra makes only its own run dir
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    L.seed_everything(cfg.seed, workers=True)

    log.info("building data (%s)", cfg.data.scenes._target_)
    datamodule = build_datamodule(cfg)
    datamodule.setup("fit")
    data_seconds = time.perf_counter() - started
    log.info("data ready in %.1f s: %s", data_seconds, {k: len(v) for k, v in datamodule.indices.items()})

    model = hydra.utils.instantiate(cfg.model, _recursive_=False)
    check_model_fits_data(model, datamodule)
    # The resolved config is logged once, flat (log_hyperparameters); Lightning would log the module's
    # hyperparameters a second time under slash keys.
    model._log_hyperparams = datamodule._log_hyperparams = False

    run_id = checkpoint_mlflow_run(ckpt) if ckpt is not None else None
    loggers = instantiate_loggers(cfg.get("logger"), run_id, tags=run_tags(cfg))
    monitor = start_system_metrics(loggers)
    callbacks = instantiate_callbacks(cfg.get("callbacks"), with_logger=bool(loggers))
    trainer = hydra.utils.instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)

    if trainer.is_global_zero and loggers:
        if run_id is None:
            log_hyperparameters(loggers, cfg)
        else:
            log.info("resuming %s into MLflow run %s", ckpt, run_id)
        resolved = output_dir / "config_resolved.yaml"
        if not resolved.exists():
            resolved.write_text(OmegaConf.to_yaml(cfg, resolve=True))
        log_artifact(loggers, resolved)
        if datamodule.mgaf is not None and cfg.augment.get("figure_samples", 0):
            from src.utils.figures import mgaf_figure

            examples = mgaf_examples(datamodule, int(cfg.augment.figure_samples))
            if examples:
                log_artifact(loggers, mgaf_figure(examples, output_dir / "figures" / "mgaf_samples.png"), "figures")

    fit_started = time.perf_counter()
    if cfg.get("train", True):
        trainer.fit(model, datamodule=datamodule, ckpt_path=str(ckpt) if ckpt else None)
    fit_seconds = time.perf_counter() - fit_started
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}

    best = _best_checkpoint(trainer) or (str(ckpt) if ckpt else None)
    if cfg.get("train", True):
        best = validate_stopped_weights(trainer, model, datamodule) or best
    result: dict[str, Any] = {"metrics": metrics, "best_ckpt": best, "output_dir": str(output_dir), "records": []}
    if best and trainer.is_global_zero and loggers and not trainer.fast_dev_run:
        log_artifact(loggers, Path(best), "checkpoints")

    if cfg.get("test", True):
        if cfg.get("lightning_test", True) or trainer.fast_dev_run:
            trainer.test(model, datamodule=datamodule, ckpt_path=best if best and not trainer.fast_dev_run else None)
            metrics.update({k: float(v) for k, v in trainer.callback_metrics.items()})
        if trainer.is_global_zero and cfg.get("evaluate") and cfg.evaluate.get("enabled", True):
            from src.evaluation.pipeline import evaluate_pipeline

            evaluate_cfg, baselines, shown = split_baselines(cfg, datamodule, loggers, fast=bool(trainer.fast_dev_run))
            records = evaluate_pipeline(evaluate_cfg, datamodule, best if not trainer.fast_dev_run else None,
                                        loggers, output_dir, fast=bool(trainer.fast_dev_run), module=model,
                                        baseline_loggers=baselines, shown=shown)
            if best and not trainer.fast_dev_run:
                evaluate_on_suites(cfg, Path(best), loggers, output_dir, baselines)
            for lg in baselines or []:
                lg.finalize("success")
            result["records"] = records
    total = time.perf_counter() - started
    # unprefixed: mlflow ui shows unprefixed names after the test, train and val chart sections
    timing = {"time_data_s": data_seconds, "time_fit_s": fit_seconds, "time_total_s": total}
    if trainer.is_global_zero:
        log_metrics(loggers, timing)
        log.info("data %.0f s, fit %.0f s, total %.0f s; run folder %s", data_seconds, fit_seconds, total, output_dir)
    metrics.update(timing)
    if monitor is not None:
        monitor.finish()
    if trainer.is_global_zero:
        log_run_files(loggers, output_dir)
    for lg in loggers:
        lg.finalize("success")
    return result


def split_baselines(cfg: DictConfig, datamodule, loggers: list,
                    fast: bool = False) -> tuple[DictConfig, list | None, dict]:
    """What this run evaluates, and where the classic baselines' metrics go. With an MLflow logger the
    classic methods are evaluated once per test set (``src.utils.baselines``): into a new ``baselines``
    run when the study has none for this test set, else not at all (their means, read back from that
    run, are only printed). Returns ``(evaluate config, baseline loggers or None: everything into this
    run, means to print)``; tags this run with the test set's digest."""
    from src.evaluation.scenes import METHODS
    from src.utils.baselines import baselines_means, find_baselines_run, open_baselines_run, test_set_digest
    from src.utils.callbacks import mlflow_logger_of

    logger = mlflow_logger_of(loggers)
    classic = [m for m in cfg.evaluate.methods if m in METHODS and not METHODS[m].restore]
    if logger is None or fast or not classic:
        return cfg.evaluate, None, {}
    digest = test_set_digest(datamodule.test_scenes(), cfg.evaluate)
    logger.experiment.set_tag(logger.run_id, "test_set", digest)
    found = find_baselines_run(logger, digest)
    if found is not None:
        log.info("classic baselines of test set %s: MLflow run %s (not evaluated again; its means are printed)",
                 digest, found.info.run_id)
        logger.experiment.set_tag(logger.run_id, "baselines_run", found.info.run_id)
        nets = [m for m in cfg.evaluate.methods if m not in classic]
        shown = baselines_means(found, classic)
        return OmegaConf.merge(cfg.evaluate, {"methods": nets}), [], shown
    baseline = open_baselines_run(cfg.logger.mlflow, cfg, digest)
    logger.experiment.set_tag(logger.run_id, "baselines_run", baseline.run_id)
    log.info("classic baselines of test set %s go to MLflow run %s", digest, baseline.run_id)
    return cfg.evaluate, [baseline], {}


def evaluate_on_suites(cfg: DictConfig, ckpt: Path, loggers: list, output_dir: Path, baselines: list | None) -> None:
    """The best checkpoint on ``evaluate.suites`` (``src.evaluation.suite_runs``), model metrics into this
    run. The classic methods' suite metrics go where the test split's do: into the study's ``baselines``
    run when this run opened it (``baselines``), into the existing one when it lacks them, else nowhere."""
    folders = check_test_suites(cfg)
    if not folders:
        return
    from src.evaluation.suite_runs import run_suites, suite_options
    from src.evaluation.suites import suite_metric_key
    from src.utils.baselines import ExistingRunLogger
    from src.utils.callbacks import mlflow_logger_of

    options = suite_options(cfg.evaluate.get("suite_options"), cfg.evaluate.get("device"), "evaluate.suite_options")
    classic_loggers = baselines
    logger = mlflow_logger_of(loggers)
    if baselines == [] and logger is not None:  # the test set's baselines run exists: add what it lacks
        found = logger.experiment.get_run(logger.run_id).data.tags.get("baselines_run")
        known = logger.experiment.get_run(found).data.metrics if found else {}
        missing = [n for n in folders if suite_metric_key(n, "ps3", "accurate") not in known]
        classic_loggers = [ExistingRunLogger(logger.experiment, found)] if found and missing else []
    run_suites(folders, ckpt, options, loggers, output_dir, classic_loggers)


def start_system_metrics(loggers: list, sampling_interval: float = 10.0):
    """MLflow's CPU, memory, disk (and GPU) sampler on the run, every ``sampling_interval`` s, when
    ``psutil`` is installed (a dependency; MLflow needs it for these); None otherwise."""
    import importlib.util

    from src.utils.callbacks import mlflow_logger_of

    logger = mlflow_logger_of(loggers)
    if logger is None or logger.run_id is None or importlib.util.find_spec("psutil") is None:
        return None
    from mlflow.system_metrics.system_metrics_monitor import SystemMetricsMonitor

    monitor = SystemMetricsMonitor(logger.run_id, sampling_interval=sampling_interval, samples_before_logging=1,
                                   tracking_uri=logger._tracking_uri)
    monitor.start()
    return monitor


def log_run_files(loggers: list, output_dir: Path) -> None:
    """The command line's overrides (Hydra's ``.hydra/overrides.yaml``) and the job's log (``train.log``)."""
    for path in (output_dir / ".hydra" / "overrides.yaml", output_dir / "train.log"):
        if path.is_file():
            log_artifact(loggers, path)


def validate_stopped_weights(trainer, model, datamodule) -> str | None:
    """A fit stopped by its time budget (``trainer.max_time``) stops between two validations, so the
    best checkpoint on the monitored metric can be epochs older than the final weights, which the
    budget's cosine schedule (``callbacks.budget_lr``) has annealed last. Validate the final weights
    once; when they beat the best, save them as ``checkpoints/epoch_<E>_stop.ckpt`` and return its
    path (None: not time-stopped, no monitor, or not better)."""
    from src.utils.callbacks import budget_timer

    callback = trainer.checkpoint_callback
    timer = budget_timer(trainer)
    if (callback is None or callback.monitor is None or callback.dirpath is None or timer is None
            or not timer._duration or trainer.fast_dev_run or trainer.global_step == 0
            or timer.time_remaining("train") > 0):
        return None
    results = trainer.validate(model, datamodule=datamodule, verbose=False)
    score = results[0].get(callback.monitor) if results else None
    if score is None:
        return None
    best = callback.best_model_score
    better = best is None or (score < float(best) if callback.mode == "min" else score > float(best))
    log.info("time budget spent at epoch %d: final weights %s=%.5f, best checkpoint %s", trainer.current_epoch,
             callback.monitor, score, "none" if best is None else f"{float(best):.5f}")
    if not better:
        return None
    path = Path(callback.dirpath) / f"epoch_{trainer.current_epoch:03d}_stop.ckpt"
    trainer.save_checkpoint(path, weights_only=False)  # with the optimiser state, as the other checkpoints
    return str(path)


def _best_checkpoint(trainer) -> str | None:
    callback = trainer.checkpoint_callback
    if callback is None:
        return None
    for path in (callback.best_model_path, callback.last_model_path):
        if path and Path(path).is_file():
            return path
    return None


def optimized_value(cfg: DictConfig, result: dict) -> float | None:
    """The value Optuna minimises/maximises (``optimized_metric``), if set."""
    name = cfg.get("optimized_metric")
    if not name:
        return None
    if name not in result["metrics"]:
        raise ConfigError(f"optimized_metric={name} was not logged; logged: {sorted(result['metrics'])}")
    return result["metrics"][name]


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    try:
        result = train(cfg)
    except ConfigError as err:
        fail("train", err)
    return optimized_value(cfg, result)


if __name__ == "__main__":
    run_hydra_cli("train", "train", main, check=check_options)
