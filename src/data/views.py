"""Torch datasets over a list of full-size samples: the training view (MGAF,
paired random crop and flip) and the evaluation view (centre crop or full
image). Each view owns its random generators so that workers and ranks can
be seeded apart (``seed_worker``)."""
from __future__ import annotations

import random
from collections.abc import Mapping, Sequence

import torch
from torch import Tensor
from torch.utils.data import Dataset, get_worker_info

from src.data.mgaf import MGAF
from src.data.transforms import PairedRandomCrop, PairedRandomFlip, Sample


def select_keys(sample: Mapping[str, Tensor], keys: Sequence[str] | None) -> Sample:
    """Only ``keys`` of a sample (all when ``None``); a missing key is an error naming it."""
    if keys is None:
        return dict(sample)
    missing = [k for k in keys if k not in sample]
    if missing:
        raise KeyError(f"sample lacks key(s) {missing}; it has {sorted(sample)} (check data.keys)")
    return {k: sample[k] for k in keys}


class TrainView(Dataset):
    """Training samples: MGAF with probability p on the full image, then a
    paired random crop and flip.

    Args:
        pool: full-size samples (a list, or a lazy sequence that renders).
        mgaf: prepared ``MGAF`` over the same pool, or ``None``.
        keys: keys handed to the model (``None`` = all).
    """

    def __init__(self, pool: Sequence[Mapping[str, Tensor]], crop_size: int | None, flip: bool = True,
                 mgaf: MGAF | None = None, keys: Sequence[str] | None = None, seed: int = 0) -> None:
        self.pool, self.mgaf, self.keys = pool, mgaf, keys
        self.crop = PairedRandomCrop(crop_size)
        self.flip = PairedRandomFlip(0.5) if flip else None
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """Restart this view's random streams (per rank and per worker)."""
        self.rng = random.Random(seed)
        self.generator = torch.Generator().manual_seed(seed % (2**63))

    def __len__(self) -> int:
        return len(self.pool)

    def __getitem__(self, index: int) -> Sample:
        sample = self.mgaf(index, self.rng) if self.mgaf is not None else dict(self.pool[index])
        sample = select_keys(sample, self.keys)
        sample = self.crop(sample, self.generator)
        return self.flip(sample, self.generator) if self.flip is not None else sample


class EvalView(Dataset):
    """Validation / test samples: centre crop (``crop_size``) or full images (``None``)."""

    def __init__(self, pool: Sequence[Mapping[str, Tensor]], crop_size: int | None = None,
                 keys: Sequence[str] | None = None) -> None:
        self.pool, self.keys = pool, keys
        self.crop = PairedRandomCrop(crop_size, center=True)

    def __len__(self) -> int:
        return len(self.pool)

    def __getitem__(self, index: int) -> Sample:
        return self.crop(select_keys(self.pool[index], self.keys))


def seed_worker(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: torch already gives each worker
    ``base_seed + worker_id`` (base drawn from the loader's generator, which
    the DataModule seeds with ``seed + rank``); pass it on to the view's
    own streams and to ``random``/numpy."""
    seed = torch.initial_seed() % (2**32)
    random.seed(seed)
    try:
        import numpy as np

        np.random.seed(seed)
    except ImportError:  # numpy is a dependency; guard only the import
        pass
    info = get_worker_info()
    if info is not None and hasattr(info.dataset, "reseed"):
        info.dataset.reseed(seed)
