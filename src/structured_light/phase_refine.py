"""Local-fit phase refinement: a selective denoiser of dim, unclipped pixels' absolute phase.

Where a pixel's fringe is dim, N-step phase noise ``sigma = sigma_I sqrt(2/N) / B`` (``phase_noise_std``)
reaches a tenth of a radian and more, so classic decoding misses the 0.1 rad accuracy tolerance on
most dim pixels although their neighbours measure the same smooth surface. ``refine_phase`` fits,
around each such pixel, a quadratic surface to the absolute phase of its ``(2r+1)^2`` neighbours:

    phi(x, y) ~ c0 + c1 x + c2 y + c3 x^2 + c4 x y + c5 y^2       (x, y: offsets)

by weighted least squares (weights ``1 / (sigma^2 + weight_floor^2)``, below), with the neighbours off by
more than ``residual_cut`` sigma left out (``iterations`` reweighting passes: fringe-order errors, other
surfaces, edges). The fitted value at
the centre, ``c0``, replaces the pixel's phase only where the fit is sure of it:

- the pixel is noisy (``sigma > min_noise``) and the fit is much surer (std ``< max_std`` rad and
  ``< max_std_ratio * sigma``);
- the fit agrees with the pixel (``|c0 - phi| < max_step * sigma``) and with its window (a reduced
  chi-square ``< max_chi2_ratio`` times the scan's median, at least ``min_inliers`` of the
  neighbours kept, optionally residuals whose lag-1 correlation is ``< max_correlation``, as the camera's
  white noise's): a discontinuity or a curved flank that a quadratic does not follow fails it;
- optionally (``check_radius``), a narrower window's fit agrees with it at the pixel, to within
  ``check_sigmas`` of their difference's std (nested least-squares fits of one surface differ with
  variance ``std_narrow^2 - std_wide^2``): a bump or flank smaller than the window, which the wide
  fit flattens and which hides in the noise's chi-square on a dim surface, pulls the two apart;
- the window is full enough and balanced around the pixel (``min_fill`` of it usable, weighted
  centroid within ``max_centroid`` of the radius): near an edge the fit would extrapolate.

Where the full-resolution fit is not sure, the same fit runs on the phase binned 2x2 (``levels``:
block means of four eligible pixels, half the noise per sample, a window twice as wide), evaluated
at the pixel's offset from its block's centre, under the same tests (with ``check_radius``, the
full-resolution fit is the narrower one that the binned fit must agree with).

Given a second, independent estimate of the same phase (``other``: e.g. a restoration network's, which
reads the fringes on both sides of an edge), a pixel where no fit is sure takes the mean of the two
where they agree: the full-resolution fit passes every test but the precision and balance ones (it
agrees with the pixel and its window, the window is full enough), its std is below ``agree_max_std``,
and the other estimate lies within ``agree_gap`` of it. Two estimates that agree to half the
tolerance confirm a fit that, alone, is too loose or extrapolates beside an edge. The precise pixels
(``sigma <= min_noise``, never fitted) take the mean of their own phase and the other estimate where
the two lie within ``agree_gap`` (``agree_precise``): two estimates of about the same precision whose
errors are partly independent (the network reads a pixel's neighbours and is free of the 3-step
decode's harmonic error) average to a smaller error, and a pixel moves by less than ``agree_gap / 2``.

The weights are not the plain ``1 / sigma^2``: a neighbour's phase also carries errors that do not
average out (the 3-step decode's harmonic error; the bias that glare, blooming or interreflection put
on patches of a few pixels, largest beside highlights, where the bright and most precise neighbours
sit). ``weight_floor`` (rad) is added in quadrature to each neighbour's calibrated noise in the
weights, so that a few bright neighbours do not settle a dim pixel's fit alone. The fit's std stays
that of this estimator under the noise model (``(X'WX)^-1 X'W S W X (X'WX)^-1``, ``S`` the noise
variances), so the sureness tests keep their meaning.

The N-step decode's own systematic error is taken out first where it can be measured (``harmonic``,
with the capture's step count): a projector's residual gamma (and any other intensity nonlinearity)
puts a ripple ``a sin(N phi) + b cos(N phi)`` on every pixel's phase, the same over the whole scan.
Its two coefficients are regressed on the residuals of plain fits at spread pixels, bright ones
included, against the two terms passed through the same fits: a quadratic follows part of a ripple
1/N of the fringe long, so the fits run over a window about 0.7 ripple lengths wide (from the
median phase gradient; 9x9 up to 33x33 px), and the regression counts only what they leave. The
terms are evaluated at the phase smoothed over 1.5 px, so that a pixel's own noise is not on both
sides of the regression. Only an amplitude measured to ``HARMONIC_SIGMAS`` standard errors (a
delete-one-tile jackknife over the image), from residuals that keep ``HARMONIC_MIN_SHARE`` of the
terms (not where even the widest window follows the ripple), is taken out, and only from the phase
the fits read: every pixel the fits do not refine keeps its own phase.

The noise model's scale is calibrated on the scan itself: the median reduced chi-square of the
fits is the ratio of the true to the modelled noise variance (``noise_scale`` its square root),
so the thresholds hold for a camera noisier or quieter than ``CameraNoise`` says. A quadratic
follows a plane of phase of any slope, so the fit needs no fringe period. Every other pixel keeps
its phase bit for bit.

Shapes: ``phase``, ``noise`` and ``eligible`` are ``(H, W)``; frames ``(N, H, W)`` in [0, 1].
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from src.utils.numbers import is_int, is_number

from .phase_shift import background, modulation

__all__ = ["CameraNoise", "PhaseRefineOptions", "PhaseRefinement", "phase_noise_std", "refine_phase"]

TERMS = 6  # quadratic surface: 1, x, y, x^2, x y, y^2
CALIBRATION_FITS = 20000  # fits the noise scale is calibrated on: its median's error is well under 1 %
MIN_HARMONIC_FITS = 200  # windows the harmonic error is regressed on, at the least (2 unknowns)
HARMONIC_SIGMAS = 4.0  # the harmonic error is taken out only where its amplitude exceeds this many standard errors
HARMONIC_MIN_SHARE = 0.05  # ... and where the fits leave at least this share of the terms in their residuals
HARMONIC_FITS = 8000  # windows it is regressed on, at the most (evenly spread)
HARMONIC_MAX_RADIUS = 16  # the widest window it is measured over
HARMONIC_TILES = 4  # the jackknife of that standard error leaves out one of 4 x 4 tiles of the image at a time
FIT_DTYPE = torch.float32  # float64 gives the same refined pixels at twice the time (docs/structured_light.md)


@dataclass(frozen=True)
class CameraNoise:
    """Temporal camera noise: ``sigma_I^2 = read_noise^2 + shot_noise * A`` (grey levels of ``full_scale``)."""

    read_noise: float = 1.0
    shot_noise: float = 0.03
    full_scale: float = 255.0

    def __post_init__(self) -> None:
        for key in ("read_noise", "shot_noise"):
            value = getattr(self, key)
            if not (is_number(value) and math.isfinite(value) and value >= 0):
                raise ValueError(f"CameraNoise.{key}: expected a finite number >= 0, got {value!r}")
        if not (is_number(self.full_scale) and self.full_scale > 0):
            raise ValueError(f"CameraNoise.full_scale: expected > 0, got {self.full_scale!r}")


def phase_noise_std(frames: Tensor, noise: CameraNoise = CameraNoise()) -> Tensor:
    """``(N, H, W)`` frames in [0, 1] -> ``(H, W)`` standard deviation (rad) of their N-step phase,
    ``sigma_I sqrt(2 / N) / B``; inf where the modulation is 0."""
    if frames.dim() != 3 or frames.shape[0] < 3:
        raise ValueError(f"phase_noise_std: frames must be (N, H, W) with N >= 3, got {tuple(frames.shape)}")
    batch = frames[None].float()
    level = background(batch)[0] * noise.full_scale
    amplitude = modulation(batch)[0] * noise.full_scale
    sigma = torch.sqrt(noise.read_noise ** 2 + noise.shot_noise * level.clamp_min(0.0))
    return sigma * math.sqrt(2.0 / frames.shape[0]) / amplitude.clamp_min(1e-12)


@dataclass(frozen=True)
class PhaseRefineOptions:
    """What ``refine_phase`` fits and when it trusts the fit (module docstring); ``conf/refine/``.

    enabled: false: ``from_config`` gives None (no refinement; ``refine=none``).
    radius: window half-size r, pixels (window (2r+1)^2).
    min_noise: pixels with a modelled phase noise at most this (rad) keep their phase.
    max_std / max_std_ratio: the fit's own std must be below this (rad) and below this share of the pixel's noise.
    max_step: the largest change, in the pixel's noise sigmas.
    residual_cut: neighbours whose residual exceeds this many of their sigmas are left out of the fit.
    iterations: reweighting passes after the first fit.
    min_inliers: share of the usable neighbours the fit must keep.
    max_chi2_ratio: the window's reduced chi-square at most this times the scan's median.
    max_correlation: the lag-1 correlation of the fit's residuals over adjacent neighbours at most this
        (white noise: about 0); null (the default): no such test.
    check_radius / check_sigmas: the cross-scale test: the fit of a ``(2 check_radius + 1)^2`` window
        (``check_radius < radius``) must agree with the full window's to within ``check_sigmas`` stds of
        their difference, and each binned level's with the level below it; null (the default): no such test.
    min_fill / max_centroid: share of the window that is usable; weighted centroid offset, in radii.
    levels: 1: the full-resolution fit only; L: where no finer fit is sure, also fit the phase binned
        2x2, 4x4, ... 2^(L-1) (block means over a window as many times wider, at 1 / block side the noise
        per sample), under the same tests.
    agree_gap / agree_max_std: with a second estimate (``refine_phase(other=...)``): where no fit is sure,
        the mean of the full-resolution fit and the other estimate where they differ by less than
        ``agree_gap`` (rad), the fit's std is below ``agree_max_std`` (rad) and it passes every other
        test but ``max_std``, ``max_std_ratio`` and ``max_centroid``; ``agree_gap: null``: never.
    agree_precise: with a second estimate and ``agree_gap``, also the mean of a precise pixel's own phase
        (modelled noise ``<= min_noise``) and the other estimate where they differ by less than ``agree_gap``.
    weight_floor: rad, added in quadrature to each neighbour's calibrated noise in the fit's weights
        (``1 / (sigma^2 + weight_floor^2)``; module docstring); 0: weights ``1 / sigma^2``.
    harmonic: with the capture's step count (``refine_phase(steps=...)``), estimate the N-step decode's
        harmonic phase error (``a sin(N phi) + b cos(N phi)``: residual projector gamma) from the fits'
        residuals and take it out of the phase the fits read (module docstring).
    camera: the noise model of ``phase_noise_std`` (its scale is calibrated on the scan).
    chunk: centre pixels fitted at once (memory: about 3 KB each).
    """

    enabled: bool = True
    radius: int = 4
    min_noise: float = 0.03
    max_std: float = 0.0356  # 0.1 rad / 2.81: a refined pixel is within 0.1 rad with 99.5 % probability
    max_std_ratio: float = 0.5
    max_step: float = 3.0
    residual_cut: float = 3.0
    iterations: int = 2
    min_inliers: float = 0.9
    max_chi2_ratio: float = 1.5
    min_fill: float = 0.6
    max_centroid: float = 0.35
    levels: int = 2
    max_correlation: float | None = None  # 0.2: white noise is about 0 +- 0.08 over a 9x9 window's 144 pairs
    check_radius: int | None = None
    check_sigmas: float = 2.0
    agree_gap: float | None = 0.05  # half the 0.1 rad tolerance
    agree_max_std: float = 0.05
    agree_precise: bool = True
    weight_floor: float = 0.15
    harmonic: bool = True
    camera: CameraNoise = CameraNoise()
    chunk: int = 16384

    def __post_init__(self) -> None:
        if not isinstance(self.camera, CameraNoise):
            raise ValueError(f"PhaseRefineOptions.camera: expected a CameraNoise, got {self.camera!r}")
        for key in ("enabled", "agree_precise", "harmonic"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"PhaseRefineOptions.{key}: expected true or false, got {getattr(self, key)!r}")
        if not (is_int(self.radius) and 1 <= self.radius <= 16):
            raise ValueError(f"PhaseRefineOptions.radius: expected an int in [1, 16], got {self.radius!r}")
        if not (is_int(self.levels) and 1 <= self.levels <= 6):
            raise ValueError(f"PhaseRefineOptions.levels: expected an int in [1, 6], got {self.levels!r}")
        if not (is_int(self.iterations) and self.iterations >= 0):
            raise ValueError(f"PhaseRefineOptions.iterations: expected an int >= 0, got {self.iterations!r}")
        if not (is_int(self.chunk) and self.chunk >= 1):
            raise ValueError(f"PhaseRefineOptions.chunk: expected an int >= 1, got {self.chunk!r}")
        if self.check_radius is not None and not (is_int(self.check_radius) and 1 <= self.check_radius < self.radius):
            raise ValueError(f"PhaseRefineOptions.check_radius: expected null or an int in [1, radius - 1 = "
                             f"{self.radius - 1}], got {self.check_radius!r}")
        if self.max_correlation is not None and not (is_number(self.max_correlation) and -1 < self.max_correlation <= 1):
            raise ValueError(f"PhaseRefineOptions.max_correlation: expected null or a number in (-1, 1], "
                             f"got {self.max_correlation!r}")
        if self.agree_gap is not None and not (is_number(self.agree_gap) and math.isfinite(self.agree_gap)
                                               and self.agree_gap > 0):
            raise ValueError(f"PhaseRefineOptions.agree_gap: expected null or a finite number > 0, got {self.agree_gap!r}")
        for key in ("min_noise", "max_std", "max_std_ratio", "max_step", "residual_cut", "max_chi2_ratio",
                    "max_centroid", "agree_max_std", "check_sigmas"):
            value = getattr(self, key)
            if not (is_number(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"PhaseRefineOptions.{key}: expected a finite number > 0, got {value!r}")
        if not (is_number(self.weight_floor) and math.isfinite(self.weight_floor) and 0 <= self.weight_floor <= 10):
            raise ValueError(f"PhaseRefineOptions.weight_floor: expected a number in [0, 10] (rad), got {self.weight_floor!r}")
        for key in ("min_inliers", "min_fill"):
            value = getattr(self, key)
            if not (is_number(value) and 0 <= value <= 1):
                raise ValueError(f"PhaseRefineOptions.{key}: expected a share in [0, 1], got {value!r}")

    @classmethod
    def from_config(cls, config: "PhaseRefineOptions | Mapping[str, Any] | None",
                    name: str = "refine") -> "PhaseRefineOptions | None":
        """Options from a ``conf/refine/`` mapping; None for ``None`` or ``enabled: false``. ``_target_``, when
        given, must name this class; an unknown key raises ``ValueError`` naming ``name.key``."""
        if config is None or isinstance(config, cls):
            return config if config is None or config.enabled else None
        if not isinstance(config, Mapping):
            raise TypeError(f"{name}: expected a mapping of PhaseRefineOptions fields, got {type(config).__name__}")
        target = config.get("_target_")
        if target is not None and str(target).rsplit(".", 1)[-1] != cls.__name__:
            raise ValueError(f"{name}._target_: expected {cls.__module__}.{cls.__name__}, got {target!r}")
        values = {str(k): v for k, v in config.items() if k != "_target_"}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{name}.{unknown[0]}: unknown refine option; expected one of {sorted(known)}")
        camera = values.get("camera")
        if camera is not None and not isinstance(camera, CameraNoise):
            if not isinstance(camera, Mapping):
                raise ValueError(f"{name}.camera: expected a mapping of {sorted(CameraNoise.__dataclass_fields__)}")
            extra = sorted(set(camera) - set(CameraNoise.__dataclass_fields__))
            if extra:
                raise ValueError(f"{name}.camera.{extra[0]}: unknown key; expected one of "
                                 f"{sorted(CameraNoise.__dataclass_fields__)}")
        try:
            if camera is not None and not isinstance(camera, CameraNoise):
                values["camera"] = CameraNoise(**{str(k): v for k, v in camera.items()})
            options = cls(**values)
        except ValueError as err:
            raise ValueError(str(err).replace("PhaseRefineOptions.", f"{name}.").replace("CameraNoise.", f"{name}.camera.")) from None
        return options if options.enabled else None

    def to_dict(self) -> dict[str, Any]:
        """Plain field values (what ``summary.json`` records)."""
        return dataclasses.asdict(self)


@dataclass
class PhaseRefinement:
    """What ``refine_phase`` did: the ``phase (H, W)``, the ``refined (H, W)`` pixels (all it changed), of
    them the ``agreed (H, W)`` ones (the mean of the other estimate and the fit or, on a precise pixel,
    its own phase), the calibrated ``noise_scale`` (true / modelled phase noise) and the ``harmonic``
    error taken out of the phase the fits read (``PhaseRefineOptions.harmonic``)."""

    phase: Tensor
    refined: Tensor
    agreed: Tensor
    noise_scale: float
    harmonic: tuple[float, float] | None = None  # (a, b) rad of a sin(N phi) + b cos(N phi); None: not estimated


def _window(radius: int) -> tuple[Tensor, Tensor, Tensor]:
    """``(dy, dx)`` integer offsets ``(M,)`` and the quadratic terms ``(TERMS, M)`` in radius units."""
    d = torch.arange(-radius, radius + 1)
    dy, dx = (t.reshape(-1) for t in torch.meshgrid(d, d, indexing="ij"))
    x, y = dx.to(FIT_DTYPE) / radius, dy.to(FIT_DTYPE) / radius
    return dy, dx, torch.stack([torch.ones_like(x), x, y, x * x, x * y, y * y])


def _fit_chunk(values: Tensor, sigmas: Tensor, weights0: Tensor, terms: Tensor, cut: float, iterations: int,
               correlation: bool = False, floored: bool = False) -> dict:
    """Weighted quadratic fits of ``values (P, M)`` (phase minus the centre's), refitted ``iterations`` times
    without the neighbours whose residual exceeds ``cut`` modelled sigmas -> per-centre stats, with the
    coefficients ``coef (P, TERMS)`` and their covariance ``inverse (P, TERMS, TERMS)`` under the noise
    ``sigmas``: the inverse normal matrix where the weights are ``1 / sigmas^2``; with ``floored`` weights
    (any others), the sandwich ``N^-1 (X' W S W X) N^-1``.

    A centre whose neighbours kept are the ones its last fit used has converged: refitting it would solve
    the same system again, so only the others are refitted (most windows have no neighbour to leave out)."""
    products = (terms[:, None] * terms[None]).reshape(TERMS * TERMS, -1).T  # (M, 36): the normal matrix's terms

    def solve(weights: Tensor, values: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        normal = (weights @ products).view(-1, TERMS, TERMS)
        diagonal = normal.diagonal(dim1=1, dim2=2)
        diagonal.add_(1e-6 * diagonal.mean(1, keepdim=True) + 1e-30)  # a whisker of ridge: float32-safe
        rhs = ((weights * values) @ terms.T)[..., None]
        identity = torch.eye(TERMS, dtype=values.dtype).expand(values.shape[0], TERMS, TERMS)
        solution, info = torch.linalg.solve_ex(normal, torch.cat([rhs, identity], 2))
        ok = (info == 0) & torch.isfinite(solution).all(2).all(1)  # a window too thin to fit is left alone
        solution = torch.where(ok[:, None, None], solution, torch.zeros_like(solution))
        return solution[..., 0], solution[..., 1:], ok

    coef, inverse, solved = solve(weights0, values)
    residual = (values - coef @ terms) / sigmas
    within = residual.abs() < cut
    weights, active = weights0, torch.zeros(0, dtype=torch.long)
    if iterations > 0:
        kept = torch.where(within, weights0, 0.0)
        active = torch.nonzero((kept != weights0).any(1)).squeeze(1)
        if active.numel():
            weights = weights0.clone()
            weights[active] = kept[active]
    for step in range(1, iterations + 1):
        if active.numel() == 0:
            break
        w, v = weights[active], values[active]
        coef[active], inverse[active], solved[active] = solve(w, v)
        residual[active] = moved = (v - coef[active] @ terms) / sigmas[active]
        within[active] = inside = moved.abs() < cut
        if step < iterations:
            kept = torch.where(inside, weights0[active], 0.0)
            changed = (kept != w).any(1)
            active = active[changed]
            weights[active] = kept[changed]
    if floored:  # weights other than 1 / sigma^2: the estimator's covariance under the noise itself
        noise = ((weights.square() * sigmas.square()) @ products).view(-1, TERMS, TERMS)
        inverse = inverse @ noise @ inverse
    inlier = (weights0 > 0) & within
    used = inlier & (weights > 0)
    n_used, n_usable = used.sum(1), (weights0 > 0).sum(1)
    total = weights0.sum(1).clamp_min(torch.finfo(values.dtype).tiny)
    x, y = terms[1], terms[2]
    stats = {
        "coef": coef,
        "inverse": inverse,
        "chi2": torch.where(used, residual.square(), 0.0).sum(1) / (n_used - TERMS).clamp_min(1),
        "inliers": n_used / n_usable.clamp_min(1),
        "fill": n_usable.to(values.dtype) / values.shape[1],
        "centroid": torch.hypot(weights0 @ x / total, weights0 @ y / total),
        "enough": (n_used > TERMS) & solved,
    }
    if correlation:  # only where a test reads it: it costs a pass over every window's pairs
        stats["correlation"] = _residual_correlation(torch.where(used, residual, 0.0), used)
    return stats


def _residual_correlation(residual: Tensor, used: Tensor) -> Tensor:
    """Lag-1 correlation ``(P,)`` of the fits' normalised residuals ``(P, M)`` (0 where not ``used``) over
    the pairs of horizontally or vertically adjacent neighbours both used: about 0 for the camera's
    white noise, near 1 where a bias that the quadratic does not follow (glare, blooming, interreflection,
    a fringe-locked harmonic) moves whole runs of neighbours together."""
    side = math.isqrt(residual.shape[1])
    grid = torch.arange(residual.shape[1]).view(side, side)
    first = torch.cat([grid[:, :-1].reshape(-1), grid[:-1, :].reshape(-1)])
    second = torch.cat([grid[:, 1:].reshape(-1), grid[1:, :].reshape(-1)])
    pairs = (used[:, first] & used[:, second]).sum(1).clamp_min(1)
    lagged = (residual[:, first] * residual[:, second]).sum(1) / pairs
    spread = residual.square().sum(1) / used.sum(1).clamp_min(1)
    return lagged / spread.clamp_min(torch.finfo(residual.dtype).tiny)


def _at(coef: Tensor, inverse: Tensor, at: Tensor) -> tuple[Tensor, Tensor]:
    """The fitted surface at ``at (P, TERMS)`` (its terms) -> ``(value, std)`` under the fit's covariance."""
    value = (coef * at).sum(1)
    variance = (at * (inverse @ at[..., None])[..., 0]).sum(1)
    return value, variance.clamp_min(0).sqrt()


def _fit_all(phase: Tensor, noise: Tensor, eligible: Tensor, centres: Tensor, opts: PhaseRefineOptions,
             cut: float, iterations: int, floor: float = 0.0) -> dict:
    """``_fit_chunk`` over the flat ``centres`` in chunks; neighbours gathered from the padded maps.
    ``eligible``: the usable pixels, their phase finite and their noise finite and > 0; ``floor``: added in
    quadrature to ``noise`` in the weights, in its (modelled) units: ``weight_floor / noise_scale``."""
    r = opts.radius
    height, width = phase.shape
    dy, dx, terms = _window(r)
    padded_w = width + 2 * r
    pad = lambda t, fill: torch.nn.functional.pad(t[None, None], (r, r, r, r), value=fill)[0, 0].reshape(-1)  # noqa: E731
    values = pad(torch.where(eligible, phase, 0.0).to(FIT_DTYPE), 0.0)
    sigmas = pad(torch.where(eligible, noise, 1.0).to(FIT_DTYPE), 1.0)
    sigma = noise.to(FIT_DTYPE).clamp_min(1e-6)
    inverse_variance = sigma ** -2 if floor == 0 else (sigma.square() + floor * floor).reciprocal()
    weights = pad(torch.where(eligible, inverse_variance, 0.0), 0.0)
    offsets = dy * padded_w + dx
    rows, cols = centres // width, centres % width
    flat = (rows + r) * padded_w + (cols + r)
    if values.numel() < 2 ** 31:  # int32 indices: half the memory traffic of the gathers
        offsets, flat = offsets.to(torch.int32), flat.to(torch.int32)
    parts: dict[str, list[Tensor]] = {}
    for start in range(0, flat.numel(), opts.chunk):
        index = flat[start:start + opts.chunk, None] + offsets[None]
        gather = lambda t: t.index_select(0, index.view(-1)).view(index.shape)  # noqa: E731 (faster than t[index])
        centre = values[flat[start:start + opts.chunk]]
        stats = _fit_chunk(gather(values) - centre[:, None], gather(sigmas), gather(weights), terms, cut, iterations,
                           correlation=opts.max_correlation is not None, floored=floor > 0)
        stats["coef"][:, 0] += centre
        for key, value in stats.items():
            parts.setdefault(key, []).append(value)
    return {key: torch.cat(value) for key, value in parts.items()}


def _fit_calibrated(phase: Tensor, noise: Tensor, eligible: Tensor, centres: Tensor, opts: PhaseRefineOptions,
                    scale: float) -> dict:
    """``_fit_all`` with the residual cut and the weight floor of ``opts`` under the calibrated ``scale``
    (true / modelled noise): the fits every sureness test reads."""
    return _fit_all(phase, noise, eligible, centres, opts, opts.residual_cut * scale, opts.iterations,
                    opts.weight_floor / scale)


def _noise_scale(phase: Tensor, noise: Tensor, eligible: Tensor, centres: Tensor, opts: PhaseRefineOptions) -> float:
    """True over modelled phase noise: the root of the median reduced chi-square of plain fits (no
    neighbour left out, so the cut cannot bias it) at up to ``CALIBRATION_FITS`` evenly spread centres."""
    step = max(1, centres.numel() // CALIBRATION_FITS)
    fit = _fit_all(phase, noise, eligible, centres[::step], opts, math.inf, 0)
    chi2 = fit["chi2"][fit["enough"] & (fit["fill"] >= opts.min_fill)]
    ratio = float(chi2.median()) if chi2.numel() else math.nan
    return math.sqrt(ratio) if math.isfinite(ratio) and ratio > 0 else 1.0


def _harmonic_terms(phase: Tensor, steps: int) -> Tensor:
    """``(..., 2)`` terms ``sin(N phi), cos(N phi)`` of the N-step decode's harmonic phase error."""
    return torch.stack([torch.sin(steps * phase), torch.cos(steps * phase)], -1)


def _smoothed(phase: Tensor, eligible: Tensor, sigma: float = 1.5) -> Tensor:
    """``phase (H, W)`` blurred by a Gaussian of ``sigma`` px over the ``eligible`` pixels alone (0 elsewhere)."""
    radius = max(1, math.ceil(3 * sigma))
    kernel = torch.exp(-0.5 * (torch.arange(-radius, radius + 1, dtype=FIT_DTYPE) / sigma) ** 2)
    conv2d = torch.nn.functional.conv2d
    maps = torch.stack([torch.where(eligible, phase, 0.0).to(FIT_DTYPE), eligible.to(FIT_DTYPE)])[:, None]
    maps = conv2d(conv2d(maps, kernel.view(1, 1, 1, -1), padding=(0, radius)), kernel.view(1, 1, -1, 1), padding=(radius, 0))
    total, weight = maps[:, 0]
    return torch.where(eligible, total / weight.clamp_min(1e-12), 0.0)


def _jackknife_error(x: Tensor, y: Tensor, pixels: Tensor, shape: tuple[int, int], coef: Tensor) -> float:
    """Standard error of the amplitude ``|coef|`` of the least squares ``x (P, 2) coef ~ y (P,)``, by the
    delete-one-tile jackknife over ``HARMONIC_TILES x HARMONIC_TILES`` tiles of the image (``pixels``: the
    flat index of each row): neighbouring windows share their neighbours' noise, and a bias that only
    some of the scan carries (glare, interreflection) should not pass for the projector's ripple;
    inf with fewer than 4 tiles."""
    height, width = shape
    tile = (pixels // width) * HARMONIC_TILES // height * HARMONIC_TILES + (pixels % width) * HARMONIC_TILES // width
    normal = torch.zeros(HARMONIC_TILES ** 2, 2, 2, dtype=x.dtype).index_add_(0, tile, x[:, :, None] * x[:, None, :])
    moment = torch.zeros(HARMONIC_TILES ** 2, 2, dtype=x.dtype).index_add_(0, tile, x * y[:, None])
    filled = torch.bincount(tile, minlength=HARMONIC_TILES ** 2) > 0
    if int(filled.sum()) < 4:
        return math.inf
    normal, moment = normal[filled], moment[filled]
    left_out = torch.linalg.lstsq(normal.sum(0) - normal, (moment.sum(0) - moment)[..., None]).solution[..., 0]
    count = left_out.shape[0]
    direction = coef / coef.norm().clamp_min(1e-12)
    spread = (left_out - left_out.mean(0)) @ direction
    return math.sqrt((count - 1) / count * float(spread.square().sum()))


def _ripple_window(phase: Tensor, eligible: Tensor, opts: PhaseRefineOptions, steps: int) -> PhaseRefineOptions:
    """``opts`` with the window the harmonic error is measured over: about 0.7 of the ripple's length
    ``2 pi / (N |grad phi|)`` (median phase gradient over adjacent eligible pixels), at least the
    refinement's own radius and at most ``HARMONIC_MAX_RADIUS``, so that the fits leave most of a long
    fringe's ripple in their residuals."""
    along = [(phase[:, 1:] - phase[:, :-1])[eligible[:, 1:] & eligible[:, :-1]],
             (phase[1:] - phase[:-1])[eligible[1:] & eligible[:-1]]]
    if min(a.numel() for a in along) == 0:
        return opts
    gradient = math.hypot(*(float(a.abs().median()) for a in along))
    ripple = 2 * math.pi / (steps * gradient) if gradient > 0 else math.inf
    radius = int(min(HARMONIC_MAX_RADIUS, max(opts.radius, round(0.7 * ripple))))
    return dataclasses.replace(opts, radius=radius, max_correlation=None,
                               chunk=max(1, opts.chunk * (2 * opts.radius + 1) ** 2 // (2 * radius + 1) ** 2))


def _harmonic_error(phase: Tensor, noise: Tensor, eligible: Tensor, opts: PhaseRefineOptions, scale: float,
                    steps: int) -> tuple[float, float] | None:
    """``(a, b)`` rad of the error ``a sin(N phi) + b cos(N phi)`` (N = ``steps``) in ``phase (H, W)``, or None
    where it is not measured (module docstring).

    Regressed on the residuals ``phi - fit`` at up to ``HARMONIC_FITS`` evenly spread eligible pixels, bright
    ones included (their error is mostly this ripple), of plain linear fits over the ``_ripple_window``
    (no neighbour left out and no sureness test: a test that reads the centre's residual would select on
    the ripple itself), against the two terms minus their own fitted values (the part of the ripple the
    quadratic does not follow). Windows the error model does not describe (edges, fringe-order errors)
    are trimmed by their regression residual."""
    pixels = torch.nonzero(eligible.reshape(-1)).squeeze(1)
    chosen = pixels[::max(1, pixels.numel() // HARMONIC_FITS)]
    floor = opts.weight_floor / scale
    opts = _ripple_window(phase, eligible, opts, steps)
    zero = torch.zeros(chosen.numel(), dtype=FIT_DTYPE)
    at = _terms_at(zero, zero)

    def residual(values: Tensor) -> tuple[Tensor, Tensor]:
        fit = _fit_all(values, noise, eligible, chosen, opts, math.inf, 0, floor)
        value, _ = _at(fit["coef"], fit["inverse"], at)
        return values.reshape(-1)[chosen].to(FIT_DTYPE) - value, fit["enough"] & (fit["fill"] >= opts.min_fill)

    target, usable = residual(phase)
    terms = _harmonic_terms(_smoothed(phase, eligible), steps)
    design = torch.stack([residual(terms[..., k])[0] for k in range(2)], 1)
    sigma = noise.reshape(-1)[chosen].to(FIT_DTYPE) * scale
    weight = (sigma.square() + opts.weight_floor ** 2).rsqrt()
    weighted_design, weighted_target = design * weight[:, None], target * weight
    fitted = _robust_regression(weighted_design, weighted_target,
                                usable & torch.isfinite(target) & torch.isfinite(design).all(1))
    if fitted is None:
        return None
    coef, used = fitted
    x, y = weighted_design[used].double(), weighted_target[used].double()
    # where the window follows the ripple (a fringe far longer than the widest window) the terms' residuals
    # are a sliver of the terms, and the surface's own shape outweighs the ripple in the regression
    raw = (terms.reshape(-1, 2)[chosen][used] * weight[used, None]).double()
    if float(x.square().sum() / raw.square().sum().clamp_min(1e-30)) < HARMONIC_MIN_SHARE:
        return None
    amplitude = float(coef.norm())
    if not amplitude > HARMONIC_SIGMAS * _jackknife_error(x, y, chosen[used], phase.shape, coef):
        return None
    return float(coef[0]), float(coef[1])


def _robust_regression(design: Tensor, target: Tensor, keep: Tensor) -> tuple[Tensor, Tensor] | None:
    """``(coef (2,), rows used (P,))`` of the least squares ``design (P, 2) coef ~ target (P,)`` over the ``keep``
    rows, refitted twice without the rows off by more than 4 robust sigmas; None (or a non-finite fit)
    with fewer than ``MIN_HARMONIC_FITS`` rows."""
    coef, used = None, keep
    for _ in range(3):
        if int(keep.sum()) < MIN_HARMONIC_FITS:
            return None
        used = keep
        coef = torch.linalg.lstsq(design[used].double(), target[used].double()[:, None]).solution[:, 0]
        misfit = (target - design @ coef.to(design.dtype)).abs()
        keep = keep & (misfit < 4 * 1.4826 * misfit[keep].median())
    return (coef, used) if bool(torch.isfinite(coef).all()) else None


def _precise(fit: dict, std: Tensor, sigma: Tensor, opts: PhaseRefineOptions) -> Tensor:
    """The sureness tests that ``_consistent`` leaves out: the pixel is noisy (calibrated ``sigma``), the
    fit's calibrated ``std`` is small against the tolerance and against ``sigma``, its window is balanced."""
    return ((sigma > opts.min_noise) & (std < opts.max_std) & (std < opts.max_std_ratio * sigma)
            & (fit["centroid"] < opts.max_centroid))


def _consistent(fit: dict, at: Tensor, scale: float, sigma: Tensor, centre: Tensor, pixel_scale: float,
                opts: PhaseRefineOptions) -> tuple[Tensor, Tensor, Tensor]:
    """``(value, std, consistent)``: the fits at ``at``, their calibrated std, and whether each agrees with
    its pixel and window and has a window full enough (every sureness test but ``_precise``'s)."""
    value, std = _at(fit["coef"], fit["inverse"], at)
    consistent = (fit["enough"] & ((value - centre).abs() < opts.max_step * sigma * pixel_scale)
                  & (fit["inliers"] >= opts.min_inliers) & (fit["chi2"] < opts.max_chi2_ratio * scale * scale)
                  & (fit["fill"] >= opts.min_fill))
    if opts.max_correlation is not None:
        consistent &= fit["correlation"] < opts.max_correlation
    return value, std * scale, consistent


def _scales_agree(wide: Tensor, wide_std: Tensor, narrow: Tensor, narrow_std: Tensor, sigmas: float) -> Tensor:
    """Whether a wide window's fit agrees with a narrower one's at the same pixel (calibrated stds): nested
    least-squares estimates of one surface differ with variance ``narrow_std^2 - wide_std^2``, so a gap of more
    than ``sigmas`` of that is a shape the wide window's quadratic does not follow."""
    spread = (narrow_std.square() - wide_std.square()).clamp_min(torch.finfo(wide.dtype).tiny).sqrt()
    return torch.isfinite(narrow) & ((wide - narrow).abs() < sigmas * spread)


def _narrow_fit(phase: Tensor, noise: Tensor, eligible: Tensor, centres: Tensor, scale: float,
                opts: PhaseRefineOptions) -> tuple[Tensor, Tensor]:
    """``(value, std)`` ``(P,)`` of the ``check_radius`` window's fits at ``centres`` (NaN where it cannot fit)."""
    if centres.numel() == 0:
        empty = torch.zeros(0, dtype=FIT_DTYPE)
        return empty, empty
    # only the fit's value and std are read: no residual correlation to compute
    narrow = dataclasses.replace(opts, radius=opts.check_radius, check_radius=None, max_correlation=None)
    fit = _fit_calibrated(phase, noise, eligible, centres, narrow, scale)
    zero = torch.zeros(centres.numel(), dtype=FIT_DTYPE)
    value, std = _at(fit["coef"], fit["inverse"], _terms_at(zero, zero))
    value = torch.where(fit["enough"], value, torch.full_like(value, math.nan))
    return value, std * scale


def _terms_at(ox: Tensor, oy: Tensor) -> Tensor:
    """Quadratic terms ``(P, TERMS)`` at offsets ``ox, oy (P,)`` (radius units)."""
    return torch.stack([torch.ones_like(ox), ox, oy, ox * ox, ox * oy, oy * oy], 1)


def _binned(phase: Tensor, noise: Tensor, eligible: Tensor, factor: int) -> tuple[Tensor, Tensor, Tensor]:
    """``factor x factor`` blocks whose pixels are all eligible -> their mean phase, its noise and eligibility
    ``(H // factor, W // factor)``. A plain mean: its sample sits at the block's centre whatever the pixels'
    noise (a weighted one would not)."""
    h, w, n = phase.shape[0] // factor, phase.shape[1] // factor, factor * factor
    block = lambda t: t[: factor * h, : factor * w].reshape(h, factor, w, factor)  # noqa: E731
    ok = block(eligible).all(3).all(1)
    mean = block(torch.where(eligible, phase, 0.0)).sum((1, 3)) / n
    spread = block(torch.where(eligible, noise, 0.0).square()).sum((1, 3)).sqrt() / n
    return torch.where(ok, mean, float("nan")), torch.where(ok, spread, float("inf")), ok


def _coarse(phase: Tensor, noise: Tensor, eligible: Tensor, pixels: Tensor, factor: int, pixel_scale: float,
            opts: PhaseRefineOptions) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The fits of the ``factor``-binned map (a window ``factor`` times as wide, 1 / factor the noise per
    sample) for the flat ``pixels`` -> ``(pixels, value, std, sure)`` of those it covers (``std``: calibrated)."""
    width = phase.shape[1]
    phase_b, noise_b, eligible_b = _binned(phase, noise, eligible, factor)
    rows, cols = pixels // width, pixels % width
    inside = (rows < factor * phase_b.shape[0]) & (cols < factor * phase_b.shape[1])
    pixels, rows, cols = pixels[inside], rows[inside], cols[inside]
    cells = (rows // factor) * phase_b.shape[1] + cols // factor
    covered = eligible_b.reshape(-1)[cells]
    pixels, rows, cols, cells = pixels[covered], rows[covered], cols[covered], cells[covered]
    empty = torch.zeros(0, dtype=FIT_DTYPE)
    if pixels.numel() == 0:
        return pixels, empty, empty, torch.zeros(0, dtype=torch.bool)
    scale = _noise_scale(phase_b, noise_b, eligible_b, torch.nonzero(eligible_b.reshape(-1)).squeeze(1), opts)
    unique, which = torch.unique(cells, return_inverse=True)
    fit = _fit_calibrated(phase_b, noise_b, eligible_b, unique, opts, scale)
    fit = {key: value[which] for key, value in fit.items()}
    # a pixel's centre lies off its block's centre by a fraction of a block, in block-radius units
    centre_of_block = (factor - 1) / 2
    ox = ((cols % factor).to(FIT_DTYPE) - centre_of_block) / (factor * opts.radius)
    oy = ((rows % factor).to(FIT_DTYPE) - centre_of_block) / (factor * opts.radius)
    sigma, centre = noise.reshape(-1)[pixels].to(FIT_DTYPE), phase.reshape(-1)[pixels].to(FIT_DTYPE)
    value, std, consistent = _consistent(fit, _terms_at(ox, oy), scale, sigma, centre, pixel_scale, opts)
    return pixels, value, std, consistent & _precise(fit, std, sigma * pixel_scale, opts)


def _agree_precise(out: Tensor, other: Tensor, precise: Tensor, gap: float, refined: Tensor, agreed: Tensor) -> None:
    """In place on flat ``out``: the ``precise`` pixels within ``gap`` of ``other`` take the mean of the two."""
    pixels = torch.nonzero(precise).squeeze(1)
    first, second = out[pixels], other[pixels].to(out.dtype)
    agree = torch.isfinite(second) & ((second - first).abs() < gap)
    out[pixels[agree]] = (first[agree] + second[agree]) / 2
    refined[pixels[agree]] = agreed[pixels[agree]] = True


def refine_phase(phase: Tensor, noise: Tensor, eligible: Tensor,
                 options: PhaseRefineOptions = PhaseRefineOptions(), other: Tensor | None = None,
                 steps: int | None = None) -> PhaseRefinement:
    """Refine the absolute ``phase (H, W)`` (rad, NaN where none) of the noisy ``eligible (H, W)`` pixels
    by local quadratic fits over eligible neighbours (module docstring).

    ``noise (H, W)``: each pixel's modelled phase std, rad (``phase_noise_std`` of the captured frames);
    ``eligible``: the pixels whose phase is the capture's own measurement (e.g. unclipped with enough
    modulation); only they are fitted and only they are changed.
    ``other (H, W)``: a second, independent estimate of the absolute phase (rad, NaN where none), e.g. the
    phase a restoration network's output decodes to; where no fit is sure, the agreement rule
    (``agree_gap``) may take the mean of the fit and it, and a precise pixel the mean of its phase and it
    (``agree_precise``).
    ``steps``: the phase-shift step count N of the capture; with ``options.harmonic``, the N-step decode's
    harmonic error is estimated and taken out of the phase the fits read (the pixels no fit refines keep
    their phase as given); None: no such step.
    """
    if steps is not None and not (is_int(steps) and steps >= 3):
        raise ValueError(f"refine_phase: steps must be null or an int >= 3 (the capture's phase-shift steps), got {steps!r}")
    tensors = (("phase", phase), ("noise", noise), ("eligible", eligible)) + ((("other", other),) if other is not None else ())
    for name, tensor in tensors:
        if tensor.dim() != 2:
            raise ValueError(f"refine_phase: {name} must be (H, W), got {tuple(tensor.shape)}")
        if tensor.shape != phase.shape:
            raise ValueError(f"refine_phase: phase {tuple(phase.shape)} and {name} {tuple(tensor.shape)} must have one shape")
    if eligible.dtype != torch.bool:
        raise ValueError(f"refine_phase: eligible must be a bool mask, got {eligible.dtype}")
    eligible = eligible & torch.isfinite(phase) & torch.isfinite(noise) & (noise > 0)
    candidates = eligible & (noise > options.min_noise)
    centres = torch.nonzero(candidates.reshape(-1)).squeeze(1)
    out, refined = phase.clone().reshape(-1), torch.zeros(phase.numel(), dtype=torch.bool)
    agreed = torch.zeros_like(refined)
    if other is not None and options.agree_gap is not None and options.agree_precise:
        _agree_precise(out, other.reshape(-1), (eligible & ~candidates).reshape(-1), options.agree_gap, refined, agreed)
    if centres.numel() == 0:
        return PhaseRefinement(out.view(phase.shape), refined.view(phase.shape), agreed.view(phase.shape), float("nan"))
    scale = _noise_scale(phase, noise, eligible, centres, options)
    harmonic = None
    if steps is not None and options.harmonic:
        harmonic = _harmonic_error(phase, noise, eligible, options, scale, steps)
        if harmonic is not None:  # the fits read the phase without it; out keeps the pixels' own
            ripple = _harmonic_terms(phase.to(FIT_DTYPE), steps) @ torch.tensor(harmonic, dtype=FIT_DTYPE)
            phase = torch.where(eligible, phase - ripple.to(phase.dtype), phase)
            scale = _noise_scale(phase, noise, eligible, centres, options)
    fit = _fit_calibrated(phase, noise, eligible, centres, options, scale)
    sigma, centre = noise.reshape(-1)[centres].to(FIT_DTYPE), phase.reshape(-1)[centres].to(FIT_DTYPE)
    zero = torch.zeros(centres.numel(), dtype=FIT_DTYPE)
    at = _terms_at(zero, zero)
    # the sureness tests, their parts kept for the agreement rule below
    value, std, consistent = _consistent(fit, at, scale, sigma, centre, scale, options)
    if options.check_radius is not None:  # the cross-scale test: a narrower window's fit must agree
        which = torch.nonzero(consistent).squeeze(1)
        narrow, narrow_std = _narrow_fit(phase, noise, eligible, centres[which], scale, options)
        consistent[which] = _scales_agree(value[which], std[which], narrow, narrow_std, options.check_sigmas)
    sure = consistent & _precise(fit, std, sigma * scale, options)
    out[centres[sure]] = value[sure].to(phase.dtype)
    refined[centres[sure]] = True
    left = centres[~sure]
    finer = finer_std = None
    if options.check_radius is not None and options.levels > 1:  # each level checked against the one below it
        finer = torch.full((phase.numel(),), math.nan, dtype=FIT_DTYPE)
        finer_std = torch.full_like(finer, math.inf)
        finer[centres], finer_std[centres] = torch.where(consistent, value, math.nan), std
    for level in range(1, options.levels):  # where no finer fit was sure: 2x2-, 4x4-, ... binned fits
        if left.numel() == 0:
            break
        pixels, coarse, coarse_std, coarse_sure = _coarse(phase, noise, eligible, left, 2 ** level, scale, options)
        if finer is not None:
            coarse_sure &= _scales_agree(coarse, coarse_std, finer[pixels], finer_std[pixels], options.check_sigmas)
            finer[pixels], finer_std[pixels] = coarse, coarse_std
        out[pixels[coarse_sure]] = coarse[coarse_sure].to(phase.dtype)
        refined[pixels[coarse_sure]] = True
        left = left[~refined[left]]
    if other is not None and options.agree_gap is not None:  # where no fit is sure: does the other estimate agree?
        second = other.reshape(-1)[centres].to(FIT_DTYPE)
        agree = (~refined[centres] & consistent & (std < options.agree_max_std) & torch.isfinite(second)
                 & ((second - value).abs() < options.agree_gap))
        out[centres[agree]] = ((value[agree] + second[agree]) / 2).to(phase.dtype)
        refined[centres[agree]] = agreed[centres[agree]] = True
    return PhaseRefinement(out.view(phase.shape), refined.view(phase.shape), agreed.view(phase.shape), scale, harmonic)
