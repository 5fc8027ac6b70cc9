"""Mask-guided adaptive fringe fusion (MGAF), paper section 3.1.

Pure tensor operations on sample dicts (keys as in docs/CONTRACTS.md):

1. ``foreground_mask`` M (ground truth, intensity threshold, or a segmenter's
   prediction computed beforehand) and ``nonphase_regions`` R_t inside M from
   intensity statistics: saturation, low modulation, underexposure.
2. ``select_reference``: the reference I_r whose valid-fringe region overlaps
   R_t most (same scene at another exposure or pose first, other scenes next);
   ``centroid`` C_t of R_t; a window around C_t ``margin`` larger than R_t.
3. a centre crop of that window to the size of R_t's window (it may slide
   inside the margin when ``jitter`` is on: "adaptive" alignment).
4. ``fuse``: I_f = R_r on R_t and I_t elsewhere, applied with the *same*
   mapping to every spatial tensor (input frames, target frames, phase,
   depth, masks), so input and supervision stay consistent.

Steps 2-4 amount to ``I_f(p) = I_r(p + delta)`` for ``p`` in R_t with
``|delta| <= margin * window``; ``fuse`` implements exactly that with one
gather, and ``delta = 0`` unless jitter is on (geometric alignment at C_t).
"""
from __future__ import annotations

import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from src.data.transforms import Sample, spatial_keys
from src.structured_light.decode import phase_usable


@dataclass(frozen=True)
class NPRThresholds:
    """Intensity statistics that mark a non-phase region (NPR).

    Attributes:
        saturation: a pixel with any frame at or above this level (0..1) is saturated.
        min_modulation: modulation below this, in grey levels of ``full_scale``
            (the paper's B = 1.5), carries no usable phase.
        underexposure: a pixel whose brightest frame stays below this (0..1) is underexposed.
        full_scale: grey levels of the camera (255 for 8 bit).
        dilate: grow R_t by this many pixels so blob rims (partly clipped
            fringes) are fused too.
    """

    saturation: float = 254.0 / 255.0
    min_modulation: float = 1.5
    underexposure: float = 8.0 / 255.0
    full_scale: float = 255.0
    dilate: int = 1


def foreground_mask(sample: Mapping[str, Tensor], source: str = "truth", frames_key: str = "shiny/ps3",
                    threshold: float = 0.05, key: str = "mgaf/mask") -> Tensor:
    """Foreground mask M ``(H, W)`` bool (paper eq. 3).

    Args:
        source: ``truth`` (``truth/mask``), ``threshold`` (mean intensity of
            ``frames_key`` above ``threshold``: the lit object against a dark
            background), or ``segmenter`` (a mask predicted beforehand and
            stored under ``key``, see ``src.models.segmenter_mask``).
    """
    if source == "truth":
        if "truth/mask" not in sample:
            raise KeyError("MGAF mask_source=truth needs 'truth/mask' in the sample: use mask_source=threshold or segmenter")
        return sample["truth/mask"].bool()
    if source == "threshold":
        return sample[frames_key].float().mean(-3) > threshold
    if source == "segmenter":
        if key not in sample:
            raise KeyError(f"MGAF mask_source=segmenter needs '{key}' (set augment.mask_checkpoint to a segmenter .ckpt)")
        return sample[key].bool()
    raise ValueError(f"unknown MGAF mask source {source!r}: expected truth, threshold or segmenter")


def _dilate(region: Tensor, radius: int) -> Tensor:
    if radius <= 0:
        return region
    k = 2 * radius + 1
    return F.max_pool2d(region[None, None].float(), k, stride=1, padding=radius)[0, 0] > 0


def nonphase_regions(frames: Tensor, mask: Tensor, thresholds: NPRThresholds = NPRThresholds()) -> Tensor:
    """NPRs R_t ``(H, W)`` bool: foreground pixels without usable phase.

    Args:
        frames: ``(N, H, W)`` captured phase-shift frames in [0, 1].
        mask: ``(H, W)`` foreground M.
    """
    bad = ~phase_usable(frames, thresholds.min_modulation, thresholds.saturation, thresholds.underexposure,
                        thresholds.full_scale)
    return _dilate(bad & mask, thresholds.dilate) & mask


