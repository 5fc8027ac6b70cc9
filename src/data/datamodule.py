"""LightningDataModule for paired shiny/diffuse fringe scenes.

The scene source (synthetic renderer or scan folders) yields full-size
samples; this module splits them by scene 70/20/10, keeps the training pool
in memory, prepares MGAF over it, and serves random crops for training,
centre crops for validation and full images for testing.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader

from src.data.mgaf import MGAF
from src.data.split import split_by_scene
from src.data.views import EvalView, TrainView, seed_worker, select_keys


class FringeDataModule(L.LightningDataModule):
    """Args:
        scenes: a scene source: ``len``, ``[i] -> sample dict`` (full size),
            ``scene_ids`` and optionally ``families``, ``rig``, ``period``,
            ``bits``, ``sequence_steps``.
        split: fractions by split name, counted in scenes.
        split_seed: seed of the scene permutation.
        crop_size: training / validation crop side (None = full images).
        flip: random paired flips in training.
        batch_size, num_workers, pin_memory: loader settings.
        keys: sample keys the model sees in training batches (None = all).
        val_keys: keys of validation batches (None = all): what the model's
            validation metrics read (Gray code, matte 12-step reference, truth).
        test_keys: keys kept for the test scenes (None = all, what the
            pipeline evaluation and its baselines need).
        mgaf: an ``MGAF`` transform (None = no augmentation).
        segmenter_masks: ``(pool, checkpoint, frames_key)`` that stores a
            predicted ``mgaf/mask`` in every training sample, for
            ``mgaf.mask_source=segmenter``
            (``src.models.segmenter_mask.add_segmenter_masks``, which
            ``src.train`` passes; the data layer does not load models).
        sequence: the phase-shift sequence the model restores ("ps3").
        seed: base seed of the augmentation streams (plus rank, plus worker).
    """

    def __init__(self, scenes: Any, split: Mapping[str, float] | None = None, split_seed: int = 0,
                 crop_size: int | None = 96, flip: bool = True, batch_size: int = 8, num_workers: int = 0,
                 pin_memory: bool = False, keys: Sequence[str] | None = None,
                 val_keys: Sequence[str] | None = None, test_keys: Sequence[str] | None = None, mgaf: MGAF | None = None, sequence: str = "ps3",
                 seed: int = 0, eval_batch_size: int | None = None,
                 segmenter_masks: Callable[[Sequence, str, str], None] | None = None) -> None:
        super().__init__()
        self.scenes = scenes
        self.split = dict(split or {"train": 0.7, "val": 0.2, "test": 0.1})
        self.split_seed, self.crop_size, self.flip = split_seed, crop_size, flip
        self.batch_size, self.num_workers, self.pin_memory = batch_size, num_workers, pin_memory
        self.eval_batch_size = eval_batch_size or batch_size
        self.keys = list(keys) if keys is not None else None
        self.val_keys = list(val_keys) if val_keys is not None else None
        self.test_keys = list(test_keys) if test_keys is not None else None
        self.mgaf, self.sequence, self.seed = mgaf, sequence, seed
        self.segmenter_masks = segmenter_masks
        self.indices: dict[str, list[int]] = {}
        self.pools: dict[str, Sequence] = {}

    # ------------------------------------------------------------------ setup
    def setup(self, stage: str | None = None) -> None:
        if self.indices:
            return
        scene_ids = list(self.scenes.scene_ids)
        self.indices = split_by_scene(scene_ids, self.split, self.split_seed)
        for name, idx in self.indices.items():
            keys = {"train": self.pool_keys(), "val": self.val_keys}.get(name, self.test_keys)
            if hasattr(self.scenes, "subset"):
                self.pools[name] = self.scenes.subset(idx, keys)
            else:
                self.pools[name] = [select_keys(self.scenes[i], keys) for i in idx]
        if self.mgaf is not None:
            if self.mgaf.mask_source == "segmenter":
                if self.segmenter_masks is None:
                    raise ValueError("MGAF mask_source=segmenter: FringeDataModule(segmenter_masks=...) is None; pass "
                                     "src.models.segmenter_mask.add_segmenter_masks (python -m src.train does)")
                self.segmenter_masks(self.pools["train"], self.mgaf.mask_checkpoint, self.mgaf.frames_key)
            self.mgaf.prepare(self.pools["train"], [scene_ids[i] for i in self.indices["train"]])

    def pool_keys(self) -> list[str] | None:
        """Keys kept in memory for training/validation: what the model sees
        plus what MGAF reads (None = all)."""
        if self.keys is None:
            return None
        extra = {self.mgaf.frames_key, "truth/mask"} if self.mgaf is not None else set()
        return sorted(set(self.keys) | extra)

    @property
    def steps(self) -> int:
        """Frames in the restored sequence (``N`` of the model's ``(B, N, H, W)`` input)."""
        sample = self.pools["train"][0] if self.pools else self.scenes[0]
        return int(sample[f"shiny/{self.sequence}"].shape[-3])

    def split_of_scene(self) -> dict:
        """``{scene id: split name}``: for checking that no scene is in two splits."""
        ids = list(self.scenes.scene_ids)
        return {ids[i]: name for name, idx in self.indices.items() for i in idx}

    # ------------------------------------------------------------ dataloaders
    def _rank(self) -> int:
        trainer = getattr(self, "trainer", None)
        return int(trainer.global_rank) if trainer is not None else 0

    def _loader(self, dataset, batch_size: int, shuffle: bool, seed: int, drop_last: bool = False) -> DataLoader:
        return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, num_workers=self.num_workers,
                          pin_memory=self.pin_memory, worker_init_fn=seed_worker,
                          generator=torch.Generator().manual_seed(seed),
                          persistent_workers=self.num_workers > 0, drop_last=drop_last)

    def train_view(self) -> TrainView:
        return TrainView(self.pools["train"], self.crop_size, self.flip, self.mgaf, self.keys)

    def train_dataloader(self) -> DataLoader:
        # Seed per rank: every rank draws other crops, flips and donors.
        seed = self.seed + 1000 * self._rank()
        view = self.train_view()
        view.reseed(seed)
        # A last batch of one sample breaks batch norm at the coarsest (1x1) level: drop it.
        return self._loader(view, self.batch_size, True, seed, drop_last=len(view) > self.batch_size)

    def val_dataloader(self) -> DataLoader:
        return self._loader(EvalView(self.pools["val"], self.crop_size, self.val_keys), self.eval_batch_size, False, self.seed)

    def test_dataloader(self) -> DataLoader:
        """Full test images (the model's own test metrics); the pipeline
        evaluation reads ``test_scenes()`` directly."""
        return self._loader(EvalView(self.pools["test"], None, self.val_keys), 1, False, self.seed)

    def test_scenes(self) -> Sequence:
        """Full-size test samples with every key (for pipeline evaluation)."""
        return self.pools["test"]
