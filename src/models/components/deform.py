"""Modulated deformable convolution (DCNv2) for the first encoder stage.

``DeformableConv2d`` predicts per-pixel sampling offsets and modulation masks
from its input and holds its kernel in a ``torchvision.ops.DeformConv2d``. Two
numerically identical kernels evaluate it:

- ``"torchvision"``: ``torchvision.ops.deform_conv2d`` (fast on CUDA, exports to
  ONNX ``DeformConv``);
- ``"grid"``: the same sum written with ``F.grid_sample`` + ``einsum``. On the
  CPU torchvision's kernel is 7-15x slower forward+backward (measured: 1.3 s vs
  0.18 s for 8 -> 8 channels, 8 x 128 x 128), which would make CPU training
  impossible; the grid form matches it to float64 rounding (see tests).

``impl="auto"`` picks torchvision on CUDA and grid elsewhere. Both read the
same parameters, so a checkpoint trained with one runs with the other.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.ops import DeformConv2d, deform_conv2d

DEFORM_IMPLS = ("auto", "torchvision", "grid")


def deform_conv2d_grid(
    x: torch.Tensor,
    offset: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    stride: int = 1,
    padding: int = 1,
    dilation: int = 1,
) -> torch.Tensor:
    """``torchvision.ops.deform_conv2d`` (single offset group) via bilinear ``grid_sample``.

    Args:
        x: ``(B, C, H, W)`` input.
        offset: ``(B, 2K, Ho, Wo)``, per tap ``(dy, dx)`` in torchvision's order, K = kh * kw.
        weight: ``(Cout, C, kh, kw)``; bias ``(Cout,)`` or None.
        mask: ``(B, K, Ho, Wo)`` modulation (DCNv2) or None (= 1).

    Returns:
        ``(B, Cout, Ho, Wo)``. Samples outside the image read zero, as torchvision does.
    """
    batch, channels, height, width = x.shape
    out_channels, in_channels, kh, kw = weight.shape
    if in_channels != channels:
        raise ValueError(f"deform_conv2d_grid: weight expects {in_channels} input channels, x has {channels}")
    taps = kh * kw
    out_h, out_w = offset.shape[-2:]
    dtype, device = x.dtype, x.device
    # Sampling position of tap k at output pixel p: p * stride - padding + k * dilation + offset.
    base_y = torch.arange(out_h, dtype=dtype, device=device) * stride - padding
    base_x = torch.arange(out_w, dtype=dtype, device=device) * stride - padding
    tap_y, tap_x = torch.meshgrid(
        torch.arange(kh, dtype=dtype, device=device) * dilation,
        torch.arange(kw, dtype=dtype, device=device) * dilation,
        indexing="ij",
    )
    offset = offset.view(batch, taps, 2, out_h, out_w)
    pos_y = base_y.view(1, 1, out_h, 1) + tap_y.reshape(1, taps, 1, 1) + offset[:, :, 0]
    pos_x = base_x.view(1, 1, 1, out_w) + tap_x.reshape(1, taps, 1, 1) + offset[:, :, 1]
    # align_corners=True maps pixel centres 0 .. W-1 onto -1 .. 1; zeros padding = torchvision's border rule.
    grid_x = pos_x * (2.0 / max(width - 1, 1)) - 1.0
    grid_y = pos_y * (2.0 / max(height - 1, 1)) - 1.0
    grid = torch.stack((grid_x, grid_y), dim=-1).view(batch, taps * out_h, out_w, 2)
    sampled = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    sampled = sampled.view(batch, channels, taps, out_h, out_w)
    if mask is not None:
        sampled = sampled * mask.unsqueeze(1)
    # (Cout, C*K) @ (B, C*K, Ho*Wo): the sampled layout is already (C, K)-major, so no permute copy.
    out = torch.matmul(weight.reshape(out_channels, channels * taps), sampled.view(batch, channels * taps, out_h * out_w))
    out = out.view(batch, out_channels, out_h, out_w)
    if bias is not None:
        out = out + bias.view(1, -1, 1, 1)
    return out


class DeformableConv2d(nn.Module):
    """DCNv2: ``y(p) = sum_k w_k * m_k(p) * x(p + p_k + dp_k(p))`` with learned ``dp`` and ``m``.

    Offsets and masks come from a plain conv on the input, zero-initialised so
    training starts as a regular convolution (mask = sigmoid(0) * 2 = 1).

    Shapes: ``(B, Cin, H, W) -> (B, Cout, H / stride, W / stride)``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        stride: int = 1,
        dilation: int = 1,
        bias: bool = True,
        impl: str = "auto",
    ) -> None:
        super().__init__()
        if impl not in DEFORM_IMPLS:
            raise ValueError(f"DeformableConv2d: impl must be one of {DEFORM_IMPLS}, got {impl!r}")
        self.impl = impl
        self.stride, self.dilation = stride, dilation
        self.padding = dilation * (kernel_size - 1) // 2
        taps = kernel_size * kernel_size
        self.conv = DeformConv2d(
            in_channels, out_channels, kernel_size, stride=stride, padding=self.padding, dilation=dilation, bias=bias
        )
        self.offset_mask = nn.Conv2d(in_channels, 3 * taps, kernel_size, stride=stride, padding=self.padding, dilation=dilation)
        nn.init.zeros_(self.offset_mask.weight)
        nn.init.zeros_(self.offset_mask.bias)
        self.taps = taps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        offset_mask = self.offset_mask(x)
        offset = offset_mask[:, : 2 * self.taps]
        # 2 * sigmoid: the mask starts at 1 (plain convolution) and can amplify a tap up to 2x.
        mask = 2.0 * torch.sigmoid(offset_mask[:, 2 * self.taps :])
        use_torchvision = self.impl == "torchvision" or (self.impl == "auto" and x.is_cuda)
        kernel = deform_conv2d if use_torchvision else deform_conv2d_grid
        return kernel(
            x,
            offset,
            self.conv.weight,
            self.conv.bias,
            stride=self.stride,
            padding=self.padding,
            dilation=self.dilation,
            mask=mask,
        )