def valid_fringe_region(frames: Tensor, mask: Tensor, thresholds: NPRThresholds = NPRThresholds()) -> Tensor:
    """Foreground pixels with usable fringes ``(H, W)`` bool (the donor area)."""
    return mask & ~nonphase_regions(frames, mask, NPRThresholds(**{**thresholds.__dict__, "dilate": 0}))


def centroid(region: Tensor) -> tuple[float, float]:
    """Centroid ``C_t = (y, x)`` of a non-empty ``(H, W)`` region (paper eq. 4)."""
    ys, xs = torch.nonzero(region, as_tuple=True)
    if ys.numel() == 0:
        raise ValueError("centroid of an empty region")
    return float(ys.float().mean()), float(xs.float().mean())


def window_around(region: Tensor, center: tuple[float, float]) -> tuple[int, int]:
    """Half sizes ``(hh, hw)`` of the smallest window centred on ``center``
    that contains the region: the "size of R_t" of paper eq. 5."""
    ys, xs = torch.nonzero(region, as_tuple=True)
    cy, cx = round(center[0]), round(center[1])
    return int(max(cy - ys.min(), ys.max() - cy)), int(max(cx - xs.min(), xs.max() - cx))


def reference_overlap(region: Tensor, valid: Tensor) -> Tensor:
    """Pixels of R_t ``(H, W)`` covered by each candidate's valid fringes ``(K, H, W)`` -> ``(K,)``."""
    return (valid & region[None]).flatten(1).sum(1)


def select_reference(region: Tensor, valid: Tensor, same_scene: Tensor, top_k: int = 4,
                     min_overlap: float = 0.5, rng: random.Random | None = None) -> int:
    """Index of the reference among ``K`` candidates.

    Same-scene candidates (another exposure or pose) win when one covers at
    least ``min_overlap`` of R_t; otherwise one of the ``top_k`` best
    other candidates by overlap is drawn, which keeps the fused set diverse
    instead of pasting the single best donor into every target.

    Args:
        region: ``(H, W)`` R_t. valid: ``(K, H, W)`` candidates' valid regions.
        same_scene: ``(K,)`` bool.
    """
    if valid.shape[0] == 0:
        raise ValueError("MGAF needs at least one reference candidate")
    overlap = reference_overlap(region, valid).float()
    area = float(region.sum())
    if bool(same_scene.any()):
        scores = torch.where(same_scene, overlap, torch.full_like(overlap, -1.0))
        best = int(scores.argmax())
        if scores[best] >= min_overlap * area:
            return best
    k = min(top_k, valid.shape[0])
    top = torch.topk(overlap, k).indices.tolist()
    return int((rng or random).choice(top))


def shift_image(image: Tensor, dy: int, dx: int) -> Tensor:
    """``out[..., y, x] = image[..., clamp(y + dy), clamp(x + dx)]``."""
    H, W = image.shape[-2:]
    ys = (torch.arange(H, device=image.device) + dy).clamp(0, H - 1)
    xs = (torch.arange(W, device=image.device) + dx).clamp(0, W - 1)
    return image.index_select(-2, ys).index_select(-1, xs)


def fuse(target: Mapping[str, Tensor], reference: Mapping[str, Tensor], region: Tensor,
         shift: tuple[int, int] = (0, 0)) -> Sample:
    """Paper eq. 6 on every spatial tensor: reference (shifted by ``shift``)
    on ``region``, target elsewhere. Keys only in the target are kept, with
    a warning-free pass through; non-spatial entries are the target's."""
    out = dict(target)
    for key in spatial_keys(target):
        if key not in reference:
            raise KeyError(f"MGAF reference lacks spatial key {key!r} that the target has; fuse needs both")
        ref = shift_image(reference[key], *shift).to(target[key].dtype)
        out[key] = torch.where(region, ref, target[key])
    return out


