"""Whole-pipeline evaluation on full test scenes: restore (or not), decode,
phase, depth, metrics; the same code for the network and every classic
baseline, so the numbers of the results table are comparable.

Methods (``METHODS``): ``model`` (restore the shiny ``ps3`` frames with a
checkpoint, then decode with the shiny Gray code), ``ps3``/``ps4``/``ps12``
(classic N-step on the shiny capture), ``ps12_sat`` (saturation-aware
least squares on the unsaturated frames of the 12-step capture) and ``me``
(multi-exposure: per pixel the brightest unsaturated exposure of the 4-step
bracket), and ``model_npr``: the network's frames only on the capture's
non-phase regions (saturated, low-modulation, underexposed pixels, found
from the intensities as in MGAF step 1 over the whole image), the captured
frames elsewhere, so no valid measurement is replaced by a prediction;
``model_fit`` / ``ps3_fit``: ``model`` / ``ps3`` with ``reconstruct``'s default phase
refinement of the capture's own dim pixels (``src.structured_light.phase_refine``):
``model_fit`` is what ``reconstruct`` gives by default. Metrics per scene from ``src.models.evaluation.RestorationEvaluator``:
``aae_ref12`` (paper eq. 16 against the matte 12-step reference, rad),
``aae_truth``, ``coverage_raw`` / ``coverage_accurate`` (eq. 17; accurate =
within 0.1 rad), ``depth_mae`` (mm), ``depth_ssim``, fringe PSNR/SSIM.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor
from torchmetrics import Metric

from src.data.mgaf import nonphase_regions
from src.models.do_no_harm import keep_reliable as keep_reliable_frames
from src.models.do_no_harm import kept_modulation, refine_kept_phase
from src.models.evaluation import RestorationEvaluator
from src.structured_light.decode_options import DecodeOptions
from src.structured_light.phase_refine import PhaseRefineOptions


@dataclass(frozen=True)
class Method:
    """How one method turns a scene into phase-shift frames to decode."""

    key: str
    label: str
    sequence: str
    restore: bool = False
    saturation_aware: bool = False
    multi_exposure: bool = False
    npr_only: bool = False  # keep the capture where it is valid, restored frames on the NPRs only
    every_pixel: bool = False  # the net's output on every pixel (no do-no-harm merge)
    refine: bool = False  # reconstruct's default phase refinement of the capture's own dim pixels (conf/refine/)


METHODS: dict[str, Method] = {
    "model_fit": Method("model_fit", "MA-FusionNet (3-step) + phase refinement", "ps3", restore=True, refine=True),
    "model": Method("model", "MA-FusionNet (3-step)", "ps3", restore=True),
    "model_raw": Method("model_raw", "MA-FusionNet, every pixel", "ps3", restore=True, every_pixel=True),
    "model_npr": Method("model_npr", "MA-FusionNet on NPRs", "ps3", restore=True, npr_only=True),
    "ps3": Method("ps3", "3-step", "ps3"),
    "ps3_fit": Method("ps3_fit", "3-step + phase refinement", "ps3", refine=True),
    "ps4": Method("ps4", "4-step", "ps4"),
    "ps12": Method("ps12", "12-step", "ps12"),
    "ps12_sat": Method("ps12_sat", "12-step sat.-aware", "ps12", saturation_aware=True),
    "me": Method("me", "multi-exposure 4-step", "ps4", multi_exposure=True),
}

# What the tables show: (record key, column title, scale, format).
SUMMARY_COLUMNS = (
    ("aae_ref12", "AAE (rad)", 1.0, "{:.4f}"),
    ("coverage_raw", "coverage (%)", 100.0, "{:.1f}"),
    ("coverage_accurate", "accurate cov. (%)", 100.0, "{:.1f}"),
    ("depth_mae", "depth MAE (mm)", 1.0, "{:.4f}"),
    ("depth_ssim", "depth SSIM", 1.0, "{:.4f}"),
)


def resolve_methods(names: Sequence[str], restore: Callable | None) -> list[Method]:
    """``Method``s by key; ``model`` needs a restorer."""
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"eval.methods: unknown {unknown}; choose from {sorted(METHODS)}")
    methods = [METHODS[n] for n in names]
    if any(m.restore for m in methods) and restore is None:
        raise ValueError("eval.methods has a network method (model, model_npr) but no checkpoint was given: "
                         "pass ckpt_path=<.ckpt> or drop them")
    return methods


def exposure_fused(sample: Mapping[str, Tensor], sequence: str, level: float = 254.0 / 255.0) -> dict[str, Tensor]:
    """The shiny capture fused over its exposure bracket (ME baseline), ``shiny/*`` keys.

    The main capture counts as exposure time 1.0. Only images that exist at
    every exposure are fused (phase-shift frames and Gray code); the others
    are dropped so each pixel's Gray thresholds come from its own exposure.
    """
    from src.structured_light.exposure import select_exposure

    key = f"bracket/{sequence}"
    if key not in sample or "bracket/times" not in sample:
        raise KeyError(f"multi-exposure baseline needs '{key}' and 'bracket/times' in the test scenes")
    times = [1.0] + [float(t) for t in sample["bracket/times"]]
    out = {k: v for k, v in sample.items() if not k.startswith("shiny/")}
    stacks = {}
    for name in (sequence, "gray", "gray_inverse", "complementary", "white", "black"):
        if f"shiny/{name}" in sample and f"bracket/{name}" in sample:
            stacks[name] = torch.cat([sample[f"shiny/{name}"][None], sample[f"bracket/{name}"]])
    if "gray" not in stacks:
        raise KeyError("multi-exposure baseline needs 'bracket/gray' next to the bracket's phase-shift frames")
    chosen = select_exposure(stacks[sequence], times, level)
    for name, stack in stacks.items():
        index = chosen.expand(stack.shape[1:])[None]
        out[f"shiny/{name}"] = torch.gather(stack, 0, index)[0]
    return out


def _batched(sample: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {k: v[None] for k, v in sample.items() if isinstance(v, Tensor)}


@dataclass
class SceneOutput:
    """Maps kept for figures: ``phase (H, W)`` per method, the ``reference``
    phase, and for the model its ``inputs``, ``restored`` and ``target`` frames ``(N, H, W)``."""

    phase: dict[str, Tensor]
    reference: Tensor | None
    restored: Tensor | None = None
    inputs: Tensor | None = None
    target: Tensor | None = None


def evaluate_scenes(scenes: Sequence[Mapping[str, Tensor]], methods: Sequence[Method], *, period: float,
                    rig=None, restore: Callable[[Tensor], Tensor] | None = None,
                    decode: DecodeOptions | Mapping | None = None, keep: int = 2,
                    families: Sequence[str] | None = None,
                    keep_reliable: float | None = None,
                    refine: PhaseRefineOptions | None = PhaseRefineOptions()) -> tuple[list[dict], list[SceneOutput]]:
    """Per-scene, per-method metrics on full-size scenes.

    Args:
        scenes: full-size samples with every key (``datamodule.test_scenes()``).
        restore: ``(N, H, W) -> (N, H, W)`` restored frames (``model`` method), the net's output on
            every pixel; ``keep_reliable`` (grey levels, None: off) then puts the captured frames back on
            the pixels classic decoding serves (``src.models.do_no_harm.keep_reliable``, as
            ``FringeRestorer`` does) for every restoring method but ``model_raw``.
        decode: the decode rules of every method (``DecodeOptions`` or a ``conf/decode/``
            mapping); ``saturated`` says which decoded pixels make a point: ``keep`` (the
            paper, eq. 16-17: B >= min_modulation, so a saturated pixel with enough
            modulation makes a point, right or wrong) or ``drop`` (also drop pixels with a
            clipped frame). The saturation-aware method always fits the unclipped frames.
            None: ``saturated: keep`` with the other defaults.
        keep: how many scenes keep their maps for figures.
        refine: the phase refinement of the ``*_fit`` methods (``reconstruct``'s default,
            conf/refine/local_fit.yaml); ``None``: those methods decode like their plain twins.

    Returns:
        records: one dict per (scene, method): ``method``, ``label``,
        ``scene``, ``family`` and each metric as a float; and the kept maps.
    """
    records: list[dict] = []
    kept: list[SceneOutput] = []
    evaluators: dict[str, RestorationEvaluator] = {}
    options = DecodeOptions(saturated="keep") if decode is None else DecodeOptions.from_config(decode, "evaluate.decode")
    if options.saturated == "fit":
        raise ValueError("evaluate.decode.saturated: expected keep or drop (the ps12_sat method is the saturation-aware fit)")
    for m in methods:
        method_options = options.replace(saturated="fit") if m.saturation_aware else options
        evaluators[m.key] = RestorationEvaluator(period, sequence=m.sequence, decode=method_options)
        evaluators[m.key].rig = rig
        for metric in evaluators[m.key].modules():
            if isinstance(metric, Metric):
                # Per-scene values of this process's scenes: under DDP only rank 0
                # evaluates, so a cross-rank sync would wait for ranks that never come.
                metric.sync_on_compute = metric._to_sync = False
    for position, sample in enumerate(scenes):
        batch = _batched(sample)
        refs = evaluators[methods[0].key].references(batch)
        reference = refs.get("ref12", refs.get("truth"))
        out = SceneOutput({}, reference[0] if reference is not None else None)
        family_id = int(sample["family"]) if "family" in sample else -1
        restored_cache: dict[str, Tensor] = {}  # one network pass per scene, shared by model and model_npr
        for m in methods:
            evaluator = evaluators[m.key]
            evaluator.reset()
            source = exposure_fused(sample, m.sequence) if m.multi_exposure else sample
            frames = source[f"shiny/{m.sequence}"].float()
            if m.restore:
                captured = frames
                frames = restored_cache.get(m.sequence)
                if frames is None:
                    frames = restored_cache[m.sequence] = restore(captured)
                if keep_reliable is not None and not m.every_pixel:
                    frames = keep_reliable_frames(captured, frames, keep_reliable)
                if m.npr_only:
                    npr = nonphase_regions(captured, torch.ones(captured.shape[-2:], dtype=torch.bool))
                    frames = torch.where(npr, frames, captured)
                elif not m.every_pixel:  # the figures show what the default (model) row decodes
                    out.inputs, out.restored, out.target = captured, frames, source.get(f"diffuse/{m.sequence}")
            batch_m = _batched(source)
            if not m.restore:
                # Fringe PSNR/SSIM of an unrestored capture is not in the tables and
                # costs more than the decoding: leave the target out.
                batch_m.pop(f"diffuse/{m.sequence}", None)
            hook = None
            floor = kept_modulation(options.min_modulation, m.restore, keep_reliable) if m.refine else None
            if floor is not None and refine is not None:  # only a phase that is the capture's own is refined
                captured = source[f"shiny/{m.sequence}"].float()
                # the agreement rule's second estimate: the phase of the net's own output
                model_phase = (evaluator.decode_phase(restored_cache[m.sequence][None], batch_m)[0]
                               if m.restore and refine.agree_gap is not None else None)
                hook = lambda phase, c=captured, f=floor, lv=options.level_for(1.0), q=model_phase: torch.stack(  # noqa: E731
                    [refine_kept_phase(p, c, f, refine, lv, options.full_scale, q).phase for p in phase])
            phase = evaluator.update(frames[None], batch_m, refs, refine=hook)
            values = {k: float(v) for k, v in evaluator.compute().items()}
            records.append({"method": m.key, "label": m.label, "scene": int(sample.get("index", torch.tensor(position))),
                            "family": families[family_id] if families and family_id >= 0 else str(family_id), **values})
            out.phase[m.key] = phase[0]
        if position < keep:
            kept.append(out)
    return records, kept


def _mean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return sum(finite) / len(finite) if finite else math.nan


def _std(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    if len(finite) < 2:
        return math.nan
    mu = sum(finite) / len(finite)
    return math.sqrt(sum((v - mu) ** 2 for v in finite) / (len(finite) - 1))


def summarize(records: Sequence[Mapping], by: str | None = None) -> dict:
    """Mean (and std) of each metric over scenes: ``{method: {metric: mean,
    metric + "_std": std}}``, or ``{group: {method: ...}}`` with ``by="family"``."""
    if by is not None:
        groups = sorted({r[by] for r in records})
        return {g: summarize([r for r in records if r[by] == g]) for g in groups}
    out: dict[str, dict[str, float]] = {}
    for method in dict.fromkeys(r["method"] for r in records):
        rows = [r for r in records if r["method"] == method]
        metrics = [k for k in rows[0] if k not in ("method", "label", "scene", "family")]
        out[method] = {"label": rows[0]["label"], "scenes": len(rows)}
        for k in metrics:
            values = [float(r.get(k, math.nan)) for r in rows]
            out[method][k] = _mean(values)
            out[method][k + "_std"] = _std(values)
    return out


def records_csv(records: Sequence[Mapping]) -> str:
    """Per-scene records as CSV text (RFC 4180: a label with a comma is quoted)."""
    from src.utils.tables import csv_text

    columns = list(dict.fromkeys(k for r in records for k in r))
    return csv_text(columns, [[r.get(c, "") for c in columns] for r in records])
