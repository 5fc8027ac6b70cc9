"""FringeLoss and SegmentationLoss against numpy references on hand-made tensors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from src.models.losses import FringeLoss, SegmentationLoss


def gaussian_window(size: int = 11, sigma: float = 1.5) -> np.ndarray:
    x = np.arange(size) - size // 2
    g = np.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def blur(img: np.ndarray, size: int = 11) -> np.ndarray:
    """Separable Gaussian filter with reflect padding (no edge repeat), ``(H, W)``."""
    g, r = gaussian_window(size), size // 2
    padded = np.pad(img, r, mode="reflect")
    rows = np.stack([np.convolve(row, g, mode="valid") for row in padded])
    return np.stack([np.convolve(col, g, mode="valid") for col in rows.T]).T


def ssim_map_np(x: np.ndarray, y: np.ndarray, data_range: float = 1.0) -> np.ndarray:
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mx, my = blur(x), blur(y)
    sxx, syy, sxy = blur(x * x) - mx**2, blur(y * y) - my**2, blur(x * y) - mx * my
    return ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx**2 + my**2 + c1) * (sxx + syy + c2))


def sobel_np(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised Sobel (kernel / 8), replicate padding, as kornia.filters.spatial_gradient."""
    p = np.pad(img, 1, mode="edge")
    kx = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], dtype=np.float64) / 8
    h, w = img.shape
    dx = sum(kx[i, j] * p[i : i + h, j : j + w] for i in range(3) for j in range(3))
    dy = sum(kx.T[i, j] * p[i : i + h, j : j + w] for i in range(3) for j in range(3))
    return dx, dy


@pytest.fixture()
def pair():
    rng = np.random.default_rng(0)
    pred = rng.random((2, 3, 20, 24))
    target = np.clip(pred + 0.1 * rng.standard_normal(pred.shape), 0, 1)
    npr = rng.random((2, 20, 24)) > 0.7
    return pred, target, npr


def test_fringe_loss_terms_match_numpy(pair):
    pred, target, npr = pair
    loss = FringeLoss(mse=1.0, ssim=2.0, grad=3.0)
    terms = loss.terms(torch.tensor(pred), torch.tensor(target))
    mse = np.mean((pred - target) ** 2)
    ssim = np.mean([ssim_map_np(pred[b, c], target[b, c]) for b in range(2) for c in range(3)])
    grad = np.mean(
        [np.abs(a - b).sum(0) for a, b in (
            (np.stack(sobel_np(pred[i, c])), np.stack(sobel_np(target[i, c]))) for i in range(2) for c in range(3))]
    )
    np.testing.assert_allclose(float(terms["mse"]), mse, rtol=1e-10)
    np.testing.assert_allclose(float(terms["ssim"]), 2.0 * (1 - ssim), rtol=1e-6)  # 1 - SSIM, not (1 - SSIM) / 2
    np.testing.assert_allclose(float(terms["grad"]), 3.0 * grad, rtol=1e-10)
    np.testing.assert_allclose(float(loss(torch.tensor(pred), torch.tensor(target))), mse + 2 * (1 - ssim) + 3 * grad, rtol=1e-6)


def test_fringe_loss_npr_weighting(pair):
    pred, target, npr = pair
    loss = FringeLoss(mse=1.0, ssim=0.0, grad=0.0, npr_weight=4.0)
    weight = np.broadcast_to((1 + 4.0 * npr)[:, None], pred.shape)
    expected = np.sum(weight * (pred - target) ** 2) / weight.sum()
    got = loss.terms(torch.tensor(pred), torch.tensor(target), torch.tensor(npr))["mse"]
    np.testing.assert_allclose(float(got), expected, rtol=1e-10)
    # Without npr_weight the npr map changes nothing.
    plain = FringeLoss(ssim=0, grad=0)
    assert float(plain(torch.tensor(pred), torch.tensor(target), torch.tensor(npr))) == pytest.approx(np.mean((pred - target) ** 2))


def test_fringe_loss_zero_on_identical_and_differentiable():
    x = torch.rand(1, 1, 16, 16, requires_grad=True)
    loss = FringeLoss()(x, x.detach())
    assert float(loss.detach()) == pytest.approx(0.0, abs=1e-6)
    y = torch.rand(1, 1, 16, 16)
    FringeLoss()(x, y).backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_fringe_loss_errors():
    with pytest.raises(ValueError, match="pred and target"):
        FringeLoss()(torch.rand(1, 1, 8, 8), torch.rand(1, 2, 8, 8))
    with pytest.raises(ValueError, match=">= 0"):
        FringeLoss(mse=-1)
    with pytest.raises(ValueError, match="npr"):
        FringeLoss(npr_weight=1)(torch.rand(1, 1, 8, 8), torch.rand(1, 1, 8, 8), torch.ones(2, 8, 8))


def test_segmentation_loss_matches_numpy():
    rng = np.random.default_rng(1)
    logits = rng.standard_normal((3, 1, 8, 9))
    target = rng.random((3, 8, 9)) > 0.5
    p = 1 / (1 + np.exp(-logits[:, 0]))
    bce = -np.mean(target * np.log(p) + (1 - target) * np.log(1 - p))
    dice = np.mean([(2 * (p[i] * target[i]).sum() + 1) / (p[i].sum() + target[i].sum() + 1) for i in range(3)])
    got = SegmentationLoss(bce=1.0, dice=0.5)(torch.tensor(logits), torch.tensor(target))
    np.testing.assert_allclose(float(got), bce + 0.5 * (1 - dice), rtol=1e-10)
    with pytest.raises(ValueError, match="SegmentationLoss"):
        SegmentationLoss()(torch.tensor(logits), torch.tensor(target[:2]))
