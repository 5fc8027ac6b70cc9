"""Restore captured phase-shift frames with a trained restoration checkpoint.

``FringeRestorer`` is the deployment face of a restoration model: it loads a
Lightning checkpoint without Lightning (``load_checkpoint``: ``torch.load(weights_only=True)``, digest checked,
net rebuilt from ``hyper_parameters['net']`` with ``hydra.utils.instantiate``),
checks a scan against what the model was trained on, and restores full camera
frames tile by tile (:mod:`src.models.tiling`) with autocast on GPU.

Confidence (what ``restore`` returns next to the frames) says, per pixel, how
much the network changed the capture, relative to the fringe signal there::

    change = sqrt(mean_i (restored_i - captured_i)^2)        # RMS change over the N frames
    signal = sqrt(mean_i (restored_i - mean_j restored_j)^2) # RMS fringe amplitude, B / sqrt(2)
    confidence = clip(change / max(signal, noise_floor), 0, 1)

0 = the measurement was passed through untouched; 1 = the network changed the
pixel by at least as much as the whole fringe signal (e.g. a saturated, flat
pixel replaced by a fringe: the value there is the network's, not a
measurement). ``noise_floor`` (default 2 grey levels of 8 bit) keeps dark
background pixels, where the signal is ~0, from reading as restored.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import torch

from .checkpoints import CheckpointError, load_checkpoint
from src.structured_light.fringe_period import FringePeriod, PeriodError, tile_periods

from .components.fringe_space import gate_by_amplitude, stack_orderings
from .do_no_harm import SATURATION_LEVEL, NoiseBound, keep_reliable
from .period_scale import CLIPPED_SHARE, RANGE_KEY, PeriodRange, resample, resampled_size, shrink_frames, zoom_for
from .tiling import tiled_apply

# a GAN checkpoint keeps its generator, a restoration net, under the same net.* keys
RESTORATION_KINDS = ("restoration", "gan")
DEFAULT_SIZE_MULTIPLE = 32
NET_PREFIX = "net."
KEEP_RELIABLE = 1.5  # grey levels: the decode threshold; an unclipped pixel that makes a point keeps its classic phase
MAX_ZOOM = 4.0  # enlarging a scan more than this (periods under a quarter of the trained) costs 16x the pixels
MIN_RESAMPLED_SIDE = 32  # px: a scan shrunk below this has too little context for the net


class ScanPeriodError(CheckpointError):
    """A scan whose camera fringe period cannot be measured, or cannot be brought into the trained range."""


def trained_period_range(path: Path, hp: dict) -> PeriodRange:
    """``hyper_parameters.camera_period`` as a ``PeriodRange``; ``CheckpointError`` when missing or malformed."""
    value = hp.get(RANGE_KEY)
    if value is None:
        raise CheckpointError(f"{path}: hyper_parameters.{RANGE_KEY} is missing: the checkpoint does not record the "
                              "camera fringe periods (px per period) it was trained on, so scans of other rigs "
                              "cannot be brought to them. Retrain it (training measures and records the range)")
    try:
        return PeriodRange.from_dict(value)
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: hyper_parameters.{RANGE_KEY} must be a mapping with low, median, high "
                              f"(px): {err}") from None


def _hparam(path: Path, hp: dict, key: str):
    if key not in hp:
        raise CheckpointError(f"{path}: hyper_parameters.{key} is missing; a restoration checkpoint "
                              "carries model_kind, net, sequence, steps, frames, bit_depth (docs/CONTRACTS.md)")
    return hp[key]


def build_net(path: Path, hp: dict, state_dict: dict) -> torch.nn.Module:
    """Rebuild the restoration net from ``hp['net']`` and load its weights (prefix ``net.`` stripped)."""
    from hydra.utils import instantiate  # hydra only when a checkpoint is really loaded

    spec = _hparam(path, hp, "net")
    if not isinstance(spec, dict) or "_target_" not in spec:
        raise CheckpointError(f"{path}: hyper_parameters.net must be a mapping with _target_, got {spec!r}")
    try:
        net = instantiate(spec, _convert_="all")
    except Exception as err:
        raise CheckpointError(f"{path}: cannot rebuild hyper_parameters.net ({spec['_target_']}): {err}") from None
    weights = {k[len(NET_PREFIX):]: v for k, v in state_dict.items() if k.startswith(NET_PREFIX)}
    if not weights:
        raise CheckpointError(f"{path}: state_dict has no '{NET_PREFIX}*' keys (found e.g. {list(state_dict)[:3]})")
    try:
        missing, unexpected = net.load_state_dict(weights, strict=False)
    except RuntimeError as err:  # shape mismatches raise even with strict=False
        first = str(err).splitlines()[1].strip() if len(str(err).splitlines()) > 1 else str(err)
        raise CheckpointError(f"{path}: weights do not fit hyper_parameters.net ({spec['_target_']}): "
                              f"{first}") from None
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not fit hyper_parameters.net ({spec['_target_']}): "
                              f"missing {missing[:5]}, unexpected {unexpected[:5]}")
    return net.eval()


def fringe_confidence(captured: torch.Tensor, restored: torch.Tensor, noise_floor: float = 2.0 / 255.0) -> torch.Tensor:
    """`(N, H, W)` captured and restored frames -> `(H, W)` confidence in [0, 1] (module docstring)."""
    change = (restored - captured).pow(2).mean(0).sqrt()
    signal = (restored - restored.mean(0, keepdim=True)).pow(2).mean(0).sqrt()
    return (change / signal.clamp_min(noise_floor)).clamp(0.0, 1.0)


class RestoredFrames(NamedTuple):
    """``FringeRestorer.restore_with_model``: the ``frames (N, H, W)`` to decode (the net's output with the
    do-no-harm rules applied), their ``confidence (H, W)`` and the net's own output ``model (N, H, W)``."""

    frames: torch.Tensor
    confidence: torch.Tensor
    model: torch.Tensor


