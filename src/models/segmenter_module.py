"""LightningModule for MGAF's foreground segmenter (paper 3.1 step 1): U-Net, BCE + Dice, IoU."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import lightning as L
import torch
from torchmetrics.classification import BinaryJaccardIndex

from src.models.checkpoints import add_weights_digest
from src.models.common import build_loss, build_net, checkpoint_hparams, configure_optimizers, net_config, plain, sequence_steps
from src.models.losses import SegmentationLoss


class SegmenterModule(L.LightningModule):
    """Predict the foreground mask ``truth/mask (B, H, W)`` from the capture.

    Input: the channels of ``input_keys`` concatenated (default
    ``["<input_prefix>/<sequence>"]``, the N phase-shift frames ``(B, N, H, W)``).
    ``forward(images (B, C, H, W)) -> logits (B, 1, H, W)``;
    ``predict_mask(images) -> (B, H, W)`` bool (sigmoid > ``threshold``), what MGAF uses.
    Metrics: ``val/iou``, ``test/iou`` (torchmetrics ``BinaryJaccardIndex``, summed confusion counts).

    Args:
        net: U-Net config (``channels`` filled in; use ``out_channels: 1, output: logits``).
        loss: ``SegmentationLoss`` kwargs (``bce``, ``dice``).
        optimizer, scheduler: partial configs or callables (not saved).
    """

    model_kind = "segmenter"

    def __init__(
        self,
        net: Mapping,
        loss: Mapping | None = None,
        optimizer: Any = None,
        scheduler: Any = None,
        sequence: str = "ps3",
        input_prefix: str = "shiny",
        input_keys: Sequence[str] | None = None,
        target_key: str = "truth/mask",
        threshold: float = 0.5,
        bit_depth: int = 8,
        crop_size: int | None = 256,
        frames: int | str | None = None,
        phase_input: str = "never",
        model_kind: str | None = None,
        steps: int | None = None,
    ) -> None:
        super().__init__()
        if model_kind is not None and model_kind != self.model_kind:
            raise ValueError(f"SegmenterModule: checkpoint model_kind={model_kind!r}, expected 'segmenter'")
        if phase_input != "never":
            raise ValueError(f"SegmenterModule: phase_input must be 'never', got {phase_input!r}")
        n_steps = sequence_steps(sequence)
        keys = list(input_keys) if input_keys is not None else [f"{input_prefix}/{sequence}"]
        # Channels: N frames for the sequence key, else as given by `frames` (the stacked input's channels).
        channels = int(frames) if frames not in (None, "N") else (n_steps if keys == [f"{input_prefix}/{sequence}"] else None)
        if channels is None:
            raise ValueError("SegmenterModule: with custom input_keys, set frames to the total input channels")
        net_cfg = net_config(net, channels, "never")
        loss_cfg = plain(loss, "loss") or {}
        self.save_hyperparameters(
            checkpoint_hparams(
                "segmenter", net_cfg, sequence, n_steps, channels, bit_depth, "never", crop_size,
                loss=loss_cfg, input_prefix=input_prefix, input_keys=keys, target_key=target_key, threshold=float(threshold),
            )
        )
        self.optimizer_config, self.scheduler_config = optimizer, scheduler
        self.net = build_net(net_cfg, "never")
        self.loss = build_loss(loss_cfg, SegmentationLoss)
        self.val_iou = BinaryJaccardIndex(threshold=threshold)
        self.test_iou = BinaryJaccardIndex(threshold=threshold)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images)

    @torch.no_grad()
    def predict_mask(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` images in [0, 1] -> ``(B, H, W)`` bool foreground."""
        return torch.sigmoid(self(images.float()))[:, 0] > self.hparams.threshold

    def _inputs(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        missing = [key for key in self.hparams.input_keys if key not in batch]
        if missing:
            raise KeyError(f"SegmenterModule: batch lacks {missing} (keys: {sorted(batch)})")
        return torch.cat([batch[key].float() for key in self.hparams.input_keys], dim=1)

    def _target(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        if self.hparams.target_key not in batch:
            raise KeyError(f"SegmenterModule: batch has no {self.hparams.target_key!r} (keys: {sorted(batch)})")
        return batch[self.hparams.target_key].bool()

    def _step(self, batch: Mapping[str, torch.Tensor], stage: str, iou: BinaryJaccardIndex | None) -> torch.Tensor:
        images, target = self._inputs(batch), self._target(batch)
        logits = self(images)
        loss = self.loss(logits, target)
        self.log(f"{stage}/loss", loss, prog_bar=True, on_step=stage == "train", on_epoch=True, batch_size=images.shape[0])
        if iou is not None:
            iou.update(torch.sigmoid(logits[:, 0]), target.long())
            self.log(f"{stage}/iou", iou, on_step=False, on_epoch=True, batch_size=images.shape[0])
        return loss

    def training_step(self, batch, batch_idx):
        return self._step(batch, "train", None)

    def validation_step(self, batch, batch_idx):
        return self._step(batch, "val", self.val_iou)

    def test_step(self, batch, batch_idx):
        return self._step(batch, "test", self.test_iou)

    def predict_step(self, batch, batch_idx):
        return self.predict_mask(self._inputs(batch))

    def configure_optimizers(self):
        return configure_optimizers(self, self.optimizer_config, self.scheduler_config)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        add_weights_digest(checkpoint)  # load_checkpoint refuses the file if its weights change later
