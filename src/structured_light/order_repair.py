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
import torch.nn.functional as F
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


def _padded(x: Tensor, fill: float) -> Tensor:
    """``(M, H + 2, W + 2)``: ``x`` with a one-pixel ``fill`` border (bool as float)."""
    return F.pad(x.to(torch.float32) if x.dtype == torch.bool else x, (1, 1, 1, 1), value=float(fill))


def _shift(padded: Tensor, dy: int, dx: int) -> Tensor:
    """``out[..., y, x] = x[..., y + dy, x + dx]`` from ``_padded(x)`` (a view)."""
    h, w = padded.shape[-2] - 2, padded.shape[-1] - 2
    return padded[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]


def _wrap_difference(d: Tensor) -> Tensor:
    """``d`` wrapped into ``[-pi, pi)``."""
    return torch.remainder(d + math.pi, TWO_PI) - math.pi


def _neighbour_estimate(work: Tensor, known: Tensor, wrapped: Tensor) -> tuple[Tensor, Tensor]:
    """Mean over resolved 8-neighbours ``j`` of ``Phi_j + wrap(phi - phi_j)`` (Itoh's rule per
    neighbour: exact while adjacent pixels differ by less than pi), and the neighbour count."""
    total = torch.zeros_like(work)
    count = torch.zeros_like(work)
    # Pad once, shift by views: the neighbours of a pixel outside the map are unknown.
    known_p, work_p, wrapped_p = _padded(known, 0.0), _padded(work, 0.0), _padded(wrapped, 0.0)
    for dy, dx in _OFFSETS:
        k = _shift(known_p, dy, dx)
        candidate = _shift(work_p, dy, dx) + _wrap_difference(wrapped - _shift(wrapped_p, dy, dx))
        total.addcmul_(k, candidate)
        count += k
    return total / count.clamp_min(1.0), count


def _todo_box(todo: Tensor, box: tuple[int, int, int, int]) -> tuple[int, int, int, int] | None:
    """Rows/columns ``(y0, y1, x0, x1)`` of the unresolved pixels inside ``box`` (which holds
    them all), grown by one pixel so every neighbour is inside; None when none is left."""
    y0, y1, x0, x1 = box
    inside = todo[:, y0:y1, x0:x1]
    rows = torch.nonzero(inside.any(dim=(0, 2))).flatten()
    if rows.numel() == 0:
        return None
    cols = torch.nonzero(inside.any(dim=(0, 1))).flatten()
    h, w = todo.shape[-2:]
    return (max(0, y0 + int(rows[0]) - 1), min(h, y0 + int(rows[-1]) + 2),
            max(0, x0 + int(cols[0]) - 1), min(w, x0 + int(cols[-1]) + 2))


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
    box = (0, h, 0, w)
    for _ in range(limit):
        box = _todo_box(todo, box)
        if box is None:
            break
        # Only the box around what is left is recomputed: the remaining regions shrink
        # ring by ring, and a full-map pass per ring cost seconds on a 2-MP scan.
        y0, y1, x0, x1 = box
        view = (slice(None), slice(y0, y1), slice(x0, x1))
        estimate, count = _neighbour_estimate(work[view], known[view], wrapped_f[view])
        front = todo[view] & (count > 0)
        if not bool(front.any()):
            break
        phi = wrapped_f[view]
        repaired = phi + TWO_PI * torch.round((estimate - phi) / TWO_PI)
        work[view] = torch.where(front, repaired, work[view])
        known[view] |= front
        todo[view] &= ~front
    # Order per pixel, applied to the differentiable inputs.
    order = torch.round((work - wrapped_f) / TWO_PI)
    keep = flat(reliable.bool()) & has_point
    out = torch.where(keep, flat(phase), flat(wrapped) + TWO_PI * order)
    out = out.masked_fill(~known, float("nan"))
    return out.reshape(*lead, h, w)