class FringeRestorer:
    """A loaded restoration model ready for full-frame inference.

    ``self_ensemble``: restore each tile as the mean over its four mirror images
    (``_ensemble_forward``; 4x the inference time). ``order_ensemble``: also over
    the ``2N`` orderings of the N-step stack that are again an N-step sequence
    (``stack_orderings``; another 2N x) for nets that take the stack as channels.

    ``keep_reliable``: modulation (grey levels of 8 bit) above which an unclipped pixel keeps its
    captured frames (None: every pixel takes the net's output). ``keep_fittable``: clipped pixels
    that the saturation-aware fit serves (>= 3 unclipped frames) keep theirs too, for a decode
    with ``saturated='fit'``, so the restorer never replaces a phase classic decoding fits.

    Attributes: ``sequence`` (e.g. ``"ps4"``), ``steps``, ``bit_depth`` (of the
    training captures), ``frames`` (1: each frame restored on its own, N: the
    whole sequence as channels), ``phase_input``, ``crop_size``, ``tile``,
    ``overlap``, ``size_multiple``, ``device``, ``path``, ``camera_period``
    (``PeriodRange`` trained on), ``last_period`` (what the last ``restore`` measured and did),
    ``clipped_share`` (a scan shrunk to the trained period is clipped where most of a sample's
    footprint is: ``period_scale.shrink_frames``; None: a plain anti-aliased shrink),
    ``shrink_period`` (the camera period inside ``camera_period`` that a scan of longer fringes is
    shrunk to; None: the range's longest, the most detail).
    """

    def __init__(self, net: torch.nn.Module, hparams: dict, path: Path, device: torch.device,
                 tile: int = 256, overlap: int = 32, amp: bool = True, noise_floor: float = 2.0 / 255.0,
                 self_ensemble: bool = False, order_ensemble: bool = False,
                 keep_reliable: float | None = KEEP_RELIABLE, keep_fittable: bool = False,
                 harm_bound: NoiseBound | None = None):
        # A net trained channels-last (RestorationModule.channels_last) also runs faster so on the CPU.
        self.channels_last = bool(hparams.get("channels_last", False))
        self.net = net.to(device, memory_format=torch.channels_last) if self.channels_last else net.to(device)
        self.self_ensemble = bool(self_ensemble)
        self.hparams = hparams
        self.path = path
        self.device = device
        self.sequence = str(_hparam(path, hparams, "sequence"))
        self.steps = int(_hparam(path, hparams, "steps"))
        self.bit_depth = int(hparams.get("bit_depth", 8))
        self.frames = int(_hparam(path, hparams, "frames"))
        net_spec = hparams.get("net") if isinstance(hparams.get("net"), dict) else {}
        self.phase_input = str(hparams.get("phase_input", net_spec.get("phase_input", "never")))
        self.crop_size = hparams.get("crop_size")
        self.camera_period = trained_period_range(path, hparams)
        self.keep_reliable = None if keep_reliable is None else float(keep_reliable)
        self.keep_fittable = bool(keep_fittable)
        self.harm_bound = harm_bound
        self.clipped_share = CLIPPED_SHARE  # shrinking keeps clipping hard (period_scale.shrink_frames); None: off
        self.shrink_period = None  # camera px a scan of longer fringes is shrunk to; None: the trained range's longest
        self.last_period: dict = {}
        if self.frames not in (1, self.steps):
            raise CheckpointError(f"{path}: hyper_parameters.frames={self.frames}; expected 1 or steps={self.steps}")
        named = self.sequence[2:] if self.sequence.startswith("ps") else ""
        if named.isdigit() and int(named) != self.steps:
            raise CheckpointError(f"{path}: hyper_parameters.sequence={self.sequence!r} but steps={self.steps}; "
                                  "the checkpoint contradicts itself")
        channels = net_spec.get("channels")
        if isinstance(channels, int) and channels != self.frames:
            raise CheckpointError(f"{path}: hyper_parameters.net.channels={channels} but the checkpoint restores "
                                  f"{self.frames} frame(s) per call ({self.sequence!r}, {self.steps}-step, "
                                  f"frames={self.frames}); the net cannot take that input")
        # nets that pad internally say by how much (MAFusionNet.multiple); tiles must be divisible by it
        self.size_multiple = int(getattr(net, "multiple", None) or getattr(net, "size_multiple", None)
                                 or DEFAULT_SIZE_MULTIPLE)
        if tile % self.size_multiple:
            raise CheckpointError(f"{path}: tile={tile} must be a multiple of the net's downsampling "
                                  f"multiple {self.size_multiple}")
        self.tile, self.overlap = int(tile), int(overlap)
        # A frame-by-frame net restores every ordering alike: the order ensemble would repeat one pass, so it is off.
        self.order_ensemble = bool(order_ensemble) and self.frames == self.steps
        self.orderings = stack_orderings(self.steps) if self.order_ensemble else [None]
        self.amp = bool(amp) and device.type == "cuda"
        self.noise_floor = float(noise_floor)

    @property
    def confidence_floor(self) -> float | None:
        """Eval-mode amplitude gate of a ``fringe``-output net (share of the ideal amplitude
        below which a restored pixel makes no point), or None for other nets."""
        head = getattr(self.net, "output", None)
        return head.confidence_floor if getattr(head, "mode", None) == "fringe" else None

    @confidence_floor.setter
    def confidence_floor(self, value: float) -> None:
        head = getattr(self.net, "output", None)
        if getattr(head, "mode", None) != "fringe":
            raise CheckpointError(f"{self.path}: confidence_floor applies to nets with the fringe output head "
                                  f"(net.output: fringe); this net has none")
        if not 0.0 <= float(value) < 1.0:
            raise CheckpointError(f"{self.path}: confidence_floor must be in [0, 1), got {value}")
        head.confidence_floor = float(value)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, device: str | torch.device | None = None,
                        tile: int = 256, overlap: int = 32, amp: bool = True, self_ensemble: bool = False,
                        order_ensemble: bool = False, keep_reliable: float | None = KEEP_RELIABLE,
                        keep_fittable: bool = False, harm_bound: NoiseBound | None = None) -> "FringeRestorer":
        """Load a restoration checkpoint; ``CheckpointError`` for a missing file,
        a checkpoint of another model kind, or weights that do not fit the net."""
        path = Path(path)
        ckpt = load_checkpoint(path)
        hp = dict(ckpt["hyper_parameters"])
        kind = hp.get("model_kind")
        if kind not in RESTORATION_KINDS:
            raise CheckpointError(f"{path}: hyper_parameters.model_kind is {kind!r}; a fringe restorer needs a "
                                  f"{' or '.join(map(repr, RESTORATION_KINDS))} checkpoint")
        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        net = build_net(path, hp, ckpt["state_dict"])
        return cls(net, hp, path, torch.device(device), tile=tile, overlap=overlap, amp=amp, self_ensemble=self_ensemble,
                   order_ensemble=order_ensemble, keep_reliable=keep_reliable, keep_fittable=keep_fittable,
                   harm_bound=harm_bound)

    def check_scan(self, sequence_name: str, steps: int, bit_depth: int) -> None:
        """Raise ``CheckpointError`` unless a scan sequence matches the training data (steps, bit depth;
        the camera period is measured and served by ``restore``)."""
        where = f"{self.path}: model restores {self.sequence!r} ({self.steps}-step, {self.bit_depth}-bit)"
        if int(steps) != self.steps:
            raise CheckpointError(f"{where}; scan sequence {sequence_name!r} has {steps} steps. "
                                  f"Pass sequence=<a {self.steps}-step sequence of the scan> or a checkpoint "
                                  f"trained on {steps}-step fringes")
        if int(bit_depth) != self.bit_depth:
            raise CheckpointError(f"{where}; scan images are {bit_depth}-bit. The noise and quantisation of "
                                  f"{bit_depth}-bit captures differ from the training data: convert the scan to "
                                  f"{self.bit_depth}-bit or train on {bit_depth}-bit captures")

    def zoom(self, frames: torch.Tensor) -> float:
        """`(N, H, W)` frames -> the resampling factor that brings their camera period into the trained
        range (1: already inside); ``ScanPeriodError`` when unmeasurable or beyond ``MAX_ZOOM`` /
        ``MIN_RESAMPLED_SIDE``. Records what it measured in ``last_period``."""
        try:
            period = float(FringePeriod()(frames[None], name="scan frames")[0])
        except PeriodError as err:
            raise ScanPeriodError(f"{self.path}: {err}") from None
        zoom = zoom_for(period, self.camera_period, self.shrink_period)
        size = resampled_size(tuple(frames.shape[-2:]), zoom)
        self.last_period = {"measured_px": period, "trained_px": self.camera_period.as_dict(), "zoom": zoom,
                            "restored_size": list(size)}
        where = (f"{self.path}: scan fringe period {period:.1f} camera px, model trained on "
                 f"{self.camera_period}")
        if zoom > MAX_ZOOM:
            raise ScanPeriodError(f"{where}: it would have to be enlarged {zoom:.1f}x (at most {MAX_ZOOM:g}x); "
                                  "project a longer period or train on finer fringes")
        if min(size) < MIN_RESAMPLED_SIDE:
            raise ScanPeriodError(f"{where}: shrunk {1 / zoom:.1f}x the {tuple(frames.shape[-2:])} scan would be "
                                  f"{tuple(size)} px (need >= {MIN_RESAMPLED_SIDE}); project a shorter period or "
                                  "train on coarser fringes")
        return zoom

    def _net_input(self, frames: torch.Tensor, phase: torch.Tensor | None) -> torch.Tensor:
        """`(N, H, W)` -> net batch `(B, C(+1), H, W)`; the absolute phase is appended
        as a last channel when the net takes it at inference (``phase_input: always``)."""
        x = frames[:, None] if self.frames == 1 else frames[None]
        if self.phase_input == "always":
            if phase is None or tuple(phase.shape) != tuple(frames.shape[-2:]):
                got = None if phase is None else tuple(phase.shape)
                raise ValueError(f"restore: {self.path} was trained with phase_input='always' and needs the "
                                 f"decoded absolute phase ({tuple(frames.shape[-2:])}, NaN where invalid), got {got}")
            p = phase.to(x.device, torch.float32)[None, None].expand(x.shape[0], 1, -1, -1)
            x = torch.cat([x, p], 1)
        return x

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.phase_input == "always":
            fringe, phase = x[:, :-1], x[:, -1:]
        else:
            fringe, phase = x, None
        if self.channels_last:
            fringe = fringe.contiguous(memory_format=torch.channels_last)
        with torch.autocast("cuda", dtype=torch.float16, enabled=self.amp):
            out = self.net(fringe, phase) if phase is not None else self.net(fringe)
        return out.float()

    def _ensemble_forward(self, x: torch.Tensor) -> torch.Tensor:
        """``_forward``, or the mean of the net's outputs over the ensemble's views of the tile, each
        mapped back, in one batched call. ``self_ensemble``: the tile and its three mirror images
        (geometric self-ensemble, as EDSR+): the nets are trained on mirrored crops, and a mirror keeps
        every pixel's phase. ``order_ensemble``: every ordering of ``stack_orderings``, which shifts or
        negates the phase by a known amount; the output frames go back to the captured order, so they
        carry the captured phase again. A fringe head's confidence gate applies once, to the mean (its
        amplitude), not to each pass."""
        mirrors = ([], [-1], [-2], [-2, -1]) if self.self_ensemble else ([],)
        views = [(dims, order) for dims in mirrors for order in self.orderings]
        if len(views) == 1:
            return self._forward(x)
        frames, extra = x[:, : self.steps], x[:, self.steps:]
        batch = []
        for dims, order in views:
            view = torch.cat([frames[:, order], extra], 1) if order is not None else x
            batch.append(torch.flip(view, dims) if dims else view)
        head = getattr(self.net, "output", None)
        floor = self.confidence_floor
        if floor:
            head.confidence_floor = 0.0
        try:
            outs = self._forward(torch.cat(batch, 0)).chunk(len(views), 0)
        finally:
            if floor:
                head.confidence_floor = floor
        total = torch.zeros_like(outs[0])
        for (dims, order), out in zip(views, outs):
            out = torch.flip(out, dims) if dims else out
            if order is None:
                total += out
            else:
                total[:, order] += out
        mean = total / len(views)
        return gate_by_amplitude(mean, floor) if floor else mean

    @torch.no_grad()
    def restore(self, frames: torch.Tensor, phase: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """`(N, H, W)` float in [0, 1] -> (restored `(N, H, W)` float32 in [0, 1],
        confidence `(H, W)` float32 in [0, 1]); tiled for images larger than ``tile``.

        ``phase`` `(H, W)` (absolute, NaN where invalid) is needed only by nets
        trained with ``phase_input: always``; the paper's ``train_only`` nets
        restore from the fringes alone."""
        out = self.restore_with_model(frames, phase)
        return out.frames, out.confidence

    @torch.no_grad()
    def restore_with_model(self, frames: torch.Tensor, phase: torch.Tensor | None = None) -> RestoredFrames:
        """``restore``, also returning the net's own output on every pixel (``RestoredFrames.model``):
        what the do-no-harm rules (``keep_reliable``) replaced by the captured frames."""
        if not isinstance(frames, torch.Tensor) or frames.ndim != 3 or frames.shape[0] != self.steps:
            shape = tuple(frames.shape) if isinstance(frames, torch.Tensor) else type(frames).__name__
            raise ValueError(f"restore: frames must be a ({self.steps}, H, W) tensor of the "
                             f"{self.sequence!r} sequence, got {shape}")
        if not frames.is_floating_point() or frames.min() < 0 or frames.max() > 1:
            raise ValueError("restore: frames must be float intensities in [0, 1] of full scale")
        captured = frames.to(self.device, torch.float32)
        zoom = self.zoom(captured)
        size = tuple(captured.shape[-2:])
        scaled = captured
        if zoom != 1.0:  # shrunk, a mostly clipped footprint stays clipped, as the net saw clipping in training
            target = resampled_size(size, zoom)
            scaled = (shrink_frames(captured[None], target, SATURATION_LEVEL, self.clipped_share) if zoom < 1.0
                      else resample(captured[None], target))[0].clamp(0.0, 1.0)
            if phase is not None:
                phase = resample(phase.to(self.device, torch.float32)[None, None], tuple(scaled.shape[-2:]), "nearest")[0, 0]
        x = self._net_input(scaled, phase)
        out = tiled_apply(self._ensemble_forward, x, tile=self.tile, overlap=self.overlap, multiple=self.size_multiple)
        model = out[:, 0] if self.frames == 1 else out[0]
        if zoom != 1.0:
            model = resample(model[None], size)[0]
        model = model.clamp(0.0, 1.0)
        restored = keep_reliable(captured, model, self.keep_reliable, fit_clipped=self.keep_fittable,
                                 bound=self.harm_bound)
        confidence = fringe_confidence(captured, restored, self.noise_floor)
        return RestoredFrames(restored.cpu(), confidence.cpu(), model.cpu())

    def tile_periods(self, frames: torch.Tensor) -> torch.Tensor:
        """`(N, H, W)` -> `(ceil(H / t), ceil(W / t))` camera periods per block of the trained tile side
        ``t`` (NaN where unmeasurable): how far the local period strays from the scan's median."""
        return tile_periods(frames[None].float(), self.camera_period.tile or self.tile)[0]
