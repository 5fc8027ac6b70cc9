"""Do no harm: what a restoration may change of the pixels classic decoding already serves.

*Reliable* pixels (``reliable_pixels``) are those classic decoding serves: no frame clipped and
modulation ``B >= min_modulation`` grey levels (and, for a saturation-aware decode, the clipped
pixels its fit serves). On those, the restored frames are the captured ones, with at most a
bounded phase correction (``keep_reliable``):

- ``bound=None``: the captured frames, bit-identical, so classic decoding of those pixels is
  unchanged by the network and by the resampling alike;
- ``bound=NoiseBound(...)``: the captured frames with their phase moved towards the network's
  by at most ``k`` standard deviations of the capture's own phase noise there::

      sigma_I   = sqrt(read_noise^2 + shot_noise * A)          # grey levels, A the pixel's mean level
      sigma_phi = sigma_I * sqrt(2 / N) / B                     # rad, N-step phase noise at modulation B
      phi       = phi_captured + clamp(wrap(phi_net - phi_captured), -k sigma_phi, +k sigma_phi)

  Background and modulation stay the captured ones. Where the capture is bright and well
  modulated ``sigma_phi`` is a few hundredths of a radian and the pixel barely moves; where it is
  dim and noisy the network's denoised phase is taken, but never further from the capture than
  noise of that size explains. A network that invents a phase cannot move a reliable pixel by
  more than ``k sigma_phi``.

Pixels the network restores (clipped or too dark) keep what their clipped frames say: a clipped
frame's true value is at least the clipping level, which bounds the phase a clipped pixel can have
(``consistent_phase_frames``); a restored phase outside those bounds is turned to the nearer bound.
On 3-step twin scans at 256x256 this alone lifts the retention of classic 3-step's right pixels
(clipped ones included) from 98.7 to 99.3 % and removes half a point of wrong points.

Shapes: frames ``(N, H, W)`` float in [0, 1] of full scale; masks ``(H, W)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from src.structured_light.decode import modulation, saturation_aware_fit, saturation_mask
from src.structured_light.phase_refine import CameraNoise, PhaseRefinement, PhaseRefineOptions, phase_noise_std, refine_phase
from src.utils.numbers import is_number

from .components.fringe_space import from_harmonic, harmonic

__all__ = ["NoiseBound", "bounded_phase_frames", "consistent_phase_frames", "keep_reliable", "kept_modulation",
           "phase_noise", "refine_kept_phase", "reliable_pixels"]

SATURATION_LEVEL = 254.0 / 255.0
CEILING_MARGIN = 0.25 / 255.0  # a quarter grey level under the saturation level: float32-safe, never read as clipped


@dataclass(frozen=True)
class NoiseBound:
    """How far the network may move a reliable pixel's phase, in units of the capture's phase noise.

    read_noise: the camera's temporal read noise, grey levels of full scale.
    shot_noise: shot-noise variance per grey level of signal (grey levels^2 per grey level).
    k: the largest correction, in phase-noise standard deviations.
    full_scale: grey levels of full scale (255 for 8-bit captures).
    """

    read_noise: float = 1.0
    shot_noise: float = 0.03
    k: float = 2.0
    full_scale: float = 255.0

    def __post_init__(self) -> None:
        for key in ("read_noise", "shot_noise", "k"):
            value = getattr(self, key)
            if not (is_number(value) and math.isfinite(value) and value >= 0):
                raise ValueError(f"NoiseBound.{key}: expected a finite number >= 0, got {value!r}")
        if not (is_number(self.full_scale) and self.full_scale > 0):
            raise ValueError(f"NoiseBound.full_scale: expected > 0, got {self.full_scale!r}")


def reliable_pixels(frames: Tensor, min_modulation: float, saturation_level: float = SATURATION_LEVEL,
                    full_scale: float = 255.0, fit_clipped: bool = False) -> Tensor:
    """``(N, H, W)`` frames in [0, 1] -> ``(H, W)`` bool: no frame at or above ``saturation_level`` and
    modulation ``>= min_modulation`` grey levels of ``full_scale``: pixels classic decoding serves well.

    ``fit_clipped``: also the clipped pixels that the saturation-aware fit serves (>= 3 unclipped frames,
    fitted modulation ``>= min_modulation``), for a decode that fits them (``DecodeOptions.saturated='fit'``).
    """
    batch = frames[None]
    clipped = saturation_mask(batch, saturation_level)[0]
    keep = (modulation(batch)[0] * full_scale >= float(min_modulation)) & ~clipped
    if fit_clipped and frames.shape[0] > 3:  # 3-step: a clipped pixel has < 3 frames left, nothing to fit
        fit = saturation_aware_fit(batch, saturation_level)
        fitted = (fit.n_used[0] >= 3) & (fit.modulation[0] * full_scale >= float(min_modulation))  # NaN: False
        keep = keep | (clipped & fitted)
    return keep


def phase_noise(frames: Tensor, bound: NoiseBound) -> Tensor:
    """``(N, H, W)`` captured frames -> ``(H, W)`` standard deviation (rad) of their N-step phase
    under the camera noise of ``bound`` (module docstring; ``phase_refine.phase_noise_std``); inf
    where the modulation is 0."""
    return phase_noise_std(frames, CameraNoise(bound.read_noise, bound.shot_noise, bound.full_scale))


def _harmonic(frames: Tensor) -> Tensor:
    """``(N, H, W)`` frames -> ``(H, W)`` complex first harmonic ``b e^{i phi}`` (``fringe_space.harmonic``)."""
    b_cos, b_sin = harmonic(frames[None])
    return torch.complex(b_cos, b_sin)[0, 0]


def _with_harmonic(like: Tensor, z: Tensor) -> Tensor:
    """``(N, H, W)`` frames with the background of ``like`` and the first harmonic ``z (H, W)``."""
    return like.mean(0) - 0.5 + from_harmonic(z.real[None, None], z.imag[None, None], like.shape[0])[0]


def bounded_phase_frames(captured: Tensor, restored: Tensor, bound: NoiseBound,
                         ceiling: float = SATURATION_LEVEL) -> Tensor:
    """``(N, H, W)`` captured frames with their phase moved towards ``restored``'s by at most
    ``bound.k`` phase-noise sigmas; background and modulation are the captured ones. Values stay
    in ``[0, ceiling - CEILING_MARGIN]`` so that an unclipped pixel stays unclipped."""
    captured_z = _harmonic(captured)
    delta = torch.angle(_harmonic(restored) * captured_z.conj())  # wrap(phi_net - phi_captured)
    limit = bound.k * phase_noise(captured, bound)
    step = torch.polar(torch.ones_like(delta), torch.maximum(torch.minimum(delta, limit), -limit))
    return _with_harmonic(captured, captured_z * step).clamp(0.0, ceiling - CEILING_MARGIN)


def consistent_phase_frames(captured: Tensor, restored: Tensor, saturation_level: float = SATURATION_LEVEL) -> Tensor:
    """``(N, H, W)`` restored frames whose phase is brought into the set of phases that the capture allows.

    A clipped frame only says that its true value is at least the clipping level: the true first
    harmonic is ``z0 + sum_k t_k e^{-i d_k}`` (``z0`` the captured frames' harmonic, ``d_k`` the shifts of
    the clipped frames, ``t_k >= 0``), so the true phase lies in the cone spanned by ``z0`` and the
    clipped frames' directions. Where the restored phase lies outside it, the restored fringe is turned
    to the nearer edge of the cone (amplitude kept); inside, and wherever nothing is clipped or the cone
    spans half a turn or more, the restored frames are unchanged.
    """
    steps = captured.shape[0]
    z0, zr = _harmonic(captured), _harmonic(restored)
    clipped = captured >= saturation_level  # (N, H, W)
    theta0 = torch.angle(z0)
    shifts = torch.arange(steps, dtype=captured.dtype, device=captured.device) * (2 * math.pi / steps)
    rel = torch.remainder(-shifts.view(steps, 1, 1) - theta0 + math.pi, 2 * math.pi) - math.pi  # (N, H, W)
    low = torch.where(clipped, rel, torch.zeros_like(rel)).amin(0).clamp(max=0.0)
    high = torch.where(clipped, rel, torch.zeros_like(rel)).amax(0).clamp(min=0.0)
    bounded = clipped.any(0) & (high - low < math.pi) & (z0.abs() > 0)
    offset = torch.angle(zr * torch.polar(torch.ones_like(theta0), -theta0))  # wrap(phi_restored - theta0)
    turn = torch.where(bounded, torch.maximum(torch.minimum(offset, high), low) - offset, torch.zeros_like(offset))
    moved = zr * torch.polar(torch.ones_like(turn), turn)
    return torch.where(bounded[None], _with_harmonic(restored, moved), restored)


def keep_reliable(captured: Tensor, restored: Tensor, min_modulation: float | None,
                  saturation_level: float = SATURATION_LEVEL, fit_clipped: bool = False,
                  bound: NoiseBound | None = None, consistent: bool = True) -> Tensor:
    """``(N, H, W)`` restored frames with the ``captured`` ones put back on ``reliable_pixels`` (none
    when ``min_modulation`` is None), moved towards the restored phase within ``bound`` when given;
    ``consistent``: the other pixels' phase brought into what their clipped frames allow
    (``consistent_phase_frames``)."""
    if min_modulation is None:
        return restored
    if consistent:
        restored = consistent_phase_frames(captured, restored, saturation_level)
    keep = reliable_pixels(captured, min_modulation, saturation_level, fit_clipped=fit_clipped)
    if bound is None:
        return torch.where(keep[None], captured, restored)
    # clipped pixels the saturation-aware fit serves keep their frames as captured: a sinusoid
    # through their clipped values would not be theirs
    clipped = saturation_mask(captured[None], saturation_level)[0]
    bounded = bounded_phase_frames(captured, restored, bound, saturation_level)
    out = torch.where((keep & ~clipped)[None], bounded, restored)
    return torch.where((keep & clipped)[None], captured, out)


def kept_modulation(min_modulation: float, restored: bool, keep_reliable: float | None = None,
                    bounded: bool = False) -> float | None:
    """The modulation (grey levels) from which an unclipped pixel's decoded phase is the capture's own:
    the decode's ``min_modulation``, or with a restoration (``restored``) the higher of it and
    ``keep_reliable``; None where the net's output reaches every pixel (``keep_reliable`` None, or a
    ``bounded`` correction: ``harm_bound``)."""
    if not restored:
        return min_modulation
    if keep_reliable is None or bounded:
        return None
    return max(min_modulation, keep_reliable)


def refine_kept_phase(phase: Tensor, captured: Tensor, min_modulation: float, options: PhaseRefineOptions,
                      saturation_level: float = SATURATION_LEVEL, full_scale: float = 255.0,
                      model_phase: Tensor | None = None) -> PhaseRefinement:
    """``phase_refine.refine_phase`` of the absolute ``phase (H, W)`` on the pixels whose phase is the capture's
    own: ``reliable_pixels`` of the ``captured (N, H, W)`` frames at ``min_modulation`` (what ``keep_reliable``
    keeps as captured), the noise the captured frames' own (``phase_noise_std``). ``model_phase (H, W)``: the
    phase the net's own output decodes to, the second estimate of the agreement rule (``agree_gap``). The
    step count ``N`` sets the harmonic error the refinement takes out (``PhaseRefineOptions.harmonic``)."""
    captured = captured.float()
    eligible = reliable_pixels(captured, min_modulation, saturation_level, full_scale) & torch.isfinite(phase)
    return refine_phase(phase, phase_noise_std(captured, options.camera), eligible, options, other=model_phase,
                        steps=captured.shape[0])
