"""OmegaConf resolvers used by conf/ (registered on import).

``${project_root:}``  the repository root (folder holding conf/).
``${run_stamp:}``     a run-folder name unique even for jobs started in the
                      same second: ``YYYY-mm-dd_HH-MM-SS_micro_p<pid>``; under
                      SLURM or torchrun every rank of one job must share it,
                      so it is ``YYYY-mm-dd_<job id>`` there.
"""
from __future__ import annotations

import os
from datetime import datetime
from functools import lru_cache
from pathlib import Path

from omegaconf import OmegaConf

PROJECT_ROOT = Path(__file__).resolve().parents[2]


def job_id() -> str | None:
    """An id shared by all ranks of a cluster job, or None on a workstation."""
    slurm = os.environ.get("SLURM_JOB_ID")
    if slurm:
        task = os.environ.get("SLURM_ARRAY_TASK_ID")
        return f"slurm{slurm}" + (f"_{task}" if task else "")
    elastic = os.environ.get("TORCHELASTIC_RUN_ID")
    if elastic and elastic != "none":
        return f"torchrun{elastic}"
    return None


@lru_cache(maxsize=1)
def run_stamp() -> str:
    """Computed once per process so every interpolation agrees."""
    now = datetime.now()
    shared = job_id()
    if shared:
        return f"{now:%Y-%m-%d}_{shared}"
    return f"{now:%Y-%m-%d_%H-%M-%S_%f}_p{os.getpid()}"


def register() -> None:
    OmegaConf.register_new_resolver("project_root", lambda: str(PROJECT_ROOT), replace=True)
    OmegaConf.register_new_resolver("run_stamp", run_stamp, replace=True)


register()
