"""Multi-exposure fusion, the classic "ME" baseline for shiny parts.

For each pixel, take every image (phase-shift, Gray code, white, black) from
the brightest exposure whose frames of the decoded phase-shift sequence are
all unsaturated; where every exposure saturates, the shortest one. Images are
not rescaled by exposure time: phase and Gray decisions are invariant to a
per-pixel gain, and the per-pixel choice keeps every threshold image of a
pixel from the same exposure.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Sequence

import torch

from .decode import saturation_mask
from .io import Capture

__all__ = ["fuse_exposures", "select_exposure"]


def select_exposure(ps_frames: torch.Tensor, times: Sequence[float], level: float) -> torch.Tensor:
    """Per pixel, the index of the exposure to use.

    Args:
        ps_frames: ``(E, N, H, W)`` one phase-shift sequence at each of ``E`` exposures.
        times: ``E`` exposure times (any unit; only their order matters).
        level: intensity (0..1) at or above which a frame counts as saturated.

    Returns:
        ``(H, W)`` long: index into the ``E`` exposures.
    """
    if ps_frames.ndim != 4 or ps_frames.shape[0] != len(times):
        raise ValueError(f"ps_frames must be (E, N, H, W) with E = len(times) = {len(times)}, "
                         f"got {tuple(ps_frames.shape)}")
    order = sorted(range(len(times)), key=lambda e: times[e], reverse=True)  # brightest first
    saturated = saturation_mask(ps_frames, level=level)  # (E, H, W)
    chosen = torch.full(ps_frames.shape[-2:], order[-1], dtype=torch.long)
    undecided = torch.ones(ps_frames.shape[-2:], dtype=torch.bool)
    for e in order:
        take = undecided & ~saturated[e]
        chosen[take] = e
        undecided &= ~take
    return chosen


def fuse_exposures(captures: Sequence[Capture], times: Sequence[float], sequence: str,
                   level: float) -> tuple[Capture, torch.Tensor]:
    """Fuse ``E`` captures of one scene into one, per pixel (see the module docstring).

    Args:
        captures: ``E`` captures with the same image kinds, images ``(..., H, W)``.
        times: their exposure times.
        sequence: name of the phase-shift sequence whose saturation decides.
        level: saturation level, fraction of full scale.

    Returns:
        The fused :class:`Capture` and the ``(H, W)`` long index of the exposure each pixel took.
    """
    if len(captures) != len(times) or not captures:
        raise ValueError(f"need one time per capture, got {len(captures)} captures and {len(times)} times")
    chosen = select_exposure(torch.stack([c.phase_shift[sequence] for c in captures]), times, level)

    def gather(images: list[torch.Tensor]) -> torch.Tensor:
        stack = torch.stack(images)  # (E, ..., H, W)
        index = chosen.expand(stack.shape[1:]).unsqueeze(0)
        return torch.gather(stack, 0, index).squeeze(0)

    fused: dict = {"phase_shift": {name: gather([c.phase_shift[name] for c in captures])
                                   for name in captures[0].phase_shift}}
    for f in fields(Capture):
        if f.name == "phase_shift":
            continue
        images = [getattr(c, f.name) for c in captures]
        if any(image is None for image in images):
            if not all(image is None for image in images):
                raise ValueError(f"{f.name}: present in some exposures only")
            fused[f.name] = None
        else:
            fused[f.name] = gather(images)
    return Capture(**fused), chosen
