"""Suites from a config: the ``suites`` / ``suite_options`` keys of ``python -m src.eval`` and the
``evaluate.suites`` / ``evaluate.suite_options`` keys of ``python -m src.train`` (a study's runs are
tested on the path-traced suite too), checked before any work, then evaluated, printed, written and
logged (``run_suites``)."""
from __future__ import annotations

import datetime
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from src.evaluation.suites import SuiteOptions, evaluate_suites, print_suite_table, suite_metrics, suite_scans, \
    write_suite_results
from src.utils.cli import CONFIG_DIR
from src.utils.config import ConfigError

log = logging.getLogger(__name__)


def suite_folders(suites, key: str = "suites") -> dict[str, Path]:
    """A ``{name: folder}`` config node as paths (empty when null); a ``ConfigError`` naming ``key`` otherwise."""
    if suites is None:
        return {}
    if not OmegaConf.is_dict(suites) or not suites:
        raise ConfigError(f"{key}={suites!r}: expected a mapping {{name: folder, ...}}, e.g. "
                          f"{key}='{{twin_256: data/suites/twin_rigs/256x256}}'")
    folders = {}
    for name, folder in suites.items():
        if not isinstance(folder, str) or not folder:
            raise ConfigError(f"{key}.{name}={folder!r}: expected a folder of scan folders")
        folders[str(name)] = Path(folder)
    return folders


def suite_options(options, device: str | None = None, key: str = "suite_options") -> SuiteOptions:
    """A ``suite_options`` config node (and the evaluation's device) as ``SuiteOptions``; a ``ConfigError`` naming ``key``."""
    opts = OmegaConf.to_container(options, resolve=True) if options else {}
    try:
        return SuiteOptions(**{**opts, "classic": tuple(opts.get("classic", SuiteOptions.classic)),
                               "model": opts.get("model") or {}, "device": device})
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{key}: {err}") from None


def suite_build_command(folder: Path) -> str:
    """The command that writes ``folder``: a cached suite of conf/generate.yaml or conf/pathtraced/ when
    the folder is (inside) one's root, else a ``scans=`` export."""
    target = folder.resolve()
    known = [(OmegaConf.load(CONFIG_DIR / "generate.yaml").get("suites") or {}, ""),
             (OmegaConf.load(CONFIG_DIR / "pathtraced" / "default.yaml").get("suites") or {}, "renderer=pathtraced ")]
    for suites, renderer in known:
        for name, spec in suites.items():
            root = Path(str(spec.get("root", ""))).resolve()
            if target == root or root in target.parents:
                return f"python -m src.generate {renderer}suite={name}"
    return f"python -m src.generate scans={folder} n=8 split=test seed=7 size=[H,W]"


def check_suites(suites: dict[str, Path], key: str = "suites") -> None:
    """Every suite folder holds scans, before anything is evaluated; else a one-line error with the command."""
    for name, folder in suites.items():
        if not folder.is_dir():
            raise ConfigError(f"{key}.{name}: {folder} does not exist; build it with `{suite_build_command(folder)}`")
        if not suite_scans(folder):
            raise ConfigError(f"{key}.{name}: {folder} holds no scan folder (*/scan.yaml); build it with "
                              f"`{suite_build_command(folder)}`")


def run_suites(suites: dict[str, Path], ckpt: Path, options: SuiteOptions, loggers: list, output_dir: Path,
               classic_loggers: list | None = None) -> list:
    """Evaluate ``ckpt`` on every suite: print the table, write it under ``output_dir/suites``, log the means.

    ``classic_loggers``: where the classic methods' suite metrics go (a study's ``baselines`` run,
    ``src.utils.baselines``; ``[]``: nowhere, they are logged already); None: with the model's."""
    import torch

    from src.utils.logging_utils import log_artifact, log_metrics
    from src.utils.machine import describe_machine

    results = evaluate_suites(suites, ckpt, options, log=log.info)
    model = ", ".join(f"{k}={v}" for k, v in options.model.items()) or "reconstruct's defaults"
    note = (f"checkpoint: {ckpt}; model: {model}; classic: {options.classic_decode} rule; "
            f"machine: {describe_machine()}, {torch.get_num_threads()} torch threads; date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC")
    print_suite_table(results, f"test suites ({note})")
    written = write_suite_results(output_dir / "suites", results, note, options)
    metrics = suite_metrics(results)
    if classic_loggers is None:
        log_metrics(loggers, metrics)
    else:
        classic = {k: v for k, v in metrics.items() if k.split("/")[2] in options.classic}
        log_metrics(loggers, {k: v for k, v in metrics.items() if k not in classic})
        log_metrics(classic_loggers, classic)
    for path in written:
        log_artifact(loggers, path, "results")
    return results


__all__ = ["check_suites", "run_suites", "suite_build_command", "suite_folders", "suite_options"]
