"""The decode rules in one object: what makes a point, how the Gray code is thresholded and trusted.

``DecodeOptions`` is what ``decode_sequence`` takes besides the capture itself; the Hydra
group ``conf/decode/`` holds the named rule sets (``_target_`` this class) that training,
evaluation, ``reconstruct`` and the model configs compose. Rules and their reasons:
docs/structured_light.md, "Decode options".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from src.utils.numbers import is_number

__all__ = ["DecodeOptions", "SATURATION_RULES", "THRESHOLD_MODES"]

THRESHOLD_MODES = ("auto", "inverse", "white_black", "background")
# What a pixel with a clipped phase-shift frame becomes:
#   drop: no point (the plain N-step rule; its phase is biased);
#   keep: a point when the modulation passes (the paper's eq. 16-17 comparison rule);
#   fit:  least squares on the unclipped frames, a point when >= 3 remain.
SATURATION_RULES = ("drop", "keep", "fit")


@dataclass(frozen=True)
class DecodeOptions:
    """Decode thresholds and rules of :func:`~src.structured_light.decode.decode_sequence`.

    Attributes:
        min_modulation: a pixel makes a point when its modulation ``B`` is at least this many
            grey levels of ``full_scale`` (paper: 1.5 of 255).
        full_scale: grey levels of full scale the thresholds are written in (255: 8-bit levels,
            whatever the file depth).
        saturation_level: a frame at or above this fraction of full scale is clipped; ``None``:
            one code value below the frames' full scale (254/255 for 8-bit and float frames,
            65534/65535 for 16-bit).
        saturated: what a pixel with a clipped frame becomes, one of ``SATURATION_RULES``
            (``drop``, ``keep``, ``fit``; see the module).
        threshold: Gray threshold mode, one of ``THRESHOLD_MODES`` (``auto``: inverse images,
            else (white + black) / 2, else the first sequence's background).
        complementary: use the complementary image, when the capture has one, to correct the
            fringe order at the period edges.
        min_gray_contrast: Gray-code reliability limit in grey levels of ``full_scale``: a pixel
            whose weakest bit differs from its reference by less is unreliable; 0 = off.
        order_repair: with ``min_gray_contrast``, unreliable pixels take the fringe order of
            their reliable neighbours instead of being dropped.
    """

    min_modulation: float = 1.5
    full_scale: float = 255.0
    saturation_level: float | None = None
    saturated: str = "drop"
    threshold: str = "auto"
    complementary: bool = True
    min_gray_contrast: float = 0.0
    order_repair: bool = False

    def __post_init__(self) -> None:
        _number(self, "min_modulation", low=0.0)
        _number(self, "full_scale", low=0.0, open_low=True)
        if self.saturation_level is not None:
            _number(self, "saturation_level", low=0.0, open_low=True)
            if self.saturation_level > 1.0:
                raise ValueError(f"decode.saturation_level: expected a fraction of full scale in (0, 1] or null, got "
                                 f"{self.saturation_level!r} (to keep clipped pixels use saturated: keep)")
        _number(self, "min_gray_contrast", low=0.0)
        _choice(self, "saturated", SATURATION_RULES)
        _choice(self, "threshold", THRESHOLD_MODES)
        for name in ("complementary", "order_repair"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"decode.{name}: expected true or false, got {getattr(self, name)!r}")

    @classmethod
    def from_config(cls, config: DecodeOptions | Mapping[str, Any] | None, name: str = "decode") -> DecodeOptions:
        """Options from a config mapping (a ``conf/decode/`` entry, a checkpoint's ``decode`` hparams).

        ``None`` gives the defaults; ``_target_``, when given, must name this class; missing keys take the defaults;
        an unknown key raises ``ValueError`` naming ``name.key``.
        """
        if config is None:
            return cls()
        if isinstance(config, cls):
            return config
        if not isinstance(config, Mapping):
            raise TypeError(f"{name}: expected DecodeOptions or a mapping of its fields, got {type(config).__name__}")
        target = config.get("_target_")
        if target is not None and target.rsplit(".", 1)[-1] != cls.__name__:
            raise ValueError(f"{name}._target_: expected {cls.__module__}.{cls.__name__}, got {target!r}")
        fields = {f.name for f in dataclasses.fields(cls)}
        values = {str(k): v for k, v in config.items() if k != "_target_"}
        unknown = sorted(set(values) - fields)
        if unknown:
            hint = " (saturation_aware: true is now saturated: fit)" if "saturation_aware" in unknown else ""
            raise ValueError(f"{name}.{unknown[0]}: unknown decode option{hint}; expected one of {sorted(fields)}")
        try:
            return cls(**values)
        except ValueError as err:
            raise ValueError(str(err).replace("decode.", f"{name}.", 1)) from None

    def replace(self, **changes: Any) -> DecodeOptions:
        """A copy with ``changes`` (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain field values (no ``_target_``): what a checkpoint stores as ``decode``."""
        return dataclasses.asdict(self)

    def level_for(self, full_scale: float) -> float:
        """The saturation level in image units for frames of ``full_scale`` code values (1 = float)."""
        if self.saturation_level is not None:
            return float(self.saturation_level)
        full = 255.0 if full_scale == 1.0 else float(full_scale)
        return (full - 1.0) / full


def _number(options: DecodeOptions, name: str, low: float, open_low: bool = False) -> None:
    value = getattr(options, name)
    ok = is_number(value) and math.isfinite(value)
    ok = ok and (value > low if open_low else value >= low)
    if not ok:
        bound = f"> {low:g}" if open_low else f">= {low:g}"
        raise ValueError(f"decode.{name}: expected a finite number {bound}, got {value!r}")
    object.__setattr__(options, name, float(value))


def _choice(options: DecodeOptions, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(options, name)
    if value not in choices:
        raise ValueError(f"decode.{name}: expected one of {choices}, got {value!r}")
