"""Decode restored fringes and update every restoration metric: one object for validation, test and eval scripts."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from torch import nn

from src.models.decoding import decode_restored, phase_to_depth, reference_phase
from src.models.metrics import Coverage, DepthMAE, DepthSSIM, FringePSNR, FringeSSIM, PhaseAAE
from src.structured_light.decode_options import DecodeOptions


class RestorationEvaluator(nn.Module):
    """Metrics of one method (restored fringes, or the raw capture as the no-network baseline).

    ``update(frames (B, N, H, W), batch, references)`` with ``references =
    evaluator.references(batch)`` (decoded once per batch, shared by several
    evaluators) updates:

    - ``fringe_psnr``, ``fringe_ssim`` against ``<target_source>/<sequence>``, all pixels;
      ``fringe_psnr_npr`` on the ``npr`` pixels only (what the network is for);
    - ``aae_truth`` (rad, vs ``truth/phase``) and ``aae_ref12`` (vs the decoded
      ``<reference_source>/<reference_sequence>``), eq. 16, over the foreground ``truth/mask``;
    - ``coverage_raw`` / ``coverage_accurate`` (eq. 17, reference points = truth
      phase on the mask, else the 12-step reference);
    - ``depth_mae`` (mm) and ``depth_ssim`` vs ``truth/depth`` when ``rig`` is set and
      the maps are the camera's size or the batch has ``crop/origin (B, 2)``;
    - ``aae_truth_matte_gray``, ``aae_ref12_matte_gray``, ``coverage_matte_gray_*``: the
      same phase metrics with the frames unwrapped by the matte twin's Gray code
      (``<matte_gray_source>/gray``, when the batch has it). The capture's own Gray code
      can be wrong inside highlights (Gray image and inverse both clipped), which puts
      multi-period errors on restored NPR pixels that no fringe restoration can fix;
      these isolate the restoration. Measured on 8 digital-twin scenes, the matte ps3
      frames as a "perfect restoration": aae_truth 0.165 rad with the shiny Gray code,
      0.021 with the matte one (coverage_accurate 0.987 vs 0.990).

    ``compute()`` returns only the metrics that received data.
    """

    def __init__(
        self,
        period: float,
        sequence: str = "ps3",
        gray_source: str = "shiny",
        target_source: str = "diffuse",
        reference_sequence: str | None = "ps12",
        reference_source: str = "diffuse",
        coverage_tolerance: float = 0.1,
        axis: str = "x",
        decode: DecodeOptions | Mapping | None = None,
        matte_gray_source: str | None = "diffuse",
    ) -> None:
        super().__init__()
        self.period, self.sequence = float(period), sequence
        self.gray_source, self.target_source = gray_source, target_source
        self.reference_sequence, self.reference_source = reference_sequence, reference_source
        self.axis = axis
        self.decode = DecodeOptions.from_config(decode)
        self.rig = None
        self.fringe_psnr = FringePSNR()
        self.fringe_psnr_npr = FringePSNR()
        self.fringe_ssim = FringeSSIM()
        self.aae_truth = PhaseAAE()
        self.aae_ref12 = PhaseAAE()
        self.coverage = Coverage(coverage_tolerance)
        self.depth_mae = DepthMAE()
        self.depth_ssim = DepthSSIM()
        self.matte_gray_source = matte_gray_source if matte_gray_source != gray_source else None
        self.aae_truth_matte_gray = PhaseAAE()
        self.aae_ref12_matte_gray = PhaseAAE()
        self.coverage_matte_gray = Coverage(coverage_tolerance)

    def references(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Reference maps of a batch, ``(B, H, W)`` each: ``truth`` phase, ``ref12`` phase, ``mask``, ``depth``."""
        refs: dict[str, torch.Tensor] = {}
        for name, key in (("truth", "truth/phase"), ("mask", "truth/mask"), ("depth", "truth/depth")):
            if key in batch:
                refs[name] = batch[key]
        if self.reference_sequence is not None:
            ref = reference_phase(
                batch, period=self.period, sequence=self.reference_sequence, source=self.reference_source, options=self.decode
            )
            if ref is not None:
                refs["ref12"] = ref
        return refs

    def decode_phase(self, frames: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``frames (B, N, H, W)`` -> their absolute phase ``(B, H, W)``, decoded as ``update`` decodes them
        (this evaluator's Gray code source and decode rule), without refinement or metrics."""
        return decode_restored(frames.detach().float(), batch, period=self.period, source=self.gray_source,
                               options=self.decode).phase

    def update(self, frames: torch.Tensor, batch: Mapping[str, torch.Tensor], references: Mapping[str, torch.Tensor] | None = None,
               refine: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
        """Update from restored ``frames (B, N, H, W)``; returns their decoded phase ``(B, H, W)``.

        ``refine``: ``(B, H, W) -> (B, H, W)`` applied to the decoded absolute phase before any metric (e.g.
        ``do_no_harm.refine_kept_phase`` per image, as ``reconstruct``'s default phase refinement)."""
        refine = refine or (lambda phase: phase)
        refs = self.references(batch) if references is None else references
        frames = frames.detach().float()
        target = batch.get(f"{self.target_source}/{self.sequence}")
        if target is not None:
            target = target.float()
            self.fringe_psnr.update(frames, target)
            self.fringe_ssim.update(frames, target)
            if "npr" in batch and batch["npr"].any():
                self.fringe_psnr_npr.update(frames, target, batch["npr"].bool())
        phase = refine(self.decode_phase(frames, batch))
        mask = refs.get("mask")
        self._update_phase(phase, refs, mask, self.aae_truth, self.aae_ref12, self.coverage)
        if self.matte_gray_source is not None and f"{self.matte_gray_source}/gray" in batch:
            matte = refine(decode_restored(frames, batch, period=self.period, source=self.matte_gray_source, options=self.decode).phase)
            self._update_phase(matte, refs, mask, self.aae_truth_matte_gray, self.aae_ref12_matte_gray, self.coverage_matte_gray)
        if self.rig is not None and "depth" in refs:
            origin = batch.get("crop/origin")
            full = tuple(self.rig.camera.size) == (phase.shape[-1], phase.shape[-2])
            if origin is not None or full:
                scale = batch.get("truth/period_scale")  # a widened twin's scenes project period x scale
                period = self.period if scale is None else self.period * scale.reshape(-1).double()
                depth = phase_to_depth(phase, self.rig, period=period, axis=self.axis, origin=origin)
                self.depth_mae.update(depth, refs["depth"], mask)
                self.depth_ssim.update(depth, refs["depth"], mask)
        return phase

    @staticmethod
    def _update_phase(phase, refs, mask, aae_truth: PhaseAAE, aae_ref12: PhaseAAE, coverage: Coverage) -> None:
        if "truth" in refs:
            aae_truth.update(phase, refs["truth"], mask)
            coverage.update(phase, refs["truth"], mask)
        if "ref12" in refs:
            aae_ref12.update(phase, refs["ref12"], mask)
            if "truth" not in refs:
                coverage.update(phase, refs["ref12"], mask)

    def compute(self) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        for name, metric in self.named_children():
            if not metric.update_called:
                continue
            value = metric.compute()
            if isinstance(value, dict):
                out.update({f"{name}_{key}": v for key, v in value.items()})
            else:
                out[name] = value
        return out

    def reset(self) -> None:
        for metric in self.children():
            metric.reset()
