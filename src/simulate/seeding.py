"""Deterministic scene identity: splits by scene index, one generator per sample.

Scene ``g`` (a global index) belongs to a split by its position in blocks of
100: with the default 70/20/10 fractions, ``g % 100`` in ``[0, 70)`` is
train, ``[70, 90)`` val, ``[90, 100)`` test. Sample ``i`` of a split is the
``i``-th scene index of that split, so the splits never share a scene and
the ``i``-th test scene is the same whatever ``n`` is.

All randomness of a sample comes from generators seeded from a stable hash
of ``(seed, scene)`` (blake2b, not Python's salted ``hash``), where the global
scene index encodes ``(split, i)``: the scene plan from ``sample_generator``,
each capture's sensor noise from a further hash of that seed and the
capture's name (``render.py``). The same sample renders to the same bytes in
every process.
"""

from __future__ import annotations

import hashlib
from typing import Mapping

import torch

__all__ = ["DEFAULT_SPLITS", "SplitError", "SceneIndex", "sample_generator", "sample_seed"]

DEFAULT_SPLITS: dict[str, float] = {"train": 0.7, "val": 0.2, "test": 0.1}
_BLOCK = 100


class SplitError(ValueError):
    """An unknown split, or a split whose fraction gives it no scenes."""


class SceneIndex:
    """Maps ``(split, i)`` to the global scene index and back.

    Args:
        fractions: share of scenes per split, multiples of 0.01 summing to 1.
    """

    def __init__(self, fractions: Mapping[str, float] | None = None) -> None:
        fractions = dict(DEFAULT_SPLITS if fractions is None else fractions)
        counts = {name: round(f * _BLOCK) for name, f in fractions.items()}
        if any(f < 0 for f in fractions.values()) or sum(counts.values()) != _BLOCK or any(
            abs(counts[k] - fractions[k] * _BLOCK) > 1e-6 for k in fractions
        ):
            raise SplitError(f"split fractions must be non-negative multiples of 0.01 summing to 1, got {fractions}")
        self.fractions = fractions
        self._start: dict[str, int] = {}
        self._count = counts
        start = 0
        for name, count in counts.items():
            self._start[name] = start
            start += count

    @property
    def names(self) -> list[str]:
        """Split names, in order."""
        return list(self.fractions)

    def check(self, split: str) -> None:
        """Raise ``SplitError`` unless ``split`` exists and has scenes (``"all"`` is every scene)."""
        if split == "all":
            return
        if split not in self._count:
            raise SplitError(f"split {split!r}: unknown; known splits: {self.names + ['all']}")
        if self._count[split] == 0:
            raise SplitError(
                f"split {split!r} has no scenes: its fraction is 0 in {self.fractions}; give it a share or use "
                f"another split"
            )

    def scene(self, split: str, i: int) -> int:
        """Global scene index of sample ``i`` of ``split``."""
        self.check(split)
        if i < 0:
            raise IndexError(f"sample index must be >= 0, got {i}")
        if split == "all":
            return i
        per_block = self._count[split]
        return (i // per_block) * _BLOCK + self._start[split] + i % per_block

    def split_of(self, scene: int) -> str:
        """Split of a global scene index."""
        position = scene % _BLOCK
        for name, start in self._start.items():
            if start <= position < start + self._count[name]:
                return name
        raise AssertionError("unreachable: counts cover the block")

    def local(self, scene: int) -> tuple[str, int]:
        """``(split, i)`` of a global scene index (inverse of :meth:`scene`)."""
        split = self.split_of(scene)
        per_block = self._count[split]
        return split, (scene // _BLOCK) * per_block + scene % _BLOCK - self._start[split]


def sample_seed(seed: int, scene: int) -> int:
    """63-bit seed of global scene ``scene`` under dataset seed ``seed`` (stable across processes)."""
    digest = hashlib.blake2b(f"shinyscan-twin:{int(seed)}:{int(scene)}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & ((1 << 63) - 1)


def sample_generator(seed: int, scene: int, device: torch.device | str = "cpu") -> torch.Generator:
    """A fresh ``torch.Generator`` on ``device`` for one scene; all its randomness comes from here."""
    return torch.Generator(device=device).manual_seed(sample_seed(seed, scene))
