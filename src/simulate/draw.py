"""Scalar random draws from one ``torch.Generator`` (the scene planner's only randomness).

Scene plans are drawn on the CPU whatever device renders them, so a scene is
the same on every device; the draws happen in a fixed order per sample.
"""

from __future__ import annotations

import math

import torch

__all__ = ["Draw"]


class Draw:
    """Uniform, integer, choice and small-tensor draws from ``generator`` (CPU)."""

    def __init__(self, generator: torch.Generator) -> None:
        if generator.device.type != "cpu":
            raise ValueError("Draw: scene plans are drawn with a CPU generator (got one on "
                             f"{generator.device}); device noise uses its own generator")
        self.generator = generator

    def uniform(self, low: float = 0.0, high: float = 1.0) -> float:
        """One float in ``[low, high)``."""
        return low + (high - low) * float(torch.rand((), generator=self.generator, dtype=torch.float64))

    def span(self, pair: tuple[float, float]) -> float:
        """One float in the ``(low, high)`` pair."""
        return self.uniform(pair[0], pair[1])

    def integer(self, low: int, high: int) -> int:
        """One integer in ``[low, high]`` (inclusive)."""
        return int(torch.randint(low, high + 1, (), generator=self.generator))

    def chance(self, p: float) -> bool:
        """True with probability ``p``."""
        return self.uniform() < p

    def sign(self) -> float:
        """+1 or -1."""
        return 1.0 if self.chance(0.5) else -1.0

    def angle(self) -> float:
        """Uniform angle in ``[0, 2 pi)``."""
        return self.uniform(0.0, 2 * math.pi)

    def weighted(self, weights: tuple[float, ...]) -> int:
        """Index drawn with probability proportional to ``weights``."""
        w = torch.tensor(weights, dtype=torch.float64)
        return int(torch.multinomial(w / w.sum(), 1, generator=self.generator))

    def tensor(self, *shape: int) -> torch.Tensor:
        """Uniform ``[0, 1)`` float32 tensor of ``shape`` (small: texture lattices, scratch ends)."""
        return torch.rand(shape, generator=self.generator, dtype=torch.float32)
