"""Ideal N-step fringes: the output space of the ``fringe`` restoration head.

Decoding only reads a pixel's phase (and, for validity, its modulation) from
its N frames; background and albedo carry no information. The ``fringe`` head
therefore restores *ideal* fringes ``0.5 + b * cos(phi + 2*pi*n/N)``: the net's
raw output is projected onto the first temporal harmonic with the background
pinned at 0.5, so every restored pixel is an exact N-step sinusoid (no
harmonics for the decoder to misread) whose amplitude ``b`` says how sure the
net is: a pixel it cannot restore gets ``b`` below the decoder's modulation
threshold and makes no point. ``ideal_fringes`` also builds the matching
training target from the matte twin's frames (``normalised`` target); which
pixels carry a phase is the core's ``phase_usable``.

Shapes: frames ``(B, N, H, W)``, N >= 3; maps ``(B, H, W)``.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from src.structured_light.decode import phase_terms

FRINGE_AMPLITUDE = 0.4  # b of the ideal fringes: 102 grey levels, far above any validity threshold


def _shifts(steps: int, like: Tensor) -> tuple[Tensor, Tensor]:
    delta = torch.arange(steps, device=like.device, dtype=like.dtype) * (2 * math.pi / steps)
    return torch.cos(delta).view(1, steps, 1, 1), torch.sin(delta).view(1, steps, 1, 1)


def _check(frames: Tensor, name: str) -> None:
    if frames.ndim != 4 or frames.shape[1] < 3 or not frames.is_floating_point():
        raise ValueError(f"{name}: expected float N-step frames (B, N >= 3, H, W), got {tuple(frames.shape)} {frames.dtype}")


def harmonic(frames: Tensor) -> tuple[Tensor, Tensor]:
    """First-harmonic terms ``(b cos phi, b sin phi)`` of ``I_n = a + b cos(phi + d_n)``, each ``(B, 1, H, W)``
    (the core's ``phase_terms``, kept as channels)."""
    _check(frames, "harmonic")
    _, b_cos, b_sin = phase_terms(frames)
    return b_cos.unsqueeze(1), b_sin.unsqueeze(1)


def from_harmonic(b_cos: Tensor, b_sin: Tensor, steps: int) -> Tensor:
    """``0.5 + b cos(phi + d_n)`` ``(B, N, H, W)`` from ``(B, 1, H, W)`` terms."""
    cos_d, sin_d = _shifts(steps, b_cos)
    return 0.5 + b_cos * cos_d - b_sin * sin_d


def project_to_fringes(frames: Tensor) -> Tensor:
    """The nearest ideal N-step fringe (least squares, background 0.5) of ``(B, N, H, W)``."""
    return from_harmonic(*harmonic(frames), frames.shape[1])


def neighbourhood(x: Tensor, size: int) -> Tensor:
    """The ``size x size`` neighbours of every pixel, zero outside the image: ``(B, 1, H, W) -> (B, size*size, H, W)``
    (row-major offsets, centre at ``size*size // 2``). Shifted slices rather than ``unfold``, so it exports to ONNX."""
    radius = size // 2
    padded = torch.nn.functional.pad(x, (radius, radius, radius, radius))
    height, width = x.shape[-2:]
    return torch.cat([padded[..., dy : dy + height, dx : dx + width] for dy in range(size) for dx in range(size)], dim=1)


def filter_harmonic(b_cos: Tensor, b_sin: Tensor, weights: Tensor, compensate: bool = False) -> tuple[Tensor, Tensor]:
    """Per-pixel weighted sums of the neighbours' harmonic terms: ``(B, 1, H, W)`` terms and ``(B, K*K, H, W)``
    weights (one kernel per pixel, ``neighbourhood`` order) -> the filtered ``(b cos, b sin)``, each ``(B, 1, H, W)``.
    ``compensate``: the neighbours with the local phase ramp taken out (``compensate_phase_ramp``)."""
    size = math.isqrt(weights.shape[1])
    if size * size != weights.shape[1] or size % 2 == 0:
        raise ValueError(f"filter_harmonic: weights need an odd square number of channels (K*K), got {weights.shape[1]}")
    if compensate:
        return _filter_compensated(b_cos, b_sin, weights, size)
    n_cos, n_sin = neighbourhood(b_cos, size), neighbourhood(b_sin, size)
    return (n_cos * weights).sum(1, keepdim=True), (n_sin * weights).sum(1, keepdim=True)


def _filter_compensated(b_cos: Tensor, b_sin: Tensor, weights: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """``sum_k w_k * compensate_phase_ramp(...)_k``, one kernel row at a time: the rotation of neighbour
    (dy, dx) factors into a row part and a column part, so the K*K-channel rotations are never built
    (3.4x faster at inference on a 24 x 128 x 128 batch, same training step)."""
    radius = size // 2
    along_x, along_y = _ramp_rotations(b_cos, b_sin, size)
    x_cos, x_sin = torch.cat([c for c, _ in along_x], 1), torch.cat([s for _, s in along_x], 1)
    padded_cos = F.pad(b_cos, (radius, radius, radius, radius))
    padded_sin = F.pad(b_sin, (radius, radius, radius, radius))
    height, width = b_cos.shape[-2:]
    out_cos = out_sin = None
    # One split, not a slice per row: a slice's backward zero-fills a (B, K*K, H, W) gradient each time.
    for dy, w in enumerate(weights.split(size, dim=1)):
        n_cos = torch.cat([padded_cos[..., dy : dy + height, dx : dx + width] for dx in range(size)], 1)
        n_sin = torch.cat([padded_sin[..., dy : dy + height, dx : dx + width] for dx in range(size)], 1)
        row_cos = ((n_cos * x_cos - n_sin * x_sin) * w).sum(1, keepdim=True)
        row_sin = ((n_cos * x_sin + n_sin * x_cos) * w).sum(1, keepdim=True)
        y_cos, y_sin = along_y[dy]
        part_cos, part_sin = row_cos * y_cos - row_sin * y_sin, row_cos * y_sin + row_sin * y_cos
        out_cos = part_cos if out_cos is None else out_cos + part_cos
        out_sin = part_sin if out_sin is None else out_sin + part_sin
    return out_cos, out_sin


def local_phase_step(b_cos: Tensor, b_sin: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """The fringes' phase step per pixel along x and along y, as unit phasors ``(B, 1, H, W)`` each,
    ``(cos, sin)`` for x then y: the angle of the amplitude-weighted sum of ``u(p + e) conj(u(p))`` over a
    ``size x size`` window, ``u = b_cos + i b_sin``. Exact for a linear phase ramp; 1 (no step) where the
    window has no pair of neighbouring usable pixels. No trigonometry, so it exports."""
    pad = size // 2
    steps = []
    for shifted_cos, shifted_sin in ((F.pad(b_cos, (0, 1))[..., 1:], F.pad(b_sin, (0, 1))[..., 1:]),
                                     (F.pad(b_cos, (0, 0, 0, 1))[..., 1:, :], F.pad(b_sin, (0, 0, 0, 1))[..., 1:, :])):
        real = F.avg_pool2d(shifted_cos * b_cos + shifted_sin * b_sin, size, 1, pad, count_include_pad=True)
        imag = F.avg_pool2d(shifted_sin * b_cos - shifted_cos * b_sin, size, 1, pad, count_include_pad=True)
        norm = torch.sqrt(real * real + imag * imag)
        some = norm > 1e-12
        norm = norm.clamp_min(1e-12)
        steps.append((torch.where(some, real / norm, torch.ones_like(real)), torch.where(some, imag / norm, torch.zeros_like(imag))))
    return steps[0] + steps[1]


def _powers(cos: Tensor, sin: Tensor, radius: int) -> list[tuple[Tensor, Tensor]]:
    """``(cos, sin)`` of ``k * angle`` for ``k = -radius .. radius`` by complex products."""
    up = [(torch.ones_like(cos), torch.zeros_like(sin))]
    for _ in range(radius):
        c, s = up[-1]
        up.append((c * cos - s * sin, c * sin + s * cos))
    return [(c, -s) for c, s in reversed(up[1:])] + up


def _ramp_rotations(b_cos: Tensor, b_sin: Tensor, size: int) -> tuple[list, list]:
    """``(cos, sin)`` of the rotations by ``-d * step_x`` and by ``-d * step_y`` (``local_phase_step``) for
    ``d = -radius .. radius``: what takes the ramp out of neighbour offset d along x and along y."""
    step_x_cos, step_x_sin, step_y_cos, step_y_sin = local_phase_step(b_cos, b_sin, size)
    return _powers(step_x_cos, -step_x_sin, size // 2), _powers(step_y_cos, -step_y_sin, size // 2)


def compensate_phase_ramp(b_cos: Tensor, b_sin: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """The ``size x size`` neighbours of every pixel (``neighbourhood`` order) with the local phase ramp
    taken out: neighbour ``p + (dy, dx)`` rotated by ``-(dx * step_x + dy * step_y)`` (``local_phase_step``),
    so on a linear ramp every neighbour carries the centre's phase and an average of them does not
    blur the fringe. ``(B, 1, H, W)`` terms -> ``(B, K*K, H, W)`` each."""
    along_x, along_y = _ramp_rotations(b_cos, b_sin, size)
    rot_cos = torch.cat([along_y[dy][0] * along_x[dx][0] - along_y[dy][1] * along_x[dx][1]
                         for dy in range(size) for dx in range(size)], dim=1)
    rot_sin = torch.cat([along_y[dy][0] * along_x[dx][1] + along_y[dy][1] * along_x[dx][0]
                         for dy in range(size) for dx in range(size)], dim=1)
    n_cos, n_sin = neighbourhood(b_cos, size), neighbourhood(b_sin, size)
    return n_cos * rot_cos - n_sin * rot_sin, n_cos * rot_sin + n_sin * rot_cos


def gate_by_amplitude(frames: Tensor, floor: float, amplitude: float = FRINGE_AMPLITUDE) -> Tensor:
    """Ideal fringes ``(B, N, H, W)`` flattened to 0.5 where their amplitude is below ``floor * amplitude``."""
    b_cos, b_sin = harmonic(frames)
    keep = (torch.sqrt(b_cos * b_cos + b_sin * b_sin) >= floor * amplitude).to(frames.dtype)
    return from_harmonic(b_cos * keep, b_sin * keep, frames.shape[1])


def ideal_harmonic(frames: Tensor, keep: Tensor, amplitude: float = FRINGE_AMPLITUDE) -> tuple[Tensor, Tensor]:
    """The harmonic terms of ``frames`` scaled to amplitude ``amplitude`` where ``keep (B, H, W)``, zero elsewhere;
    each ``(B, 1, H, W)``."""
    b_cos, b_sin = harmonic(frames)
    norm = torch.sqrt(b_cos * b_cos + b_sin * b_sin).clamp_min(1e-12)
    gain = keep.unsqueeze(1).to(frames.dtype) * (amplitude / norm)
    return b_cos * gain, b_sin * gain


def ideal_fringes(frames: Tensor, keep: Tensor, amplitude: float = FRINGE_AMPLITUDE) -> Tensor:
    """Ideal fringes with the phase of ``frames`` and amplitude ``amplitude`` where ``keep (B, H, W)``, flat 0.5 elsewhere."""
    return from_harmonic(*ideal_harmonic(frames, keep, amplitude), frames.shape[1])


def normalised_channels(frames: Tensor, full_scale: float = 255.0) -> Tensor:
    """``(B, N + 1, H, W)`` net input that shows a dark fringe as clearly as a bright one: the
    capture's ideal fringes (its phase at amplitude ``FRINGE_AMPLITUDE``, flat where B = 0)
    and ``log1p(B * full_scale) / log1p(full_scale / 2)`` (0 = no modulation, 1 = full swing)."""
    _check(frames, "normalised_channels")
    b_cos, b_sin = harmonic(frames)
    amplitude = torch.sqrt(b_cos * b_cos + b_sin * b_sin)
    gain = FRINGE_AMPLITUDE / amplitude.clamp_min(1e-6 / full_scale)
    unit = from_harmonic(b_cos * gain, b_sin * gain, frames.shape[1])
    level = torch.log1p(amplitude * full_scale) / math.log1p(full_scale / 2)
    return torch.cat((unit, level), dim=1)


def stack_orderings(steps: int) -> list[list[int]]:
    """The ``2N`` orderings of an N-step stack ``I_i = A + B cos(phi + 2 pi i / N)`` that are again an
    N-step stack: the cyclic shifts ``i -> i + k`` (phase ``phi + 2 pi k / N``) and their reversals
    ``i -> k - i`` (phase ``-phi - 2 pi k / N``), each as the frame indices to take; the first is the identity."""
    shifts = [[(i + k) % steps for i in range(steps)] for k in range(steps)]
    return shifts + [[(k - i) % steps for i in range(steps)] for k in range(steps)]
