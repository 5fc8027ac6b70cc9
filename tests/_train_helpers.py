"""Shared pieces of the training tests: tiny overrides, in-process compose,
and a callback that SIGKILLs its own process (a real crash: no cleanup)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import lightning as L

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

# Tiny: a dozen 48x48 toy scenes, 32 px crops, two frames a batch, one thread.
TINY = [
    "data=toy", "data.scenes.n=10", "data.scenes.size=48", "data.crop_size=32", "data.batch_size=2",
    "data.eval_batch_size=2", "threads=1", "evaluate.methods=[model,model_npr,ps3,ps4,ps12]", "evaluate.figure_scenes=1",
    "callbacks.rich_progress_bar=null", "augment.figure_samples=1", "trainer.check_val_every_n_epoch=1",
]


def compose_train(overrides: list[str], tmp_path: Path, config_name: str = "train"):
    """The composed config, with the Hydra runtime set as a real run would."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    import src.utils.resolvers  # noqa: F401

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=config_name, overrides=overrides + [f"paths.log_dir={tmp_path}"], return_hydra_config=True)
    out = tmp_path / "run"
    out.mkdir(parents=True, exist_ok=True)
    with open_dict(cfg):
        cfg.paths.output_dir = str(out)
        cfg.hydra.runtime.output_dir = str(out)
        cfg.hydra.job.num = 0
    HydraConfig.instance().set_config(cfg)
    return cfg


def run_module(module: str, args: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env.pop("MLFLOW_TRACKING_URI", None)
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


class KillAtEpoch(L.Callback):
    """SIGKILL this process when epoch ``epoch`` starts (earlier epochs'
    checkpoints are complete on disk by then)."""

    def __init__(self, epoch: int = 2) -> None:
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        if trainer.current_epoch >= self.epoch:
            os.kill(os.getpid(), signal.SIGKILL)
