"""Tiled inference: coverage, partition of unity, no seams at tile borders."""
import math

import pytest
import torch
import torch.nn as nn

from src.models.tiling import pad_to_multiple, ramp, tile_starts, tiled_apply

CAMERA = (1240, 1624)  # (H, W) of the paper's camera


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def fringe_image(h, w, period=23.0, seed=0):
    """`(1, 1, H, W)` tilted fringe with a smooth background, values in [0, 1]."""
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float32),
                            torch.arange(w, dtype=torch.float32), indexing="ij")
    phase = 2 * math.pi * (xx + 0.3 * yy) / period + 0.002 * (xx - w / 2) ** 2 / period
    a = 0.45 + 0.1 * torch.sin(yy / 97.0)
    img = a + 0.35 * torch.cos(phase) + 0.01 * torch.randn(h, w, generator=g)
    return img.clamp(0, 1)[None, None]


class TinyUNet(nn.Module):
    """Random fully-convolutional net with two stride-2 downsamplings (multiple 4)."""

    def __init__(self, c=8):
        super().__init__()
        self.enc1 = nn.Sequential(nn.Conv2d(1, c, 3, padding=1), nn.ReLU())
        self.enc2 = nn.Sequential(nn.Conv2d(c, 2 * c, 3, stride=2, padding=1), nn.ReLU())
        self.enc3 = nn.Sequential(nn.Conv2d(2 * c, 2 * c, 3, stride=2, padding=1), nn.ReLU())
        self.up3 = nn.ConvTranspose2d(2 * c, 2 * c, 2, stride=2)
        self.up2 = nn.ConvTranspose2d(4 * c, c, 2, stride=2)
        self.head = nn.Conv2d(2 * c, 1, 3, padding=1)

    def forward(self, x):
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        d2 = torch.cat([self.up3(e3), e2], 1)
        d1 = torch.cat([self.up2(d2), e1], 1)
        return torch.sigmoid(self.head(d1))


@pytest.mark.parametrize("length,tile,overlap", [(1624, 256, 32), (1240, 256, 32), (256, 256, 32),
                                                 (300, 256, 64), (100, 256, 32)])
def test_tile_starts_cover_with_overlap(length, tile, overlap):
    starts = tile_starts(length, tile, overlap)
    size = min(tile, length)
    assert starts[0] == 0 and starts[-1] + size == max(length, size)
    for a, b in zip(starts, starts[1:]):
        assert b > a and a + size - b >= overlap


def test_tile_starts_rejects_bad_overlap():
    with pytest.raises(ValueError, match="overlap"):
        tile_starts(500, 64, 64)


def test_ramp_pairs_sum_to_one():
    r = ramp(256, 32, True, True)
    # the falling end of one tile and the rising start of the next add to 1
    torch.testing.assert_close(r[-32:] + r[:32], torch.ones(32))
    assert r.min() > 0 and r[32:-32].eq(1).all()


def test_pad_to_multiple_reflects():
    x = torch.arange(2 * 6 * 10, dtype=torch.float32).reshape(2, 1, 6, 10)
    y, size = pad_to_multiple(x, 8)
    assert y.shape == (2, 1, 8, 16) and size == (6, 10)
    assert torch.equal(y[..., :6, :10], x)
    assert torch.equal(y[..., 6, :10], x[..., 4, :])  # reflect, not zero


def test_identity_net_is_reproduced_exactly():
    """Blending weights form a partition of unity on a camera-size image."""
    x = torch.rand(1, 2, *CAMERA)
    y = tiled_apply(lambda t: t, x, tile=256, overlap=32, multiple=32)
    torch.testing.assert_close(y, x, rtol=0, atol=1e-6)


def test_local_net_matches_whole_image():
    """A net with a 7 px receptive field: tiled == whole except where zero padding
    at a tile edge enters, and there the blending weight is small."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(1, 4, 3, padding=1), nn.Tanh(), nn.Conv2d(4, 4, 3, padding=1),
                        nn.Tanh(), nn.Conv2d(4, 1, 3, padding=1)).eval()
    x = fringe_image(608, 704)  # multiples of 32: no image-border padding
    with torch.no_grad():
        whole = net(x)
    tiled = tiled_apply(net, x, tile=256, overlap=32, multiple=32)
    err = (tiled - whole).abs()
    assert err.max() < 5e-3 * whole.abs().max()
    # away from the tile edge bands the result is the whole-image result
    assert err[..., 40:200, 40:200].max() < 1e-6


def test_no_seams_on_camera_size_image():
    """Random multi-scale net on a 1624x1240 fringe: tiled restoration equals
    whole-image restoration to < 1 % of the fringe range, and at the tile
    borders to < 0.2 %."""
    torch.manual_seed(1)
    net = TinyUNet().eval()
    x = fringe_image(*CAMERA)
    tile, overlap = 256, 32
    tiled = tiled_apply(net, x, tile=tile, overlap=overlap, multiple=4)
    with torch.no_grad():
        whole = net(x)
    assert tiled.shape == x.shape
    # whole-image inference has no seams by construction; a seam is a step in
    # the difference field at a tile border. Blended: tiny everywhere.
    err = (tiled - whole).abs()[0, 0]
    fringe_range = whole.max() - whole.min()
    assert err.max() < 0.01 * fringe_range, err.max()
    col_err = err.max(dim=0).values
    w_starts = tile_starts(CAMERA[1], tile, overlap)
    borders = [s for s in w_starts[1:]] + [s + tile - 1 for s in w_starts[:-1]]
    assert col_err[borders].max() < 0.002 * fringe_range
    # the same net on a non-blended mosaic of the same tiles does show seams,
    # so this check can fail
    naive = torch.zeros_like(x)
    with torch.no_grad():
        for s in w_starts:
            naive[..., :, s:s + tile] = net(x[..., :, s:s + tile])
    naive_err = (naive - whole).abs()[0, 0].max(dim=0).values
    assert naive_err[borders].max() > 20 * col_err[borders].max()


def test_rejects_tile_not_multiple():
    with pytest.raises(ValueError, match="multiple"):
        tiled_apply(lambda t: t, torch.zeros(1, 1, 64, 64), tile=100, multiple=32)
