"""``PathTracedDataset``: the fast twin's dataset interface over the path-traced renderer.

Sample ``i`` of a split is the same scene as ``SyntheticFringeDataset``'s
sample ``i`` for the same ``(seed, split)`` (same plan and texel maps), so a
scan folder of each renderer shows the same parts. It offers what
``src.simulate.export.export_scans`` reads (``config``, ``rig``, ``period``,
``sequence_steps``, ``families``, ``split``, ``render_batch``), so path-traced
scans are written by the same writer in the same scan format.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch

from src.utils.numbers import is_int

from ..config import SimConfig
from ..seeding import SceneIndex, SplitError
from .config import PathTracedConfig
from .render import PathTracedRenderer

__all__ = ["PathTracedDataset"]


class PathTracedDataset:
    """Path-traced shiny / matte captures of the fast twin's scenes (docs/pathtraced.md).

    Args:
        split, seed, size, n, config, noise: as ``SyntheticFringeDataset``.
        pathtraced: a :class:`PathTracedConfig` or a mapping of its fields (None: defaults).
    """

    def __init__(self, split: str = "test", seed: int = 0, size: Sequence[int] = (256, 256), n: int = 8,
                 config: SimConfig | Mapping[str, Any] | None = None,
                 pathtraced: PathTracedConfig | Mapping[str, Any] | None = None, noise: bool = True) -> None:
        self.config = config if isinstance(config, SimConfig) else SimConfig.from_dict(config)
        self.pathtraced = pathtraced if isinstance(pathtraced, PathTracedConfig) else \
            PathTracedConfig.from_dict(pathtraced)
        self.index = SceneIndex()
        self.index.check(split)
        if not is_int(n) or n < 1:
            raise SplitError(f"n: a dataset needs at least one sample, got n={n!r} for split {split!r}")
        self.split, self.seed, self.n, self.noise = split, int(seed), n, noise
        self.renderer = PathTracedRenderer(self.config, self.pathtraced, (int(size[0]), int(size[1])))
        self.size = self.renderer.size

    @property
    def rig(self):
        return self.renderer.rig

    @property
    def period(self) -> float:
        return float(self.config.sequence.period)

    @property
    def families(self) -> tuple[str, ...]:
        return self.renderer.twin.families

    @property
    def sequence_steps(self) -> dict[str, int]:
        return {f"ps{n}": int(n) for n in self.config.sequence.steps}

    def __len__(self) -> int:
        return self.n

    def _scene(self, i: int) -> int:
        if not 0 <= i < self.n:
            raise IndexError(f"sample {i} out of range for a dataset of {self.n} ({self.split!r} split)")
        return self.index.scene(self.split, i)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.renderer.render(self.seed, self._scene(i), noise=self.noise)

    def render_batch(self, indices: Sequence[int], bracket_full: bool = True) -> dict[str, torch.Tensor]:
        """Samples ``indices`` stacked (leading dimension ``B``); every capture is always rendered."""
        samples = [self[i] for i in indices]
        return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
