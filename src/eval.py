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

import json
import logging
import math
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

import src.utils.resolvers  # noqa: F401
from src.utils.config import ConfigError, flatten

log = logging.getLogger("src.eval")


def _restorer(ckpt: str | None, cfg: DictConfig, module=None):
    """A ``FringeRestorer`` from the checkpoint (the deployment path), or from
    the in-memory module when there is no checkpoint (fast_dev_run)."""
    import torch

    from src.models.restorer import FringeRestorer

    device = cfg.get("device") or ("cuda" if torch.cuda.is_available() else "cpu")
    tile, overlap = int(cfg.get("tile", 256)), int(cfg.get("overlap", 32))
    ensemble = bool(cfg.get("self_ensemble", False))
    views = {"self_ensemble": ensemble, "order_ensemble": bool(cfg.get("order_ensemble", False)),
             "keep_reliable": cfg.get("keep_reliable", 1.5)}
    if ckpt is not None:
        from src.models.restorer import _load_checkpoint, build_net

        checkpoint = _load_checkpoint(Path(ckpt))
        hp = dict(checkpoint["hyper_parameters"])
        if hp.get("model_kind") == "gan":  # the restorer takes restoration kinds only; a GAN's generator restores too
            net = build_net(Path(ckpt), hp, checkpoint["state_dict"])
            return FringeRestorer(net, hp, Path(ckpt), torch.device(device), tile=tile, overlap=overlap, **views)
        return FringeRestorer.from_checkpoint(ckpt, device=device, tile=tile, overlap=overlap, **views)
    if module is not None and getattr(module, "model_kind", None) in ("restoration", "gan"):
        return FringeRestorer(module.net.eval(), dict(module.hparams), Path("<in-memory model>"), torch.device(device),
                              tile=tile, overlap=overlap, **views)
    return None


def evaluate_pipeline(cfg: DictConfig, datamodule, ckpt: str | None, loggers: list, output_dir: Path,
                      fast: bool = False, title: str = "test split, full images", module=None) -> list[dict]:
    """Evaluate ``cfg.methods`` on ``datamodule.test_scenes()``; print the
    table, write CSV/JSON/Markdown and figures under ``output_dir``, log it
    all to the loggers. Returns the per-scene records."""
    from src.utils.evaluation import METHODS, evaluate_scenes, resolve_methods, summarize
    from src.utils.tables import print_summary

    names = list(cfg.methods)
    needs_net = any(METHODS[n].restore for n in names if n in METHODS)
    restorer = _restorer(ckpt, cfg, module) if needs_net else None
    if restorer is None and needs_net:
        log.warning("no checkpoint: evaluating the classic methods only")
        names = [n for n in names if not METHODS[n].restore]
    scenes = list(datamodule.test_scenes())
    limit = 1 if fast else cfg.get("max_scenes")
    scenes = scenes[: int(limit)] if limit else scenes
    if not scenes:
        raise ConfigError("the test split is empty: raise data.scenes.n or the test fraction data.split.test")
    if any(METHODS[n].multi_exposure for n in names) and "bracket/times" not in scenes[0]:
        log.warning("test scenes have no exposure bracket: dropping the multi-exposure baseline")
        names = [n for n in names if not METHODS[n].multi_exposure]
    if restorer is not None:
        steps = scenes[0][f"shiny/{restorer.sequence}"].shape[0]
        restorer.check_scan(restorer.sequence, steps, restorer.bit_depth)
    methods = resolve_methods(names, (lambda f: restorer.restore(f)[0]) if restorer is not None else None)
    source = datamodule.scenes
    started = time.perf_counter()
    records, kept = evaluate_scenes(scenes, methods, period=float(source.period), rig=getattr(source, "rig", None),
                                    restore=(lambda f: restorer.restore(f)[0]) if restorer is not None else None,
                                    decode=OmegaConf.to_container(cfg.get("decode") or {}, resolve=True),
                                    keep=int(cfg.get("figure_scenes", 2)),
                                    families=list(getattr(source, "families", []) or []),
                                    validity=str(cfg.get("validity", "modulation")))
    seconds = time.perf_counter() - started
    summary = summarize(records)
    by_family = summarize(records, by="family")
    ensemble = ""
    if restorer is not None and (restorer.self_ensemble or restorer.order_ensemble):
        views = (["4 mirror images"] if restorer.self_ensemble else []) + \
                ([f"{len(restorer.orderings)} frame orderings"] if restorer.order_ensemble else [])
        ensemble = ", model: mean over " + " x ".join(views)
    print_summary(summary, f"{title}: {len(scenes)} scenes ({seconds:.0f} s){ensemble}")
    written = write_results(output_dir, records, summary, by_family, kept, methods, source)
    from src.train import log_artifact, log_metrics

    metrics = {}
    for method, values in summary.items():
        for key, value in values.items():
            if isinstance(value, float):
                metrics[f"test_pipeline/{method}/{key}"] = value
    for family, per_method in by_family.items():
        for method, values in per_method.items():
            for key in ("aae_ref12", "coverage_raw", "coverage_accurate", "depth_mae", "depth_ssim"):
                if key in values:
                    metrics[f"test_pipeline/{method}/{family}/{key}"] = values[key]
    log_metrics(loggers, metrics)
    for path in written:
        log_artifact(loggers, path, "figures" if path.suffix == ".png" else "results" if path.suffix != ".ply" else "point_clouds")
    return records


