"""Tiled inference with overlap and smooth blending.

A restoration net trained on ``crop_size`` crops is run on a full camera image
(e.g. 1624x1240) tile by tile. Tiles overlap by ``overlap`` pixels; each tile's
output is weighted by a raised-cosine window that falls towards the tile's
edges (where the net sees zero padding and a truncated context) and the
weighted outputs are normalised by the summed weights, so the blend is a
partition of unity and shows no seam.

Tiles smaller than the image's padded size never occur: an image smaller than
a tile along an axis is reflect-padded up to the net's downsampling multiple
(U-Net / pyramid nets need sizes divisible by it) and processed whole along
that axis.
"""
from __future__ import annotations

import math
from typing import Callable

import torch
import torch.nn.functional as F

Net = Callable[[torch.Tensor], torch.Tensor]


def tile_starts(length: int, tile: int, overlap: int) -> list[int]:
    """Start offsets of tiles of size ``tile`` covering ``[0, length)``.

    Consecutive tiles overlap by at least ``overlap``; the last tile is flush
    with the end, so it may overlap its neighbour by more.
    """
    if tile <= 0 or overlap < 0 or overlap >= tile:
        raise ValueError(f"tiling: need 0 <= overlap < tile, got tile={tile}, overlap={overlap}")
    if length <= tile:
        return [0]
    stride = tile - overlap
    n = math.ceil((length - tile) / stride) + 1
    starts = [min(i * stride, length - tile) for i in range(n)]
    return sorted(set(starts))


def ramp(size: int, overlap: int, taper_start: bool, taper_end: bool,
         dtype=torch.float32, device=None) -> torch.Tensor:
    """1D blending weights `(size,)`: raised cosine over ``overlap`` pixels.

    The ramp never reaches 0 (it is sampled at pixel centres) so every pixel
    keeps a positive weight; image borders (no neighbouring tile) are not
    tapered.
    """
    w = torch.ones(size, dtype=dtype, device=device)
    if overlap == 0:
        return w
    t = (torch.arange(overlap, dtype=dtype, device=device) + 0.5) / overlap
    rise = 0.5 - 0.5 * torch.cos(math.pi * t)
    if taper_start:
        w[:overlap] = rise
    if taper_end:
        w[size - overlap:] = torch.minimum(w[size - overlap:], rise.flip(0))
    return w


def pad_to_multiple(x: torch.Tensor, multiple: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """Pad `(B, C, H, W)` at the bottom/right to sizes divisible by ``multiple``.

    Reflect padding keeps the fringe locally periodic-looking (zero padding
    would be a fake dark edge the net tries to restore); falls back to
    replicate where the image is too small to reflect.
    """
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph == 0 and pw == 0:
        return x, (h, w)
    mode = "reflect" if ph < h and pw < w else "replicate"
    return F.pad(x, (0, pw, 0, ph), mode=mode), (h, w)


def _blend_window(tile_h: int, tile_w: int, overlap: int, y0: int, x0: int,
                  H: int, W: int, dtype, device) -> torch.Tensor:
    wy = ramp(tile_h, min(overlap, tile_h // 2), y0 > 0, y0 + tile_h < H, dtype, device)
    wx = ramp(tile_w, min(overlap, tile_w // 2), x0 > 0, x0 + tile_w < W, dtype, device)
    return wy[:, None] * wx[None, :]


@torch.no_grad()
def tiled_apply(net: Net, x: torch.Tensor, tile: int = 256, overlap: int = 32,
                multiple: int = 32, batch: int = 8) -> torch.Tensor:
    """Apply ``net`` to `(B, C, H, W)` tile by tile; returns `(B, C_out, H, W)`.

    ``net`` maps `(b, C, h, w) -> (b, C_out, h, w)` for ``h, w`` divisible by
    ``multiple``. ``tile`` must itself be divisible by ``multiple``. Up to
    ``batch`` tiles go through the net at once.
    """
    if x.ndim != 4:
        raise ValueError(f"tiled_apply: expected input (B, C, H, W), got shape {tuple(x.shape)}")
    if tile % multiple:
        raise ValueError(f"tiled_apply: tile={tile} must be a multiple of the net's "
                         f"downsampling multiple {multiple}")
    x, (h0, w0) = pad_to_multiple(x, multiple)
    B, _, H, W = x.shape
    th, tw = min(tile, H), min(tile, W)
    ys, xs = tile_starts(H, th, overlap), tile_starts(W, tw, overlap)
    if len(ys) == 1 and len(xs) == 1:
        return net(x)[..., :h0, :w0]

    boxes = [(y, xx) for y in ys for xx in xs]
    out = None
    weight = torch.zeros(H, W, dtype=torch.float32, device=x.device)
    for i in range(0, len(boxes), batch):
        chunk = boxes[i:i + batch]
        tiles = torch.cat([x[..., y:y + th, xx:xx + tw] for y, xx in chunk], 0)
        pred = net(tiles).float()
        if out is None:
            out = torch.zeros(B, pred.shape[1], H, W, dtype=torch.float32, device=x.device)
        for j, (y, xx) in enumerate(chunk):
            win = _blend_window(th, tw, overlap, y, xx, H, W, torch.float32, x.device)
            out[..., y:y + th, xx:xx + tw] += pred[j * B:(j + 1) * B] * win
            weight[y:y + th, xx:xx + tw] += win
    return (out / weight)[..., :h0, :w0]
