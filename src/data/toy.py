"""Analytic toy scenes (``src.data.toy_fringes``) as a scene source: an
elliptical part with specular lobes, no rig (so no depth), no exposure
bracket. Renders in milliseconds: for smoke tests and quick plumbing runs
(``data.scenes._target_=src.data.toy.ToyScenes``), not for results."""
from __future__ import annotations

from collections.abc import Sequence

import torch

from src.data.views import select_keys


class ToyScenes:
    """Args: n scenes of ``size x size`` pixels, fringe ``period`` px, ``seed``."""

    def __init__(self, n: int = 12, size: int = 64, period: float = 16.0, seed: int = 0,
                 sequences: Sequence[int] = (3, 4, 12)) -> None:
        self.n, self.size, self.period, self.seed = int(n), int(size), float(period), int(seed)
        self.sequences = tuple(int(s) for s in sequences)
        self.scene_ids = list(range(self.n))
        self.families = ["toy_a", "toy_b"]
        self.rig = None
        self.bits = 5

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        from src.data.toy_fringes import toy_batch

        if not 0 <= index < self.n:
            raise IndexError(f"scene {index} of {self.n}")
        batch = toy_batch(1, self.size, self.sequences, self.period, self.bits, seed=self.seed * 100_003 + index)
        sample = {k: v[0] for k, v in batch.items()}
        sample["family"] = torch.tensor(index % 2)
        sample["index"] = torch.tensor(index)
        return sample

    def subset(self, indices: Sequence[int], keys: Sequence[str] | None = None) -> list[dict[str, torch.Tensor]]:
        return [select_keys(self[i], keys) for i in indices]