def write_results(output_dir: Path, records, summary, by_family, kept, methods, source) -> list[Path]:
    """results.csv (per scene), summary.json, results.md and the figures, under ``output_dir/test``."""
    from src.utils.atomic import atomic_write_text
    from src.utils.evaluation import records_csv
    from src.utils.figures import aae_heatmap, phase_error_figure
    from src.utils.tables import markdown_table, summary_rows

    out = output_dir / "test"
    out.mkdir(parents=True, exist_ok=True)
    written = [atomic_write_text(out / "results.csv", records_csv(records)),
               atomic_write_text(out / "summary.json", json.dumps({"methods": summary, "families": by_family}, indent=1, default=str))]
    header, rows = summary_rows(summary)
    md = markdown_table(header, rows)
    for family, per_method in by_family.items():
        h, r = summary_rows(per_method)
        md += f"\n**{family}**\n\n" + markdown_table(h, r)
    written.append(atomic_write_text(out / "results.md", md))
    figures = out / "figures"
    aae = {summary[m.key]["label"]: [r.get("aae_ref12", math.nan) for r in records if r["method"] == m.key] for m in methods}
    written.append(aae_heatmap(aae, figures / "aae_per_scene.png"))
    for k, scene in enumerate(kept):
        if scene.reference is not None:
            errors = {summary[m]["label"]: (p - scene.reference).abs() for m, p in scene.phase.items()}
            written.append(phase_error_figure(errors, figures / f"phase_error_scene{k}.png"))
    restored = [s for s in kept if s.restored is not None]
    if restored and "model" in summary:
        written.extend(_restoration_figures(restored, figures, source, kept))
    return written


def _restoration_figures(restored, figures: Path, source, kept) -> list[Path]:
    """Restored fringes next to input and target, and the model's point cloud."""
    from src.structured_light.geometry import point_cloud, projector_coordinate, triangulate
    from src.structured_light.ply import write_ply
    from src.utils.atomic import atomic_write
    from src.utils.figures import point_cloud_figure, restoration_figure

    written = []
    rows = [{"input": s.inputs[0], "restored": s.restored[0],
             "target": s.target[0] if s.target is not None else s.restored[0]} for s in restored]
    written.append(restoration_figure(rows, figures / "restored_fringes.png"))
    rig = getattr(source, "rig", None)
    phase = restored[0].phase.get("model")
    if rig is not None and phase is not None and tuple(rig.camera.size) == (phase.shape[-1], phase.shape[-2]):
        points = triangulate(rig, projector_coordinate(phase[None], float(source.period)))[0]
        cloud = point_cloud(points, None)
        ply = figures.parent / "model_scene0.ply"
        written.append(atomic_write(ply, lambda p: write_ply(p, cloud.numpy())))
        written.append(point_cloud_figure(cloud, figures / "point_cloud_scene0.png"))
    return written


def run(cfg: DictConfig) -> list[dict]:
    """Build the test split of ``cfg.data`` and evaluate ``cfg.evaluate`` on it."""
    from src.utils.checkpoints import resolve_checkpoint
    from src.train import build_loggers

    ckpt = resolve_checkpoint(cfg.get("ckpt_path"), cfg.paths.log_dir, "train")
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
    loggers = build_loggers(cfg, None)
    for lg in loggers:
        lg.log_hyperparams(flatten(cfg))
    records = evaluate_pipeline(cfg.evaluate, datamodule, str(ckpt) if ckpt else None, loggers, Path(cfg.paths.output_dir))
    for lg in loggers:
        lg.finalize("success")
    return records


@hydra.main(version_base="1.3", config_path="../conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
