"""Evaluate a checkpoint, or the classic baselines, through the whole
measurement pipeline on the test split: restore every frame, decode with the
Gray code, absolute phase, depth, metrics; the classic 3-, 4-, 12-step,
saturation-aware 12-step and multi-exposure baselines go through the same
code without a network.

    python -m src.eval ckpt_path=outputs/train/runs/<run>/checkpoints/last.ckpt
    python -m src.eval evaluate.methods=[ps3,ps4,ps12,ps12_sat,me]      # no network
    python -m src.eval ckpt_path=PATH '~data' suites='{twin_256: data/suites/twin_rigs/256x256}'

The data config must be the one the model was trained with (same scenes,
same split seed) for the test split to be the same scenes: pass the run's
overrides, or ``+experiment=...`` as in training.

``suites={name: folder, ...}`` also evaluates the checkpoint on folders of scan
folders (``src.evaluation.suites``: one table row per suite, written to
``<run>/suites/suites.{md,csv,json}`` and logged as ``suite/<name>/<method>/<metric>``);
``~data`` leaves the test split out. docs/evaluation.md.
"""
from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

import src.utils.resolvers  # noqa: F401
from src.structured_light.decode_options import DecodeOptions
from src.utils.cli import fail, run_hydra_cli
from src.utils.config import ConfigError, require_number
from src.utils.instantiators import instantiate_loggers
from src.utils.logging_utils import log_hyperparameters

log = logging.getLogger("src.eval")


def check_options(cfg: DictConfig) -> None:
    """Types and ranges of the evaluation options, before any data is built."""
    for key in ("evaluate.tile", "evaluate.max_scenes", "data.eval_batch_size"):
        require_number(cfg, key, 1, integer=True, null=key == "evaluate.max_scenes")
    for key in ("evaluate.overlap", "evaluate.figure_scenes"):
        require_number(cfg, key, 0, integer=True)
    for key in ("evaluate.decode",):  # conf/decode/ entries: checked as DecodeOptions before any data is built
        try:
            DecodeOptions.from_config(OmegaConf.select(cfg, key, default=None), key)
        except (TypeError, ValueError) as err:
            raise ConfigError(str(err)) from None
    ckpt_path = OmegaConf.select(cfg, "ckpt_path", default=None)  # None too while it is still ??? (eval)
    if ckpt_path is not None and not isinstance(ckpt_path, str):
        raise ConfigError(f"ckpt_path={ckpt_path!r}: expected a .ckpt file, a run folder, 'last' or null")
    if suite_folders(cfg):
        suite_options(cfg)
    if cfg.get("data") is None and not cfg.get("suites"):
        raise ConfigError("nothing to evaluate: give data (data=synthetic, the default, for the test split) "
                          "or suites='{name: folder, ...}'")


def suite_folders(cfg: DictConfig) -> dict[str, Path]:
    """``cfg.suites`` as ``{name: folder}`` (empty when null); a ``ConfigError`` naming the key otherwise."""
    from src.evaluation.suite_runs import suite_folders as folders

    return folders(OmegaConf.select(cfg, "suites", default=None))


def suite_options(cfg: DictConfig):
    """``cfg.suite_options`` (and ``evaluate.device``) as a ``SuiteOptions``; a ``ConfigError`` naming the key."""
    from src.evaluation.suite_runs import suite_options as options

    return options(cfg.get("suite_options"), OmegaConf.select(cfg, "evaluate.device", default=None))


def run_suites(cfg: DictConfig, suites: dict[str, Path], ckpt: Path, loggers: list, output_dir: Path) -> list:
    """Evaluate ``ckpt`` on every suite (``src.evaluation.suite_runs.run_suites``)."""
    from src.evaluation.suite_runs import run_suites as evaluate

    return evaluate(suites, ckpt, suite_options(cfg), loggers, output_dir)


def run(cfg: DictConfig) -> list[dict]:
    """Build the test split of ``cfg.data`` and evaluate ``cfg.evaluate`` on it; with ``cfg.suites``,
    evaluate the checkpoint on each suite too (``run_suites``). Returns the test split's records."""
    from src.evaluation.pipeline import evaluate_pipeline
    from src.evaluation.suite_runs import check_suites
    from src.utils.checkpoints import resolve_checkpoint
    from src.utils.output_dirs import OutputPathError, check_output_path

    check_options(cfg)
    suites = suite_folders(cfg)
    ckpt = resolve_checkpoint(cfg.get("ckpt_path"), cfg.paths.log_dir, "train")
    if suites and ckpt is None:
        raise ConfigError("suites=... evaluates a checkpoint: pass ckpt_path=<.ckpt>")
    check_suites(suites)
    inputs = [ckpt, OmegaConf.select(cfg, "data.scenes.root", throw_on_resolution_failure=False), *suites.values()]
    try:  # the results go to <output_dir>/test and /suites: never into the data or next to the checkpoint's own files
        for sub in ("test", "suites"):
            check_output_path(Path(cfg.paths.output_dir) / sub, inputs, key="paths.output_dir")
    except OutputPathError as err:
        raise ConfigError(str(err)) from None
    if cfg.get("data") is None:
        return _suites_only(cfg, suites, ckpt)
    if any(str(m).startswith("model") for m in cfg.evaluate.methods) and ckpt is None:
        raise ConfigError("evaluate.methods has 'model' but ckpt_path is null: pass ckpt_path=<.ckpt>, or "
                          "evaluate.methods=[ps3,ps4,ps12,ps12_sat,me] for the classic baselines alone")
    if ckpt is not None:
        _check_checkpoint(ckpt)
    datamodule = hydra.utils.instantiate(cfg.data, mgaf=None)
    datamodule.setup("test")
    loggers = instantiate_loggers(cfg.get("logger"), tags={"role": "eval", "study": str(cfg.get("study", ""))})
    log_hyperparameters(loggers, cfg)
    records = evaluate_pipeline(cfg.evaluate, datamodule, str(ckpt) if ckpt else None, loggers, Path(cfg.paths.output_dir))
    if suites:
        run_suites(cfg, suites, ckpt, loggers, Path(cfg.paths.output_dir))
    for lg in loggers:
        lg.finalize("success")
    return records


def _check_checkpoint(ckpt: Path) -> None:
    """The checkpoint loads as a restorer, before anything is evaluated."""
    from src.models.restorer import CheckpointError, FringeRestorer

    try:
        FringeRestorer.from_checkpoint(ckpt, device="cpu")
    except CheckpointError as err:
        raise ConfigError(str(err)) from err


def _suites_only(cfg: DictConfig, suites: dict[str, Path], ckpt: Path) -> list[dict]:
    """``~data``: the suites alone (no test split)."""
    _check_checkpoint(ckpt)
    loggers = instantiate_loggers(cfg.get("logger"), tags={"role": "eval", "study": str(cfg.get("study", ""))})
    log_hyperparameters(loggers, cfg)
    run_suites(cfg, suites, ckpt, loggers, Path(cfg.paths.output_dir))
    for lg in loggers:
        lg.finalize("success")
    return []


@hydra.main(version_base="1.3", config_path="../conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    from src.models.checkpoints import CheckpointError

    from src.evaluation.suites import SuiteError
    from src.models.reconstruction import ReconstructError
    from src.structured_light.io import ScanFormatError

    try:
        run(cfg)
    except (ConfigError, CheckpointError, SuiteError, ReconstructError, ScanFormatError) as err:
        fail("eval", err)


if __name__ == "__main__":
    run_hydra_cli("eval", "eval", main, check=check_options)
