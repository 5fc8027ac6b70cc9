"""Gray-code reliability and spatial repair of the fringe order.

Inside a specular highlight a Gray-code image and its inverse can both clip at
full scale (or both drown in the dark), so the bit read there is a coin toss
and the pixel's fringe order is off by whole periods: one such pixel in a
hundred adds ~0.06 rad to a scan's mean phase error, more than any fringe
restoration can win back. The usual metrology answer is a minimum
pattern/inverse contrast (OpenCV's ``GrayCodePattern`` white threshold):
pixels below it are unreliable. ``repair_order`` then gives an unreliable
pixel the order that puts its own wrapped phase closest to the absolute phase
of its reliable neighbours, growing inwards from the region's border (the
spatial unwrapping of hybrid temporal-spatial schemes). The wrapped phase is
the pixel's own; only the integer order comes from the neighbourhood, so a
repaired point is exactly as accurate as its wrapped phase whenever the
surface is continuous across the region. Pixels that no reliable pixel
reaches stay unresolved (NaN).

Shapes: maps ``(B, H, W)`` (any leading shape), Gray stacks ``(B, bits, H, W)``.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

TWO_PI = 2.0 * math.pi
__all__ = ["gray_contrast", "repair_order"]


def gray_contrast(gray: Tensor, reference: Tensor) -> Tensor:
    """Weakest bit's contrast ``min_b |gray_b - reference_b|`` ``(B, H, W)``, image units.

    Args:
        gray: ``(B, bits, H, W)`` Gray-code images (plus the complementary image as
            an extra plane when it is used), float in [0, 1].
        reference: what each bit is compared against (``decode.gray_threshold``):
            the inverse images ``(B, bits, H, W)`` (the contrast is then the
            pattern/inverse difference) or a threshold ``(B, 1, H, W)``
            (``(white + black) / 2`` or the background; the contrast is then half
            the swing, so a threshold-mode limit should be half an inverse-mode one).
    """
    if gray.ndim < 3 or reference.ndim != gray.ndim:
        raise ValueError(f"gray_contrast: gray (B, bits, H, W) and a reference of the same rank, got {tuple(gray.shape)} and {tuple(reference.shape)}")
    return (gray - reference).abs().amin(dim=-3)


_OFFSETS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


def _wrap_difference(d: Tensor) -> Tensor:
    """``d`` wrapped into ``[-pi, pi)``."""
    return torch.remainder(d + math.pi, TWO_PI) - math.pi


def _padded_flat(x: Tensor, fill: float | bool) -> Tensor:
    """``(M, H, W)`` -> ``(M * (H + 2) * (W + 2),)`` with a one-pixel ``fill`` border: in these
    coordinates the 8 neighbours of an inner pixel are fixed index offsets, and the border
    keeps them from wrapping into the next row or map."""
    m, h, w = x.shape
    out = torch.full((m, h + 2, w + 2), fill, dtype=x.dtype, device=x.device)
    out[:, 1:-1, 1:-1] = x
    return out.flatten()


def _grow_rings(work: Tensor, known: Tensor, todo: Tensor, wrapped: Tensor, limit: int) -> tuple[Tensor, Tensor]:
    """Resolve ``todo`` ring by ring; ``(work, known)`` after at most ``limit`` rings, ``(M, H, W)``.

    Each ring touches only its own pixels (the front: unresolved pixels next to a
    resolved one) through index lists, so the cost follows the number of repaired
    pixels, not rings x map size: whole-map rings took 10 s for two 300-px highlights
    at opposite corners of a 2-MP scan.
    """
    m, h, w = work.shape
    stride = w + 2
    offsets = torch.tensor([dy * stride + dx for dy, dx in _OFFSETS], device=work.device)
    work_p, wrapped_p = _padded_flat(work, 0.0), _padded_flat(wrapped, 0.0)
    known_p, todo_p = _padded_flat(known, False), _padded_flat(todo, False)
    # The first front: unresolved pixels with a resolved neighbour.
    inner = torch.nonzero(todo_p).flatten()
    front = inner[known_p[inner[:, None] + offsets].any(dim=1)]
    for _ in range(limit):
        if front.numel() == 0:
            break
        neighbours = front[:, None] + offsets  # (F, 8)
        phi = wrapped_p[front]
        known_n = known_p[neighbours].to(phi.dtype)
        candidates = work_p[neighbours] + _wrap_difference(phi[:, None] - wrapped_p[neighbours])
        total = torch.zeros_like(phi)
        count = torch.zeros_like(phi)
        for j in range(len(_OFFSETS)):  # summed neighbour by neighbour, in the rule's order
            total.addcmul_(known_n[:, j], candidates[:, j])
            count += known_n[:, j]
        estimate = total / count.clamp_min(1.0)
        work_p[front] = phi + TWO_PI * torch.round((estimate - phi) / TWO_PI)
        known_p[front] = True
        todo_p[front] = False
        # The next front: unresolved neighbours of this one (any pixel next to an earlier
        # resolved one was in an earlier front).
        reached = neighbours.flatten()
        front = torch.unique(reached[todo_p[reached]])
    unpad = lambda t: t.view(m, h + 2, w + 2)[:, 1:-1, 1:-1]  # noqa: E731
    return unpad(work_p), unpad(known_p)


def repair_order(phase: Tensor, wrapped: Tensor, reliable: Tensor, max_iterations: int | None = None) -> Tensor:
    """Absolute phase ``(B, H, W)`` with the order of unreliable pixels taken from their neighbours.

    Args:
        phase: absolute phase, NaN where there is no point at all (those stay NaN).
        wrapped: the wrapped phase in ``[0, 2*pi)`` of the same pixels.
        reliable: bool, pixels whose Gray-code order is trusted; they keep their phase.
        max_iterations: rings grown inwards; None = until nothing changes (at most H + W).

    Each iteration resolves the unresolved pixels that touch a resolved one: each
    resolved neighbour ``j`` proposes ``Phi_j + wrap(phi - phi_j)`` (exact while the
    true phase steps by less than pi between adjacent pixels), and the pixel takes
    ``Phi = phi + 2*pi*round((mean proposal - phi) / (2*pi))``, a vote among them.
    Pixels never reached are NaN. Not differentiable in the order (an integer);
    gradients flow through ``wrapped`` where a pixel was repaired and through
    ``phase`` elsewhere.
    """
    if phase.shape != wrapped.shape or phase.shape != reliable.shape:
        raise ValueError(
            f"repair_order: phase, wrapped and reliable must have one shape, got "
            f"{tuple(phase.shape)}, {tuple(wrapped.shape)}, {tuple(reliable.shape)}"
        )
    if phase.ndim < 2:
        raise ValueError(f"repair_order: expected maps (B, H, W), got {tuple(phase.shape)}")
    lead, (h, w) = phase.shape[:-2], phase.shape[-2:]
    flat = lambda t: t.reshape(-1, h, w)  # noqa: E731
    has_point = torch.isfinite(flat(phase))
    known = flat(reliable.bool()) & has_point
    todo = has_point & ~known
    work = flat(phase).detach().masked_fill(~known, 0.0)
    wrapped_f = flat(wrapped).detach().nan_to_num(0.0)  # finite: unknown neighbours are weighted by 0, not masked
    limit = h + w if max_iterations is None else int(max_iterations)
    work, known = _grow_rings(work, known, todo, wrapped_f, limit)
    # Order per pixel, applied to the differentiable inputs.
    order = torch.round((work - wrapped_f) / TWO_PI)
    keep = flat(reliable.bool()) & has_point
    out = torch.where(keep, flat(phase), flat(wrapped) + TWO_PI * order)
    out = out.masked_fill(~known, float("nan"))
    return out.reshape(*lead, h, w)
