"""Decode restored fringes through the structured-light core (shared by metrics, training and eval).

``decode_restored`` decodes restored phase-shift frames with the Gray code of
the same capture (restoration touches only the phase-shift fringes, paper 3);
``reference_phase`` decodes the matte 12-step reference; ``phase_to_depth``
triangulates with the rig, also on crops (``crop_rig``).

Batch keys read (``docs/CONTRACTS.md``, per sample, batched by the loader):
``<source>/gray (B, bits, H, W)`` required; optional ``<source>/gray_inverse
(B, bits, H, W)``, ``<source>/complementary (B, 1, H, W)``, ``<source>/white``,
``<source>/black (B, 1, H, W)``; ``crop/origin (B, 2)`` = (top, left) of a crop
in the camera image, for depth on crops.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from src.structured_light.decode import DecodeOptions, DecodeResult, decode_sequence
from src.structured_light.geometry import PinholeModel, Rig, depth_map, projector_coordinate, triangulate


def _get(batch: Mapping[str, torch.Tensor], key: str, required: bool = False) -> torch.Tensor | None:
    if key in batch:
        return batch[key]
    if required:
        raise KeyError(f"decode: batch has no {key!r} (keys: {sorted(batch)})")
    return None


def decode_restored(
    frames: torch.Tensor,
    batch: Mapping[str, torch.Tensor],
    *,
    period: float,
    source: str = "shiny",
    offset: float = 0.0,
    options: DecodeOptions | Mapping | None = None,
) -> DecodeResult:
    """Absolute phase of phase-shift ``frames (B, N, H, W)`` unwrapped with ``batch``'s ``<source>/`` Gray code.

    ``options``: the decode rules (``DecodeOptions`` or a mapping of its fields, e.g. a
    checkpoint's ``decode`` hparams). Invalid pixels are NaN in ``.phase``. A restored
    frame at full scale is treated like a clipped one: it carries no more information.
    """
    if frames.ndim != 4 or frames.shape[1] < 3:
        raise ValueError(f"decode_restored: frames must be (B, N >= 3, H, W), got {tuple(frames.shape)}")
    gray = _get(batch, f"{source}/gray", required=True)
    return decode_sequence(
        frames.float(),
        gray.float(),
        period=period,
        offset=offset,
        inverse=_maybe_float(_get(batch, f"{source}/gray_inverse")),
        complementary=_maybe_float(_get(batch, f"{source}/complementary")),
        white=_maybe_float(_get(batch, f"{source}/white")),
        black=_maybe_float(_get(batch, f"{source}/black")),
        options=DecodeOptions.from_config(options),
    )


def _maybe_float(t: torch.Tensor | None) -> torch.Tensor | None:
    return None if t is None else t.float()


def reference_phase(batch: Mapping[str, torch.Tensor], *, period: float, sequence: str = "ps12", source: str = "diffuse",
                    options: DecodeOptions | Mapping | None = None) -> torch.Tensor | None:
    """Phase of the matte reference (paper: 12-step on the sprayed part), ``(B, H, W)`` NaN where invalid; None if absent."""
    frames = _get(batch, f"{source}/{sequence}")
    if frames is None:
        return None
    return decode_restored(frames, batch, period=period, source=source, options=options).phase


def crop_rig(rig: Rig, top: int, left: int, height: int, width: int) -> Rig:
    """The rig seen through a camera crop: principal point shifted by the crop origin, size the crop's.

    Distortion acts on normalised coordinates, so this is exact.
    """
    K = rig.camera.K.clone()
    K[0, 2] -= left
    K[1, 2] -= top
    camera = PinholeModel(K, rig.camera.dist, (width, height), rig.camera.name)
    return Rig(camera, rig.projector, rig.R, rig.T)


def phase_to_depth(phase: torch.Tensor, rig: Rig, *, period: float | torch.Tensor, axis: str = "x",
                   origin: torch.Tensor | None = None) -> torch.Tensor:
    """Depth (mm, camera z) ``(B, H, W)`` of absolute phase ``(B, H, W)``, NaN where the phase is NaN.

    ``period``: projector px per fringe, one for the batch or ``(B,)`` one per image (a widened twin's
    scenes project ``period x truth/period_scale``).
    ``origin (B, 2)``: (top, left) of each crop in the camera image; without it
    the maps must be the camera's full size.
    """
    if isinstance(period, torch.Tensor):
        if period.shape != (phase.shape[0],):
            raise ValueError(f"phase_to_depth: period must be a number or (B={phase.shape[0]},), got {tuple(period.shape)}")
        period = period.to(phase.dtype).view(-1, 1, 1)  # one per image, broadcast over (H, W)
    proj_x = projector_coordinate(phase, period)
    height, width = phase.shape[-2:]
    if origin is None:
        if tuple(rig.camera.size) != (width, height):
            raise ValueError(
                f"phase_to_depth: maps are {width}x{height} but the camera is {rig.camera.size[0]}x{rig.camera.size[1]}; "
                "pass origin (B, 2) = crop (top, left) for crops"
            )
        return depth_map(triangulate(rig, proj_x, axis=axis))
    if origin.shape != (phase.shape[0], 2):
        raise ValueError(f"phase_to_depth: origin must be (B={phase.shape[0]}, 2) = (top, left), got {tuple(origin.shape)}")
    depths = []
    for sample, (top, left) in zip(proj_x, origin.tolist()):
        local = crop_rig(rig, int(top), int(left), height, width)
        depths.append(depth_map(triangulate(local, sample[None], axis=axis))[0])
    return torch.stack(depths)
