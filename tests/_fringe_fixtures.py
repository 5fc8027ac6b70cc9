"""Tiny hand-made fringe samples for data/MGAF tests (no simulator needed)."""
from __future__ import annotations

import math

import torch


def fringe_sample(index: int, size: int = 32, steps: int = 3, period: float = 8.0, blob: tuple | None = None,
                  gain: float = 3.0) -> dict[str, torch.Tensor]:
    """A diffuse twin of clean fringes and a shiny twin with a saturated
    disc ``blob=(cy, cx, r)``: the keys follow docs/CONTRACTS.md."""
    y, x = torch.meshgrid(torch.arange(size, dtype=torch.float32), torch.arange(size, dtype=torch.float32), indexing="ij")
    phase = 2 * math.pi * (x + index) / period
    delta = 2 * math.pi * torch.arange(steps, dtype=torch.float32) / steps
    mask = torch.zeros(size, size, dtype=torch.bool)
    mask[2:-2, 2:-2] = True
    diffuse = (0.45 + 0.35 * torch.cos(phase[None] + delta[:, None, None])) * mask
    shiny = diffuse.clone()
    if blob is not None:
        cy, cx, r = blob
        disc = (y - cy) ** 2 + (x - cx) ** 2 <= r * r
        shiny = torch.where(disc[None], (diffuse * gain).clamp(max=1.0), diffuse)
        shiny[:, disc] = 1.0
    return {
        f"shiny/ps{steps}": shiny,
        f"diffuse/ps{steps}": diffuse,
        "truth/phase": torch.where(mask, phase, torch.full_like(phase, float("nan"))),
        "truth/mask": mask,
        "family": torch.tensor(index % 2),
        "index": torch.tensor(index),
    }
