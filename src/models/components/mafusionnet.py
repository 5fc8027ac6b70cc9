"""MA-FusionNet fringe restoration network (paper section 3.2), with the ablation switches.

Layout (input padded to a multiple of 32, output cropped back)::

    fringe (B, C, H, W) --E_s--> (B, stem, H, W) --+  (E_s output = skip 0, full resolution)
    phase  (B, 1, H, W) --E_phi-> (B, pw, H, W) ---+ concat = F
    stage 1  H/2   modulated deformable conv, stride 2 (use_dc=false: plain conv)
    stage 2  H/4   stride-2 conv + RAMA blocks      (use_rama=false: residual conv blocks)
    stage 3  H/8   "
    stage 4  H/16  "
    stage 5  H/32  "
    decoder  coarse to fine: 1x1 reduce, bilinear x2, reflection-gated skip, conv; 5 levels back to H
    output   clamp(base + delta) in [0, 1], base = input where valid, 0.5 where saturated

Phase input (paper 3.2.1: training only): ``phase_input="train_only"`` runs
E_phi in training and drops it per sample with probability ``phase_dropout``
(modality dropout: the phase features become zeros), and in eval mode never
uses a phase, so the net that is validated and deployed is the fringe-only
net; ``"always"`` needs the phase in train and eval; ``"never"`` builds no
E_phi at all. The phase is encoded as ``(valid, cos, sin, Phi / phase_scale)``
with zeros where it is NaN.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from src.models.components.blocks import ConvBlock, ConvBNAct, RestorationOutput, check_fringe, pad_to_multiple
from src.models.components.deform import DeformableConv2d
from src.models.components.fringe_space import normalised_channels
from src.models.components.rama import RAMABlock
from src.models.components.reflection import REFLECTION_CHANNELS, ReflectionGate, pool_reflection, reflection_map

PHASE_INPUTS = ("train_only", "always", "never")
PHASE_ENCODING_CHANNELS = 4


def encode_phase(phase: torch.Tensor, scale: float) -> torch.Tensor:
    """``(B, 1, H, W)`` absolute phase, NaN where invalid -> ``(B, 4, H, W)`` = (valid, cos, sin, Phi/scale)."""
    valid = torch.isfinite(phase)
    value = torch.where(valid, phase, torch.zeros_like(phase))
    valid_f = valid.to(phase.dtype)
    return torch.cat((valid_f, valid_f * torch.cos(value), valid_f * torch.sin(value), value / scale), dim=1)


class DecoderLevel(nn.Module):
    """One coarse-to-fine step: ``(B, Cin, h, w)`` + skip ``(B, Cs, 2h, 2w)`` -> ``(B, Cout, 2h, 2w)``."""

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int, depth: int = 1, reflection_aware: bool = True) -> None:
        super().__init__()
        self.reduce = ConvBNAct(in_channels, out_channels, 1)
        self.gate = ReflectionGate(skip_channels, out_channels) if reflection_aware else None
        extra = REFLECTION_CHANNELS if reflection_aware else 0
        convs = [ConvBNAct(out_channels + skip_channels + extra, out_channels)]
        convs += [ConvBNAct(out_channels, out_channels) for _ in range(depth - 1)]
        self.convs = nn.Sequential(*convs)

    def forward(self, x: torch.Tensor, skip: torch.Tensor, reflection: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(self.reduce(x), size=skip.shape[-2:], mode="bilinear", align_corners=False)
        if self.gate is None:
            return self.convs(torch.cat((up, skip), dim=1))
        cell = pool_reflection(reflection, skip.shape[-2:])
        return self.convs(torch.cat((up, self.gate(skip, up, cell), cell), dim=1))


def _stage_blocks(width: int, depth: int, heads: int, sr_ratio: int, mlp_ratio: float, reduction: int, rama: bool) -> list[nn.Module]:
    if rama:
        return [RAMABlock(width, heads, sr_ratio, mlp_ratio, reduction) for _ in range(depth)]
    return [ConvBlock(width) for _ in range(depth)]


class MAFusionNet(nn.Module):
    """Multi-attention fusion network: ``forward(fringe (B, C, H, W), phase=None (B, 1, H, W)) -> (B, C, H, W)`` in [0, 1].

    Args:
        channels: frames restored per call: 1 (the paper, one frame at a time) or N (a whole N-step stack).
        stem_width: channels of the fringe encoder E_s at full resolution.
        phase_width: channels of the phase encoder E_phi (unused with ``phase_input="never"``).
        widths: channels of encoder stages 1-5.
        depths, heads, sr_ratios: RAMA blocks, attention heads and SRA reduction of stages 2-5.
        mlp_ratio: transformer MLP expansion; reduction: CAM MLP reduction.
        decoder_depth: 3x3 convs per decoder level.
        use_dc: deformable conv in stage 1 (false: plain conv, no DeformConv2d in the model).
        use_rama: RAMA blocks in stages 2-5 (false: residual conv blocks, no attention at all).
        rama_stages: which of stages 2-5 get RAMA when ``use_rama`` (the rest conv blocks); None = all.
        reflection_aware: reflection-gated skips (false: plain concatenated skips).
        phase_input: ``train_only | always | never`` (see module docstring); phase_dropout: drop probability
            of the phase branch per sample in training (train_only); phase_scale: divisor of Phi.
        output: ``residual`` (input + correction, see ``RestorationOutput``), ``sigmoid`` or
            ``fringe`` (ideal fringes, a whole N-step stack per call; ``components.fringe_space``).
        confidence_floor: ``fringe`` output only: in eval mode, restored pixels whose
            amplitude is below this share of the ideal one make no point.
        kernel_size: ``fringe`` output only: K > 0 filters the capture's phase with a K x K kernel per
            pixel predicted by the net before the correction (``RestorationOutput``); 0 = off (the paper).
            ``kernel_identity_logit``: the centre logit the kernels start from (6: 94 % of a 5x5 on the centre).
            ``kernel_compensation``: the neighbours' phase is first rotated by the local phase ramp (estimated
            from the capture, ``fringe_space.compensate_phase_ramp``), so the kernel can average across the fringes too.
        normalised_input: also feed E_s the capture's amplitude-normalised fringes and
            its log modulation (``fringe_space.normalised_channels``), so a fringe of a few
            grey levels in the dark looks like a bright one (needs ``channels >= 3``).
        saturation_level, dark_level: input levels counted as saturated / underexposed.
        dc_impl: deformable-conv kernel, ``auto | torchvision | grid`` (see ``deform.py``).
    """

    def __init__(
        self,
        channels: int = 1,
        stem_width: int = 16,
        phase_width: int = 8,
        widths: Sequence[int] = (32, 64, 128, 256, 320),
        depths: Sequence[int] = (1, 1, 2, 1),
        heads: Sequence[int] = (1, 2, 4, 8),
        sr_ratios: Sequence[int] = (8, 4, 2, 1),
        mlp_ratio: float = 4.0,
        reduction: int = 4,
        decoder_depth: int = 1,
        use_dc: bool = True,
        use_rama: bool = True,
        rama_stages: Sequence[int] | None = None,
        reflection_aware: bool = True,
        phase_input: str = "train_only",
        phase_dropout: float = 0.5,
        phase_scale: float = 2 * math.pi * 32,
        output: str = "residual",
        saturation_level: float = 254.0 / 255.0,
        dark_level: float = 4.0 / 255.0,
        dc_impl: str = "auto",
        confidence_floor: float = 0.0,
        normalised_input: bool = False,
        kernel_size: int = 0,
        kernel_identity_logit: float = 6.0,
        kernel_compensation: bool = False,
    ) -> None:
        super().__init__()
        widths, depths, heads, sr_ratios = list(widths), list(depths), list(heads), list(sr_ratios)
        if len(widths) != 5:
            raise ValueError(f"MAFusionNet: widths needs 5 entries (stages 1-5), got {widths}")
        for name, values in (("depths", depths), ("heads", heads), ("sr_ratios", sr_ratios)):
            if len(values) != 4:
                raise ValueError(f"MAFusionNet: {name} needs 4 entries (stages 2-5), got {values}")
        if phase_input not in PHASE_INPUTS:
            raise ValueError(f"MAFusionNet: phase_input must be one of {PHASE_INPUTS}, got {phase_input!r}")
        if not 0.0 <= phase_dropout < 1.0:
            raise ValueError(f"MAFusionNet: phase_dropout must be in [0, 1), got {phase_dropout}")
        rama_stages = [2, 3, 4, 5] if rama_stages is None else list(rama_stages)
        if not set(rama_stages) <= {2, 3, 4, 5}:
            raise ValueError(f"MAFusionNet: rama_stages must be a subset of [2, 3, 4, 5], got {rama_stages}")
        self.channels, self.phase_input = channels, phase_input
        self.phase_dropout, self.phase_scale = phase_dropout, phase_scale
        self.saturation_level, self.dark_level = saturation_level, dark_level
        self.use_dc, self.use_rama = use_dc, use_rama
        # Every stage halves the size and SRA needs at least sr_ratio tokens a side.
        self.multiple = max([32] + [2 ** (k + 2) * sr for k, sr in enumerate(sr_ratios)])

        if normalised_input and channels < 3:
            raise ValueError(f"MAFusionNet: normalised_input needs a whole N-step stack per call (channels >= 3), got {channels}")
        self.normalised_input = bool(normalised_input)
        self.fringe_encoder = ConvBNAct(2 * channels + 1 if normalised_input else channels, stem_width)
        self.phase_width = phase_width if phase_input != "never" else 0
        self.phase_encoder = ConvBNAct(PHASE_ENCODING_CHANNELS, phase_width) if phase_input != "never" else None
        fused = stem_width + self.phase_width
        if use_dc:
            stage1 = nn.Sequential(
                DeformableConv2d(fused, widths[0], stride=2, bias=False, impl=dc_impl), nn.BatchNorm2d(widths[0]), nn.ReLU(inplace=True)
            )
        else:
            stage1 = ConvBNAct(fused, widths[0], stride=2)
        stages = [stage1]
        for index in range(4):
            stage_number = index + 2
            rama = use_rama and stage_number in rama_stages
            blocks = _stage_blocks(widths[index + 1], depths[index], heads[index], sr_ratios[index], mlp_ratio, reduction, rama)
            stages.append(nn.Sequential(ConvBNAct(widths[index], widths[index + 1], stride=2), *blocks))
        self.stages = nn.ModuleList(stages)

        # Skip 0 is E_s alone: at inference the phase features are zeros, so carrying them is wasted work.
        skip_widths = [stem_width] + widths[:-1]
        out_widths = [stem_width] + widths[:-1]
        self.decoder = nn.ModuleList()
        current = widths[-1]
        for level in reversed(range(5)):
            self.decoder.append(DecoderLevel(current, skip_widths[level], out_widths[level], decoder_depth, reflection_aware))
            current = out_widths[level]
        self.output = RestorationOutput(stem_width, channels, output, saturation_level, confidence_floor=confidence_floor,
                                        kernel_size=kernel_size, identity_logit=kernel_identity_logit,
                                        compensation=kernel_compensation)

    def _phase_features(self, phase: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor | None:
        """Phase branch features ``(B, pw, H, W)`` (padded like ``like``), zeros when unused; None for ``never``."""
        if self.phase_encoder is None:
            return None
        batch, _, height, width = like.shape
        use = self.phase_input == "always" or (self.phase_input == "train_only" and self.training)
        if use and phase is None and self.phase_input == "always":
            raise ValueError("MAFusionNet: phase_input='always' needs the decoded phase (B, 1, H, W); got None")
        if not use or phase is None:
            return like.new_zeros(batch, self.phase_width, height, width)
        if phase.ndim != 4 or phase.shape[0] != batch or phase.shape[1] != 1:
            raise ValueError(f"MAFusionNet: phase must be (B={batch}, 1, H, W), got {tuple(phase.shape)}")
        encoded, _ = pad_to_multiple(encode_phase(phase.to(like.dtype), self.phase_scale), self.multiple)
        if encoded.shape[-2:] != like.shape[-2:]:
            raise ValueError(f"MAFusionNet: phase size {tuple(phase.shape[-2:])} differs from the fringe's")
        features = self.phase_encoder(encoded)
        if self.phase_input == "train_only" and self.training and self.phase_dropout > 0:
            keep = (torch.rand(batch, 1, 1, 1, device=like.device) >= self.phase_dropout).to(like.dtype)
            features = features * keep
        return features

    def forward(self, fringe: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        check_fringe("MAFusionNet", fringe, self.channels)
        x, (height, width) = pad_to_multiple(fringe, self.multiple)
        fringe_features = self.fringe_encoder(torch.cat((x, normalised_channels(x)), dim=1) if self.normalised_input else x)
        features = fringe_features
        phase_features = self._phase_features(phase, x)
        if phase_features is not None:
            features = torch.cat((fringe_features, phase_features), dim=1)
        reflection = reflection_map(x, self.saturation_level, self.dark_level)
        skips = [fringe_features]
        for stage in self.stages:
            skips.append(stage(features if len(skips) == 1 else skips[-1]))
        y = skips.pop()
        for decoder_level in self.decoder:
            y = decoder_level(y, skips.pop(), reflection)
        return self.output(y, x)[..., :height, :width]
