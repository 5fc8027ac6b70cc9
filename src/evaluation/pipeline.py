"""Evaluate a restorer and the classic baselines through the whole
measurement pipeline on a data module's test scenes (``evaluate_scenes``),
then print the table, write the results and figures and log them: what
``python -m src.eval`` runs, and ``python -m src.train`` after its fit.
"""
from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from src.evaluation.scenes import METHODS, SUMMARY_COLUMNS, evaluate_scenes, records_csv, resolve_methods, summarize
from src.utils.config import ConfigError
from src.utils.logging_utils import log_artifact, log_metrics
from src.utils.tables import markdown_table, print_summary, summary_rows

log = logging.getLogger(__name__)


def _restorer(ckpt: str | None, cfg: DictConfig, module=None):
    """A ``FringeRestorer`` from the checkpoint (the deployment path), or from
    the in-memory module when there is no checkpoint (fast_dev_run)."""
    import torch

    from src.models.restorer import FringeRestorer

    device = cfg.get("device") or ("cuda" if torch.cuda.is_available() else "cpu")
    tile, overlap = int(cfg.get("tile", 256)), int(cfg.get("overlap", 32))
    ensemble = bool(cfg.get("self_ensemble", False))
    views = {"self_ensemble": ensemble, "order_ensemble": bool(cfg.get("order_ensemble", False)),
             "keep_reliable": None}  # the do-no-harm merge is applied per method (evaluate_scenes)
    if ckpt is not None:
        from src.models.checkpoints import load_checkpoint
        from src.models.restorer import build_net

        checkpoint = load_checkpoint(Path(ckpt))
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
                      fast: bool = False, title: str = "test split, full images", module=None,
                      baseline_loggers: list | None = None, shown: dict | None = None) -> list[dict]:
    """Evaluate ``cfg.methods`` on ``datamodule.test_scenes()``; print the
    table, write CSV/JSON/Markdown and figures under ``output_dir``, log it
    all to the loggers; with ``baseline_loggers``, the classic methods' metrics
    go to those instead (the study's ``baselines`` run, ``src.utils.baselines``);
    ``shown``: ``{method: {metric: mean}}`` of methods not evaluated here (from the
    baselines run of the same test scenes), printed under this run's rows and nowhere else. Returns the per-scene records."""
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
                                    decode=OmegaConf.to_container(cfg.decode, resolve=True) if cfg.get("decode") else None,
                                    keep=int(cfg.get("figure_scenes", 2)),
                                    families=list(getattr(source, "families", []) or []),
                                    keep_reliable=cfg.get("keep_reliable", 1.5))
    seconds = time.perf_counter() - started
    summary = summarize(records)
    by_family = summarize(records, by="family")
    ensemble = ""
    if restorer is not None and (restorer.self_ensemble or restorer.order_ensemble):
        views = (["4 mirror images"] if restorer.self_ensemble else []) + \
                ([f"{len(restorer.orderings)} frame orderings"] if restorer.order_ensemble else [])
        ensemble = ", model: mean over " + " x ".join(views)
    printed = {**summary, **{m: {"label": METHODS[m].label, "scenes": len(scenes), **values}
                             for m, values in (shown or {}).items() if m not in summary and m in METHODS}}
    print_summary(printed, f"{title}: {len(scenes)} scenes ({seconds:.0f} s){ensemble}", SUMMARY_COLUMNS)
    written = write_results(output_dir, records, summary, by_family, kept, methods, source)
    metrics, classic = {}, {}

    def route(method: str) -> dict:
        return classic if baseline_loggers is not None and not METHODS[method].restore else metrics

    for method, values in summary.items():
        for key, value in values.items():
            if isinstance(value, float):
                route(method)[f"test_pipeline/{method}/{key}"] = value
    for family, per_method in by_family.items():
        for method, values in per_method.items():
            for key in ("aae_ref12", "coverage_raw", "coverage_accurate", "depth_mae", "depth_ssim"):
                if key in values:
                    route(method)[f"test_pipeline/{method}/{family}/{key}"] = values[key]
    log_metrics(loggers, metrics)
    for path in written:
        log_artifact(loggers, path, "figures" if path.suffix == ".png" else "results" if path.suffix != ".ply" else "point_clouds")
    if baseline_loggers:
        log_metrics(baseline_loggers, classic)
        for path in written:
            if path.suffix in (".csv", ".json", ".md"):
                log_artifact(baseline_loggers, path, "results")
    return records


def write_results(output_dir: Path, records, summary, by_family, kept, methods, source) -> list[Path]:
    """results.csv (per scene), summary.json, results.md and the figures, under ``output_dir/test``."""
    from src.utils.atomic import atomic_write_text
    from src.utils.figures import aae_heatmap, phase_error_figure

    out = output_dir / "test"
    out.mkdir(parents=True, exist_ok=True)
    written = [atomic_write_text(out / "results.csv", records_csv(records)),
               atomic_write_text(out / "summary.json", json.dumps({"methods": summary, "families": by_family}, indent=1, default=str))]
    header, rows = summary_rows(summary, SUMMARY_COLUMNS)
    md = markdown_table(header, rows)
    for family, per_method in by_family.items():
        h, r = summary_rows(per_method, SUMMARY_COLUMNS)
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
