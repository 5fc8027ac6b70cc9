"""LightningModule for fringe restoration (MA-FusionNet and the U-Net / DcMcNet baselines)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import lightning as L
import torch

from src.models.components.fringe_space import ideal_fringes, stack_orderings
from src.structured_light.decode import DecodeOptions, phase_usable, raw_full_scale
from src.models.checkpoints import add_weights_digest
from src.models.common import (
    build_loss,
    build_net,
    checkpoint_hparams,
    configure_optimizers,
    datamodule_attr,
    frames_from_net,
    frames_to_net,
    net_config,
    plain,
    resolve_frames,
    sequence_steps,
)
from src.models.decoding import decode_restored
from src.models.evaluation import RestorationEvaluator
from src.models.losses import FringeLoss
from src.models.period_scale import RANGE_KEY, PeriodRange, camera_period_range

PHASE_SOURCES = ("capture", "truth")
TARGETS = ("matte", "normalised")


class RestorationModule(L.LightningModule):
    """Train / validate / test a restoration net on batches of paired captures.

    Batch keys (``docs/CONTRACTS.md``): input ``<input_prefix>/<sequence>``
    ``(B, N, H, W)`` and target ``<target_prefix>/<sequence>``; optional ``npr
    (B, H, W)`` (loss weighting, NPR PSNR); for the metrics ``<gray_source>/gray``
    (+ ``gray_inverse``, ``complementary``, ``white``, ``black``), ``truth/phase``,
    ``truth/mask``, ``truth/depth``, ``<target_prefix>/<reference_sequence>`` and
    ``crop/origin (B, 2)`` (depth on crops). ``phase_input != never`` decodes the
    capture's phase (``phase_source="capture"``) or takes ``truth/phase``.

    ``frames=1`` runs the net on every frame separately (the paper), ``frames=N``
    on the whole stack. ``forward(frames (B, N, H, W), phase=None (B, 1, H, W))``
    returns the restored ``(B, N, H, W)``.

    Args:
        net: config dict of the net (``_target_`` + kwargs); ``channels`` and
            ``phase_input`` are filled in / checked against ``frames`` and ``phase_input``.
        loss: ``FringeLoss`` kwargs.
        optimizer, scheduler: partial configs (``_target_`` + kwargs, without
            params/optimizer) or callables; not saved in the checkpoint.
        period: projector pixels per fringe period, for decoding; None = take
            ``trainer.datamodule(.scenes).period``.
        evaluate_capture: also report the metrics of the unrestored capture
            (``val/capture/...``), the no-network baseline.
        order_augment: train on each sample's input and target stacks in one of their ``2N`` orderings that
            are N-step stacks again (``fringe_space.stack_orderings``), drawn at random (``frames=N`` only).
        target: ``matte`` (the paper: the matte twin's frames) or ``normalised``
            (ideal fringes with the matte twin's phase, ``components.fringe_space``;
            flat where the matte capture has no phase), for the ``fringe`` output head.
        channels_last: run the net in the channels-last memory format (oneDNN's native layout: a CPU
            step of the tiny preset ~12 % faster, same numbers up to rounding).
        model_kind, steps: checkpoint bookkeeping (checked, not choices).
        camera_period: the camera fringe periods the net was trained on (``{low, median, high, tile}`` px),
            measured on the training pool at fit start when None; the restorer serves scans by it.
    """

    model_kind = "restoration"

    def __init__(
        self,
        net: Mapping,
        loss: Mapping | None = None,
        optimizer: Any = None,
        scheduler: Any = None,
        sequence: str = "ps3",
        frames: int | str = 1,
        phase_input: str = "train_only",
        bit_depth: int = 8,
        crop_size: int | None = 256,
        period: float | None = None,
        input_prefix: str = "shiny",
        target_prefix: str = "diffuse",
        gray_source: str | None = None,
        reference_sequence: str | None = "ps12",
        coverage_tolerance: float = 0.1,
        evaluate_capture: bool = True,
        phase_source: str = "capture",
        decode: DecodeOptions | Mapping | None = None,
        axis: str = "x",
        target: str = "matte",
        order_augment: bool = False,
        channels_last: bool = False,
        model_kind: str | None = None,
        steps: int | None = None,
        camera_period: Mapping | None = None,
    ) -> None:
        super().__init__()
        self._check_kind(model_kind)
        n_steps = sequence_steps(sequence)
        if steps is not None and int(steps) != n_steps:
            raise ValueError(f"{type(self).__name__}: steps={steps} contradicts sequence={sequence!r} ({n_steps} steps)")
        if target not in TARGETS:
            raise ValueError(f"{type(self).__name__}: target must be one of {TARGETS}, got {target!r}")
        if phase_source not in PHASE_SOURCES:
            raise ValueError(f"{type(self).__name__}: phase_source must be one of {PHASE_SOURCES}, got {phase_source!r}")
        per_call = resolve_frames(frames, n_steps)
        net_cfg = net_config(net, per_call, phase_input)
        loss_cfg = plain(loss, "loss") or {}
        hparams = checkpoint_hparams(
            self.model_kind,
            net_cfg,
            sequence,
            n_steps,
            per_call,
            bit_depth,
            phase_input,
            crop_size,
            loss=loss_cfg,
            period=None if period is None else float(period),
            input_prefix=input_prefix,
            target_prefix=target_prefix,
            gray_source=gray_source,
            reference_sequence=reference_sequence,
            coverage_tolerance=float(coverage_tolerance),
            evaluate_capture=bool(evaluate_capture),
            phase_source=phase_source,
            decode=DecodeOptions.from_config(decode, "model.decode").to_dict(),
            axis=axis,
            target=target,
            order_augment=bool(order_augment),
            channels_last=bool(channels_last),
            **self._extra_hparams(),
        )
        if camera_period is not None:  # a checkpoint's recorded range (load_from_checkpoint passes it back)
            hparams[RANGE_KEY] = PeriodRange.from_dict(camera_period).as_dict()
        self.save_hyperparameters(hparams)
        self.optimizer_config, self.scheduler_config = optimizer, scheduler
        self.net = build_net(net_cfg, phase_input)
        self.loss = build_loss(loss_cfg, FringeLoss)
        self.input_key = f"{input_prefix}/{sequence}"
        self.target_key = f"{target_prefix}/{sequence}"
        self.evaluators: dict[str, RestorationEvaluator] = {}
        self.rig = None

    def _extra_hparams(self) -> dict:
        """Subclass hook: further plain hyperparameters saved with the checkpoint."""
        return {}

    def _check_kind(self, model_kind: str | None) -> None:
        if model_kind is not None and model_kind != self.model_kind:
            raise ValueError(f"{type(self).__name__}: checkpoint model_kind={model_kind!r}, expected {self.model_kind!r}")

    # ------------------------------------------------------------------ inference
    def forward(self, frames: torch.Tensor, phase: torch.Tensor | None = None) -> torch.Tensor:
        """Restore ``(B, N, H, W)`` frames -> ``(B, N, H, W)`` in [0, 1]; phase ``(B, 1, H, W)`` or None."""
        if frames.ndim != 4 or frames.shape[1] != self.hparams.steps:
            raise ValueError(f"{type(self).__name__}: expected {self.input_key} frames (B, {self.hparams.steps}, H, W), got {tuple(frames.shape)}")
        per_call = self.hparams.frames
        x = frames_to_net(frames, per_call)
        if self.hparams.get("channels_last"):
            x = x.contiguous(memory_format=torch.channels_last)
        if phase is not None:
            phase = phase.repeat_interleave(frames.shape[1] // per_call, dim=0)
        return frames_from_net(self.net(x, phase), frames.shape[0])

    def _batch_frames(self, batch: Mapping[str, torch.Tensor], key: str) -> torch.Tensor:
        if key not in batch:
            raise KeyError(f"{type(self).__name__}: batch has no {key!r} (keys: {sorted(batch)})")
        return batch[key].float()

    def _target(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """What the net is trained towards, ``(B, N, H, W)``: the matte frames or their ideal (normalised) fringes."""
        frames = self._batch_frames(batch, self.target_key)
        if self.hparams.get("target", "matte") == "matte":
            return frames
        decode = self.decode_options
        keep = phase_usable(frames, min_modulation=decode.min_modulation,
                            saturation_level=decode.level_for(raw_full_scale(frames)), underexposure=0.0)
        return ideal_fringes(frames, keep)

    def _phase(self, batch: Mapping[str, torch.Tensor], frames: torch.Tensor) -> torch.Tensor | None:
        """Phase input ``(B, 1, H, W)`` when the net will use it, else None (saves the decode)."""
        mode = self.hparams.phase_input
        if mode == "never" or (mode == "train_only" and not self.training):
            return None
        if self.hparams.phase_source == "truth":
            phase = self._batch_frames(batch, "truth/phase")
        else:
            with torch.no_grad():
                source = self.hparams.input_prefix
                phase = decode_restored(frames, batch, period=self.period, source=source, options=self.decode_options).phase
        return phase.unsqueeze(1)

    @property
    def decode_options(self) -> DecodeOptions:
        """The decode rules of the metrics and the phase input (``model.decode``)."""
        return DecodeOptions.from_config(self.hparams.decode, "model.decode")

    @property
    def period(self) -> float:
        period = self.hparams.period if self.hparams.period is not None else datamodule_attr(self, "period")
        if period is None:
            raise ValueError(
                f"{type(self).__name__}: fringe period unknown: set model.period (projector pixels per period) "
                "or give the datamodule's scenes a `period`"
            )
        return float(period)

    # ------------------------------------------------------------------ setup
    def set_rig(self, rig) -> None:
        """Calibration for the depth metrics (a ``src.structured_light.geometry.Rig``); None = no depth metrics."""
        self.rig = rig
        for evaluator in self.evaluators.values():
            evaluator.rig = rig

    def setup(self, stage: str | None = None) -> None:
        if self.hparams.get("channels_last"):
            self.net.to(memory_format=torch.channels_last)
        if self.rig is None:
            self.rig = datamodule_attr(self, "rig")
        if self.hparams.period is None and datamodule_attr(self, "period") is not None:
            # Record it: the checkpoint then tells the restorer which fringe period it was trained on.
            self.hparams.period = float(datamodule_attr(self, "period"))
        if stage in (None, "fit") and self.hparams.get(RANGE_KEY) is None:
            self._record_camera_periods()
        if stage in (None, "fit", "validate", "test") and not self.evaluators:
            names = ["restored"] + (["capture"] if self.hparams.evaluate_capture else [])
            for name in names:
                evaluator = RestorationEvaluator(
                    self.period,
                    sequence=self.hparams.sequence,
                    gray_source=self.hparams.gray_source or self.hparams.input_prefix,
                    target_source=self.hparams.target_prefix,
                    reference_sequence=self.hparams.reference_sequence,
                    coverage_tolerance=self.hparams.coverage_tolerance,
                    axis=self.hparams.axis,
                    decode=self.hparams.decode,
                    matte_gray_source=self.hparams.target_prefix,
                )
                evaluator.rig = self.rig
                # Plain attribute, not a submodule: metric states stay out of the state dict and device moves.
                self.evaluators[name] = evaluator

    def _record_camera_periods(self, pool=None) -> None:
        """Measure the camera fringe periods of the training samples (per crop-sized tile) and keep them
        in the hyperparameters, so the checkpoint tells the restorer which periods the net knows.
        ``pool``: samples with the input key; None = the datamodule's training pool."""
        trainer = getattr(self, "_trainer", None)
        if pool is None:
            pools = getattr(getattr(trainer, "datamodule", None), "pools", None) or {}
            pool = pools.get("train")
        if not pool:
            return
        sample = pool[0]
        if not isinstance(sample, Mapping) or self.input_key not in sample:
            return
        tile = int(self.hparams.crop_size or min(sample[self.input_key].shape[-2:]))
        tile = min(tile, *sample[self.input_key].shape[-2:])
        measured = camera_period_range(pool, self.input_key, tile)
        self.hparams[RANGE_KEY] = measured.as_dict()
        for logger in trainer.loggers if trainer is not None else []:
            logger.log_hyperparams({f"{RANGE_KEY}_{k}": v for k, v in measured.as_dict().items()})  # flat keys

    def on_train_start(self) -> None:
        # Trained on a plain loader rather than the datamodule: measure its dataset's samples instead.
        if self.hparams.get(RANGE_KEY) is None:
            dataset = getattr(self.trainer.train_dataloader, "dataset", None)
            if dataset is not None and hasattr(dataset, "__len__") and hasattr(dataset, "__getitem__"):
                self._record_camera_periods([dataset[i] for i in range(min(len(dataset), 256))])

    # ------------------------------------------------------------------ steps
    def _loss(self, pred: torch.Tensor, target: torch.Tensor, batch: Mapping[str, torch.Tensor], stage: str) -> torch.Tensor:
        terms = self.loss.terms(pred, target, batch.get("npr"))
        loss = torch.stack(list(terms.values())).sum()
        size = pred.shape[0]
        self.log(f"{stage}/loss", loss, prog_bar=True, on_step=stage == "train", on_epoch=True, batch_size=size)
        for name, value in terms.items():
            self.log(f"{stage}/loss_{name}", value, on_step=False, on_epoch=True, batch_size=size)
        return loss

    def _reorder(self, frames: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, N, H, W)`` input and target, both taken in one random N-step ordering per sample."""
        orders = torch.tensor(stack_orderings(frames.shape[1]), device=frames.device)
        pick = orders[torch.randint(len(orders), (frames.shape[0],), device=frames.device)]
        index = pick[:, :, None, None].expand_as(frames)
        return frames.gather(1, index), target.gather(1, index)

    def training_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        frames, target = self._batch_frames(batch, self.input_key), self._target(batch)
        if self.hparams.get("order_augment") and self.hparams.frames == self.hparams.steps:
            frames, target = self._reorder(frames, target)
        pred = self(frames, self._phase(batch, frames))
        return self._loss(pred, target, batch, "train")

    def _eval_step(self, batch: Mapping[str, torch.Tensor], stage: str) -> torch.Tensor:
        frames = self._batch_frames(batch, self.input_key)
        pred = self(frames, self._phase(batch, frames))
        target = self._target(batch)
        loss = self._loss(pred, target, batch, stage)
        batch = {**batch, self.target_key: target}  # fringe PSNR / SSIM against what the net was trained towards
        if not self.evaluators:
            self.setup(stage)
        restored = self.evaluators["restored"].to(self.device)
        references = restored.references(batch)
        restored.update(pred, batch, references)
        if "capture" in self.evaluators:
            self.evaluators["capture"].to(self.device).update(frames, batch, references)
        return loss

    def _log_evaluators(self, stage: str) -> None:
        for name, evaluator in self.evaluators.items():
            values = evaluator.compute()
            prefix = f"{stage}/" if name == "restored" else f"{stage}/{name}/"
            self.log_dict({prefix + key: value.float() for key, value in values.items()})
            evaluator.reset()

    def validation_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        return self._eval_step(batch, "val")

    def on_validation_epoch_end(self) -> None:
        self._log_evaluators("val")

    def test_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        return self._eval_step(batch, "test")

    def on_test_epoch_end(self) -> None:
        self._log_evaluators("test")

    def predict_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        frames = self._batch_frames(batch, self.input_key)
        return self(frames, self._phase(batch, frames))

    def configure_optimizers(self):
        return configure_optimizers(self, self.optimizer_config, self.scheduler_config)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        add_weights_digest(checkpoint)  # load_checkpoint refuses the file if its weights change later
