"""Decoding of phase-shift + Gray-code captures on batched torch tensors.

``decode_sequence`` turns one phase-shift sequence ``(B, N, H, W)`` and its Gray code into a
``DecodeResult`` (absolute phase, validity, modulation...), under the rules of a
``DecodeOptions``. The building blocks live by concept and are re-exported here:
``phase_shift`` (wrapped phase, background, modulation), ``saturation`` (clipped frames,
the saturation-aware fit), ``gray_code`` (thresholds, bits, fringe orders), ``intensity``
(input checks, integer full scale). Any leading batch shape works, also none; any device.

Conventions (docs/scan_format.md): ``I_i = A + B*cos(phi + 2*pi*i/N)``, wrapped
phase ``phi`` in ``[0, 2*pi)`` with the pattern ``offset`` removed, absolute phase
``Phi = phi + 2*pi*k`` with ``k = floor(x / period)`` from the Gray code, so that
``Phi = 2*pi*x/period``. Wrapped phase, background and modulation are differentiable
(``atan2``/``hypot``); fringe orders and masks are not (they are integers/booleans), but
``absolute_phase`` passes the gradient of the wrapped phase through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from src.utils.kernels import KERNELS, Buffer, Dim, Float, Floats, Int, Threads

from .decode_options import SATURATION_RULES, THRESHOLD_MODES, DecodeOptions
from .gray_code import (
    _complementary_bit,
    _complementary_reference,
    _corrected_order,
    _gray_to_binary,
    _pack_gray,
    _phase_regions,
    _resolve_mode,
    absolute_phase,
    complementary_order,
    fringe_order,
    gray_bits,
    gray_threshold,
)
from .intensity import _check_frames, _check_tensor, _integer_level, _stack_dims, _tracks_grad, _work_dtype
from .intensity import raw_full_scale, to_intensity
from .patterns import check_gray_capacity
from .phase_shift import (
    TWO_PI,
    _below_two_pi,
    _difference_rows,
    _modulation_from_terms,
    _raw_terms,
    _step_weights64,
    _wrapped_from_terms,
    background,
    modulation,
    phase_terms,
    valid_mask,
    wrapped_phase,
)
from .saturation import (
    SaturationAwareFit,
    _saturation_aware,
    phase_usable,
    saturation_aware_fit,
    saturation_aware_phase,
    saturation_mask,
)

__all__ = [
    "DecodeOptions",
    "DecodeResult",
    "SATURATION_RULES",
    "SaturationAwareFit",
    "THRESHOLD_MODES",
    "absolute_phase",
    "background",
    "complementary_order",
    "decode_sequence",
    "fringe_order",
    "gray_bits",
    "gray_threshold",
    "modulation",
    "native_available",
    "phase_terms",
    "phase_usable",
    "raw_full_scale",
    "saturation_aware_fit",
    "saturation_aware_phase",
    "saturation_mask",
    "set_native_decode",
    "to_intensity",
    "valid_mask",
    "wrapped_phase",
]

# DecodeResult.order: int32 holds any Gray code the format allows (<= 30 bits) at half the
# memory traffic of int64, and the decoder is memory-bound.
ORDER_DTYPE = torch.int32
# A saturation level above full scale: no frame counts as clipped (DecodeOptions.saturated = "keep").
_NEVER_CLIPPED = 2.0


# ----------------------------------------------------------------------------- full sequence
@dataclass
class DecodeResult:
    """Everything a scan decodes to; every field is ``(B, H, W)``.

    ``phase``: absolute phase, NaN where not ``valid``. ``wrapped``: wrapped phase in
    ``[0, 2*pi)``. ``order``: fringe order used (after the complementary correction), int32.
    ``modulation``/``background``: image units (0..1). ``saturated``: any phase-shift frame
    at or above the saturation level. ``valid``: modulation above threshold, finite, and by
    ``DecodeOptions.saturated``: ``drop`` not saturated, ``keep`` nothing more, ``fit`` >= 3
    unsaturated frames.
    ``n_used``: frames used per pixel by the saturation-aware fit, else ``None``.
    """

    phase: Tensor
    wrapped: Tensor
    order: Tensor
    modulation: Tensor
    background: Tensor
    saturated: Tensor
    valid: Tensor
    period: float
    n_used: Tensor | None = None

    @property
    def projector_x(self) -> Tensor:
        """Projector coordinate along the coded axis, pixels: ``Phi * period / (2*pi)``."""
        return self.phase * (self.period / TWO_PI)


def decode_sequence(
    ps_frames: Tensor,
    gray: Tensor,
    *,
    period: float,
    offset: float = 0.0,
    inverse: Tensor | None = None,
    complementary: Tensor | None = None,
    white: Tensor | None = None,
    black: Tensor | None = None,
    background_frames: Tensor | None = None,
    coded_width: int | None = None,
    options: DecodeOptions | None = None,
) -> DecodeResult:
    """Decode one phase-shift sequence with its Gray code into absolute phase.

    Args:
        ps_frames: ``(B, N, H, W)`` phase-shift frames, ``N >= 3``.
        gray: ``(B, bits, H, W)`` Gray-code images, most significant bit first.
        period: projector pixels per fringe period (kept on the result for ``projector_x``).
        offset: pattern phase at ``x = 0`` in radians (``-pi`` for crest mid-period rigs).
        inverse: optional ``(B, bits, H, W)`` inverted Gray-code images.
        complementary: optional ``(B, H, W)`` or ``(B, 1, H, W)`` complementary image.
        white, black: optional ``(B, H, W)`` or ``(B, 1, H, W)`` projector on / off images.
        background_frames: phase-shift frames ``(B, N', H, W)`` whose background thresholds
            the Gray code in ``"background"`` mode; the scan format says the *first*
            sequence's, so pass it when decoding another one. Default: ``ps_frames``.
        coded_width: projector pixels along the coded axis; when given, checks that the
            Gray code has enough bits (:func:`check_gray_capacity`).
        options: the decode rules (:class:`DecodeOptions`; default: its defaults). With
            ``min_gray_contrast`` the contrast of a bit is ``|pattern - inverse|`` with inverse
            images, else ``|pattern - threshold|`` (half the swing), complementary included.
    """
    if options is None:
        options = DecodeOptions()
    elif not isinstance(options, DecodeOptions):
        raise TypeError(f"options: expected DecodeOptions (DecodeOptions.from_config for a mapping), got {type(options).__name__}")
    _check_frames(ps_frames, "ps_frames")
    _check_tensor(gray, "gray", 3, "Gray-code images (B, bits, H, W)")
    lead, (h, w) = ps_frames.shape[:-3], ps_frames.shape[-2:]
    if gray.shape[:-3] != lead or gray.shape[-2:] != (h, w):
        raise ValueError(
            f"gray: expected (B, bits, H, W) matching ps_frames {tuple(ps_frames.shape)}, got {tuple(gray.shape)}"
        )
    if inverse is not None and inverse.shape != gray.shape:
        raise ValueError(f"inverse: expected the shape of gray {tuple(gray.shape)}, got {tuple(inverse.shape)}")
    if coded_width is not None:
        check_gray_capacity(coded_width, period, gray.shape[-3])
    white = None if white is None else _stack_dims(white, gray, "white")
    black = None if black is None else _stack_dims(black, gray, "black")
    use_comp = complementary is not None and options.complementary
    comp = _stack_dims(complementary, gray, "complementary") if use_comp else None
    mode = _resolve_mode(options.threshold, inverse, white, black)
    if mode == "background" and background_frames is not None:
        _check_frames(background_frames, "background_frames")
        if background_frames.shape[:-3] != lead or background_frames.shape[-2:] != (h, w):
            raise ValueError(
                f"background_frames: expected (B, N', H, W) matching ps_frames {tuple(ps_frames.shape)}, "
                f"got {tuple(background_frames.shape)}"
            )
    else:
        background_frames = None
    inputs = dict(ps=ps_frames, gray=gray, inverse=inverse, comp=comp, white=white, black=black, bg_frames=background_frames)
    level = options.level_for(raw_full_scale(ps_frames))
    keep = options.saturated == "keep"
    # "keep" is validity by modulation alone: decode as if no frame were clipped, then report the clipped ones.
    settings = dict(
        offset=offset, mode=mode, min_modulation=options.min_modulation, full_scale=options.full_scale,
        level=_NEVER_CLIPPED if keep else level,
    )
    result = _decode_maps(inputs, settings, period, options.saturated == "fit")
    if keep:
        result.saturated = saturation_mask(ps_frames, level)
    if options.min_gray_contrast > 0:
        limit = options.min_gray_contrast / options.full_scale
        result = _gray_reliability(result, inputs, mode, limit, options.order_repair)
    return result


def _decode_maps(inputs: dict, options: dict, period: float, saturation_aware: bool) -> DecodeResult:
    ps_frames = inputs["ps"]
    lead, (h, w) = ps_frames.shape[:-3], ps_frames.shape[-2:]
    if saturation_aware:
        return _decode_block(**inputs, **options, period=period, saturation_aware=True)
    if _native_applies(inputs, options):
        return _native_decode(inputs, options, period)
    grad = any(t is not None and t.requires_grad for t in inputs.values()) and torch.is_grad_enabled()
    rows = max(1, _BLOCK_PIXELS // w)
    if grad or ps_frames.device.type != "cpu" or h <= 2 * rows:
        return _decode_block(**inputs, **options, period=period)
    # CPU: decode row blocks that stay in cache, straight into the full-size outputs; the
    # pipeline is memory-bound and this saves ~25 %.
    dtype = _work_dtype(ps_frames)
    empty = lambda dt: torch.empty((*lead, h, w), dtype=dt)  # noqa: E731
    result = DecodeResult(
        phase=empty(dtype), wrapped=empty(dtype), order=empty(ORDER_DTYPE), modulation=empty(dtype),
        background=empty(dtype), saturated=empty(torch.bool), valid=empty(torch.bool), period=float(period),
    )
    for r in range(0, h, rows):
        block = {k: None if t is None else t[..., r : r + rows, :] for k, t in inputs.items()}
        out = DecodeResult(**{f: getattr(result, f)[..., r : r + rows, :] for f in _MAP_FIELDS}, period=float(period))
        _decode_block(**block, **options, period=period, out=out)
    return result


# ----------------------------------------------------------------------------- compiled CPU path
# The optional compiled decoder (setup.py, ``_decode_kernel.c``); the torch path above is the reference.
_KERNEL = KERNELS.register("decode", f"{__package__}._decode_kernel", "SHINYSCAN_NATIVE_DECODE")
_NATIVE_MODES = {"background": 0, "inverse": 1, "white_black": 2}
_MAX_STEPS, _MAX_BITS = 64, 30  # the kernel's fixed tables (_decode_kernel.c)
_planes = lambda n, optional=False: Buffer(n, torch.uint8, ("N", "S" if n == "ps" else "K", "H", "W"),  # noqa: E731
                                            optional=optional)
_maps = lambda n, dtype: Buffer(n, dtype, ("N", "H", "W"))  # noqa: E731
_DECODE_U8 = _KERNEL.function(
    "decode_u8",
    _planes("ps"), _planes("gray"), _planes("inverse", optional=True),
    *(Buffer(n, torch.uint8, ("N", 1, "H", "W"), optional=True) for n in ("white", "black", "comp")),
    *(_maps(n, torch.float32) for n in ("phase", "wrapped")), _maps("order", ORDER_DTYPE),
    *(_maps(n, torch.float32) for n in ("modulation", "background")), _maps("saturated", torch.bool),
    _maps("valid", torch.bool),
    Dim("N"), Dim("H", "W"), Dim("S"), Dim("K"), Int("mode", 0, 2), Int("difference", 0, 1),
    *(Int(n, 0, 3) for n in ("ci", "cj", "sk", "sl")), Floats("cos_row", "S"), Floats("sin_row", "S"),
    Float("min_modulation"), Int("saturation_level", 0, 256), *(Float(n) for n in (
        "modulation_scale", "modulation_out", "background_scale", "steps_f", "pi", "below_two_pi", "two_pi",
        "quarter", "three_quarters")),
    Threads(),
)


def native_available() -> bool:
    """Whether ``decode_sequence`` uses the compiled CPU decoder for 8-bit scans: built at
    install time (``setup.py``; optional) and not switched off (``set_native_decode(False)``
    or the environment variable ``SHINYSCAN_NATIVE_DECODE=0``)."""
    return _KERNEL.available()


def set_native_decode(enabled: bool) -> bool:
    """Switch the compiled CPU decoder on or off (for comparisons); returns the previous setting."""
    return _KERNEL.set_enabled(enabled)


def _native_applies(inputs: dict, options: dict) -> bool:
    """The compiled decoder covers plain N-step + Gray decoding of uint8 CPU images with the
    threshold taken from the frames, the inverse images or white/black; anything else
    (float or 16-bit images, GPU, another background sequence) takes the torch path."""
    if options["mode"] not in _NATIVE_MODES or inputs["bg_frames"] is not None:
        return False
    needed = [inputs["ps"], inputs["gray"]] + [inputs[k] for k in ("comp", "inverse", "white", "black")]
    return (_KERNEL.accepts(*needed, dtype=torch.uint8) and inputs["ps"].shape[-3] <= _MAX_STEPS
            and inputs["gray"].shape[-3] <= _MAX_BITS)


def _native_decode(inputs: dict, options: dict, period: float) -> DecodeResult:
    """``_decode_block``'s result from the fused C kernel (``_decode_kernel.c``), same layout."""
    ps = inputs["ps"]
    lead, (steps, h, w) = ps.shape[:-3], ps.shape[-3:]
    bits = inputs["gray"].shape[-3]
    mode = options["mode"]
    flat = lambda t, planes: None if t is None else t.reshape(-1, planes, h, w).contiguous()  # noqa: E731
    offset = float(options["offset"])
    rows = _difference_rows(steps, offset)
    weights = _step_weights64(steps, offset)
    level = _integer_level(options["level"], ps)
    empty = lambda dt: torch.empty((*lead, h, w), dtype=dt)  # noqa: E731
    result = DecodeResult(
        phase=empty(torch.float32), wrapped=empty(torch.float32), order=empty(ORDER_DTYPE),
        modulation=empty(torch.float32), background=empty(torch.float32), saturated=empty(torch.bool),
        valid=empty(torch.bool), period=float(period),
    )
    (ci, cj), (sk, sl) = rows if rows is not None else ((0, 0), (0, 0))
    _DECODE_U8(
        ps=flat(ps, steps), gray=flat(inputs["gray"], bits),
        inverse=flat(inputs["inverse"], bits) if mode == "inverse" else None,
        white=flat(inputs["white"], 1) if mode == "white_black" else None,
        black=flat(inputs["black"], 1) if mode == "white_black" else None, comp=flat(inputs["comp"], 1),
        **{f: getattr(result, f).view(-1, h, w) for f in ("phase", "wrapped", "order", "modulation", "background",
                                                          "saturated", "valid")},
        mode=_NATIVE_MODES[mode], difference=int(rows is not None), ci=ci, cj=cj, sk=sk, sl=sl,
        cos_row=weights[1].tolist(), sin_row=weights[2].tolist(),
        min_modulation=options["min_modulation"] * 255.0 / options["full_scale"], saturation_level=min(max(level, 0), 256),
        modulation_scale=2.0 / steps, modulation_out=1.0 / 255.0, background_scale=1.0 / (steps * 255.0),
        steps_f=float(steps), pi=math.pi, below_two_pi=_below_two_pi(torch.float32), two_pi=TWO_PI,
        quarter=0.5 * math.pi, three_quarters=1.5 * math.pi,
    )
    return result


def _gray_reliability(result: DecodeResult, inputs: dict, mode: str, limit: float, repair: bool) -> DecodeResult:
    """Mark pixels with a weak Gray bit unreliable; drop them or repair their order (``order_repair``)."""
    from .order_repair import gray_contrast, repair_order

    gray, inverse, comp = inputs["gray"], inputs["inverse"], inputs["comp"]
    planes = to_intensity(gray)
    if mode == "inverse":
        reference = to_intensity(inverse)
    elif mode == "white_black":
        reference = gray_threshold(mode, white=to_intensity(inputs["white"]), black=to_intensity(inputs["black"]))
    else:
        frames = inputs["bg_frames"] if inputs["bg_frames"] is not None else inputs["ps"]
        reference = to_intensity(frames).mean(dim=-3, keepdim=True)
    contrast = gray_contrast(planes, reference)  # a (B, 1, H, W) threshold broadcasts over the bits
    if comp is not None:
        comp_reference = _complementary_reference(mode, reference, planes, reference if mode == "inverse" else None)
        contrast = torch.minimum(contrast, gray_contrast(to_intensity(comp), comp_reference))
    reliable = contrast >= limit
    if repair:
        phase = repair_order(result.phase, result.wrapped, reliable & result.valid)
        valid = torch.isfinite(phase)
        order = torch.round((phase.nan_to_num(0.0) - result.wrapped) / TWO_PI).to(result.order.dtype)
        result.order = torch.where(valid & ~reliable, order, result.order)
    else:
        valid = result.valid & reliable
        phase = result.phase.masked_fill(~valid, float("nan"))
    result.phase, result.valid = phase, valid
    return result


_BLOCK_PIXELS = 1 << 19  # ~2 MB per float32 map: a block's working set stays in cache
_MAP_FIELDS = ("phase", "wrapped", "order", "modulation", "background", "saturated", "valid")


def _decode_block(
    ps: Tensor,
    gray: Tensor,
    inverse: Tensor | None,
    comp: Tensor | None,
    white: Tensor | None,
    black: Tensor | None,
    bg_frames: Tensor | None,
    *,
    offset: float,
    mode: str,
    min_modulation: float,
    full_scale: float,
    level: float,
    period: float,
    saturation_aware: bool = False,
    out: DecodeResult | None = None,
) -> DecodeResult:
    """The decoder proper, on whole maps or on a row block writing into ``out``'s views."""
    o = (lambda name: None) if out is None else (lambda name: getattr(out, name))  # noqa: E731
    steps = ps.shape[-3]
    raw_scale = raw_full_scale(ps)
    n_used = None
    if saturation_aware:
        fit, terms = _saturation_aware(ps, level, offset)
        wrapped, mod, bg, n_used = fit  # raw units
        bg = bg / raw_scale if raw_scale != 1.0 else bg
    else:
        terms = _raw_terms(ps, offset)
        wrapped = _wrapped_from_terms(terms, out=o("wrapped"))
        mod = _modulation_from_terms(terms, steps, out=o("modulation"))  # raw units until thresholded
        bg = torch.mul(terms.total, 1.0 / (steps * raw_scale), out=o("background"))
    saturated = saturation_mask(ps, level, out=o("saturated"))

    # Gray code. The background threshold is exact in integer units: floor(total / N).
    if mode == "background":
        bg_frames = ps if bg_frames is None else bg_frames
        total = terms.total if bg_frames is ps else bg_frames.sum(dim=-3, dtype=_work_dtype(bg_frames))
        bg_raw = total / bg_frames.shape[-3]
        if not gray.is_floating_point() and gray.dtype == bg_frames.dtype:
            reference = bg_raw.to(gray.dtype).unsqueeze(-3)  # the cast truncates; A >= 0
        else:
            reference = gray_threshold("background", background=bg_raw / raw_full_scale(bg_frames))
    else:
        reference = gray_threshold(mode, inverse=inverse, white=white, black=black)
    bits = gray_bits(gray, reference)
    if comp is not None:
        comp_bit = _complementary_bit(comp, mode, reference, gray, inverse)
        half_order = _gray_to_binary(_pack_gray([*bits.unbind(-3), comp_bit]), bits.shape[-3] + 1)
        regions = None if saturation_aware else _phase_regions(wrapped, ps, offset)
        order = _corrected_order(wrapped, half_order, regions)
    else:
        order = _gray_to_binary(_pack_gray(bits), bits.shape[-3])
    phase = torch.add(wrapped, order.to(wrapped.dtype), alpha=TWO_PI, out=o("phase"))
    order = order.to(ORDER_DTYPE) if out is None else out.order.copy_(order)

    # Threshold in the frames' own units: for integer frames B = 1.5 grey levels is then an
    # exact tie (sqrt(9) / 2), not a rounding accident.
    valid = torch.ge(mod, min_modulation * raw_scale / full_scale, out=o("valid"))
    if ps.is_floating_point():
        valid &= torch.isfinite(mod)
    valid &= (n_used >= 3) if saturation_aware else saturated.logical_not()
    if raw_scale != 1.0:
        mod = mod / raw_scale if _tracks_grad(mod) else mod.mul_(1.0 / raw_scale)
    phase.masked_fill_(valid.logical_not(), float("nan"))
    return DecodeResult(
        phase=phase, wrapped=wrapped, order=order, modulation=mod, background=bg,
        saturated=saturated, valid=valid, period=float(period), n_used=n_used,
    )