class MGAF:
    """MGAF as a training transform with probability ``p``.

    ``prepare`` indexes the donor pool (the training split, full images)
    once: masks, NPRs and valid-fringe regions; ``__call__`` fuses one
    sample with a donor from that pool.

    Args:
        p: probability that a sample is fused.
        frames_key: the captured frames whose statistics define R_t.
        mask_source: ``truth``, ``threshold`` or ``segmenter`` (see ``foreground_mask``).
        mask_threshold: intensity threshold for ``mask_source=threshold``.
        mask_checkpoint: segmenter ``.ckpt`` for ``mask_source=segmenter``
            (read by the DataModule, which stores the masks in the pool).
        thresholds: ``NPRThresholds`` fields.
        margin: how much larger than R_t's window the reference crop is (step 2).
        jitter: let the centre crop slide inside the margin (step 3).
        top_k, min_overlap: reference choice, see ``select_reference``.
        min_area: R_t smaller than this many pixels is left alone.
    """

    def __init__(self, p: float = 0.5, frames_key: str = "shiny/ps3", mask_source: str = "truth",
                 mask_threshold: float = 0.05, mask_checkpoint: str | None = None,
                 thresholds: Mapping[str, float] | None = None, margin: float = 0.1, jitter: bool = False,
                 top_k: int = 4, min_overlap: float = 0.5, min_area: int = 16) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"augment.mgaf.p={p} must be in [0, 1]")
        if mask_source not in ("truth", "threshold", "segmenter"):
            raise ValueError(f"augment.mgaf.mask_source={mask_source!r}: expected truth, threshold or segmenter")
        if mask_source == "segmenter" and not mask_checkpoint:
            raise ValueError("augment.mgaf.mask_source=segmenter needs augment.mgaf.mask_checkpoint=<segmenter .ckpt>")
        self.p, self.frames_key = p, frames_key
        self.mask_source, self.mask_threshold, self.mask_checkpoint = mask_source, mask_threshold, mask_checkpoint
        self.thresholds = NPRThresholds(**dict(thresholds or {}))
        self.margin, self.jitter, self.top_k, self.min_overlap, self.min_area = margin, jitter, top_k, min_overlap, min_area
        self.pool: Sequence[Mapping[str, Tensor]] = ()
        self.scene_ids: list = []
        self.regions: Tensor | None = None
        self.valid: Tensor | None = None

    def analyse(self, sample: Mapping[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """``(M, R_t, valid)`` of one full-size sample, each ``(H, W)`` bool."""
        frames = sample[self.frames_key].float()
        mask = foreground_mask(sample, self.mask_source, self.frames_key, self.mask_threshold)
        region = nonphase_regions(frames, mask, self.thresholds)
        return mask, region, valid_fringe_region(frames, mask, self.thresholds)

    def prepare(self, pool: Sequence[Mapping[str, Tensor]], scene_ids: Sequence | None = None) -> "MGAF":
        """Index the donor pool (full-size samples of one image size)."""
        if len(pool) < 2:
            raise ValueError(f"MGAF needs a donor pool of >= 2 samples, got {len(pool)}: generate more training scenes")
        analysed = [self.analyse(s) for s in pool]
        self.pool = pool
        self.scene_ids = list(scene_ids) if scene_ids is not None else list(range(len(pool)))
        self.regions = torch.stack([a[1] for a in analysed])
        self.valid = torch.stack([a[2] for a in analysed])
        return self

    def fuse_index(self, index: int, rng: random.Random | None = None) -> tuple[Sample, dict]:
        """Fuse pool sample ``index`` with a donor, always (no ``p`` draw).

        Returns the fused sample and ``info``: ``reference`` (pool index or
        None), ``region`` R_t ``(H, W)``, ``center``, ``shift``.
        """
        if self.regions is None or self.valid is None:
            raise RuntimeError("MGAF.prepare(pool) must run before fusing")
        rng = rng or random
        target = self.pool[index]
        region = self.regions[index]
        info: dict = {"reference": None, "region": region, "center": None, "shift": (0, 0)}
        if int(region.sum()) < self.min_area:
            return dict(target), info
        others = [j for j in range(len(self.pool)) if j != index]
        same = torch.tensor([self.scene_ids[j] == self.scene_ids[index] for j in others])
        choice = others[select_reference(region, self.valid[others], same, self.top_k, self.min_overlap, rng)]
        center = centroid(region)
        hh, hw = window_around(region, center)
        shift = (0, 0)
        if self.jitter:
            my, mx = math.ceil(self.margin * (2 * hh + 1) / 2), math.ceil(self.margin * (2 * hw + 1) / 2)
            shift = (rng.randint(-my, my), rng.randint(-mx, mx))
        info.update(reference=choice, center=center, shift=shift)
        return fuse(target, self.pool[choice], region, shift), info

    def __call__(self, index: int, rng: random.Random | None = None) -> Sample:
        """Pool sample ``index``, fused with probability ``p``."""
        rng = rng or random
        if rng.random() >= self.p:
            return dict(self.pool[index])
        return self.fuse_index(index, rng)[0]
