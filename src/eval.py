"""Evaluate a checkpoint, or the classic baselines, through the whole
measurement pipeline on the test split: restore every frame, decode with the
Gray code, absolute phase, depth, metrics; the classic 3-, 4-, 12-step,
saturation-aware 12-step and multi-exposure baselines go through the same
code without a network.

    python -m src.eval ckpt_path=outputs/train/runs/<run>/checkpoints/last.ckpt
    python -m src.eval evaluate.methods=[ps3,ps4,ps12,ps12_sat,me]      # no network

The data config must be the one the model was trained with (same scenes,
same split seed) for the test split to be the same scenes: pass the run's
overrides, or ``+experiment=...`` as in training.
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


def run(cfg: DictConfig) -> list[dict]:
    """Build the test split of ``cfg.data`` and evaluate ``cfg.evaluate`` on it."""
    from src.evaluation.pipeline import evaluate_pipeline
    from src.utils.checkpoints import resolve_checkpoint
    from src.utils.output_dirs import OutputPathError, check_output_path

    check_options(cfg)
    ckpt = resolve_checkpoint(cfg.get("ckpt_path"), cfg.paths.log_dir, "train")
    inputs = [ckpt, OmegaConf.select(cfg, "data.scenes.root", throw_on_resolution_failure=False)]
    try:  # the results go to <output_dir>/test: never into the data or next to the checkpoint's own files
        check_output_path(Path(cfg.paths.output_dir) / "test", inputs, key="paths.output_dir")
    except OutputPathError as err:
        raise ConfigError(str(err)) from None
    if any(str(m).startswith("model") for m in cfg.evaluate.methods) and ckpt is None:
        raise ConfigError("evaluate.methods has 'model' but ckpt_path is null: pass ckpt_path=<.ckpt>, or "
                          "evaluate.methods=[ps3,ps4,ps12,ps12_sat,me] for the classic baselines alone")
    if ckpt is not None:
        from src.models.restorer import CheckpointError, FringeRestorer

        try:
            FringeRestorer.from_checkpoint(ckpt, device="cpu")
        except CheckpointError as err:
            raise ConfigError(str(err)) from err
    datamodule = hydra.utils.instantiate(cfg.data, mgaf=None)
    datamodule.setup("test")
    loggers = instantiate_loggers(cfg.get("logger"), tags={"role": "eval", "study": str(cfg.get("study", ""))})
    log_hyperparameters(loggers, cfg)
    records = evaluate_pipeline(cfg.evaluate, datamodule, str(ckpt) if ckpt else None, loggers, Path(cfg.paths.output_dir))
    for lg in loggers:
        lg.finalize("success")
    return records


@hydra.main(version_base="1.3", config_path="../conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    from src.models.checkpoints import CheckpointError

    try:
        run(cfg)
    except (ConfigError, CheckpointError) as err:
        fail("eval", err)


if __name__ == "__main__":
    run_hydra_cli("eval", "eval", main, check=check_options)
