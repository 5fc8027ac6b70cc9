"""Nets: shapes for every model and switch, ablations really lack their modules, gradients reach every parameter."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torchvision.ops import DeformConv2d, deform_conv2d

from src.models.components.attention import SpatialReductionAttention, TransformerBlock
from src.models.components.dcmcnet import DcMcNet
from src.models.components.deform import DeformableConv2d, deform_conv2d_grid
from src.models.components.mafusionnet import MAFusionNet, encode_phase
from src.models.components.patchgan import PatchDiscriminator
from src.models.components.rama import RAMABlock
from src.models.components.reflection import ReflectionGate, reflection_map
from src.models.components.unet import UNet

TINY = dict(stem_width=4, phase_width=4, widths=(8, 8, 16, 16, 16), depths=(1, 1, 1, 1), heads=(1, 1, 2, 2), mlp_ratio=2.0)



pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

def count(net: nn.Module, kind: type) -> int:
    return sum(isinstance(m, kind) for m in net.modules())


def perturb_heads(net: nn.Module) -> None:
    """Zero-initialised residual heads block every upstream gradient at step 0; give them weights."""
    for module in net.modules():
        if hasattr(module, "head") and isinstance(module.head, nn.Conv2d):
            nn.init.normal_(module.head.weight, std=0.1)


def assert_all_grads(net: nn.Module, loss: torch.Tensor) -> None:
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.requires_grad and (p.grad is None or not torch.any(p.grad != 0))]
    assert not missing, f"no gradient reached: {missing}"


@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("use_dc", [True, False])
@pytest.mark.parametrize("use_rama", [True, False])
@pytest.mark.parametrize("phase_input", ["train_only", "always", "never"])
def test_mafusionnet_shapes_and_range(channels, use_dc, use_rama, phase_input):
    torch.manual_seed(0)
    net = MAFusionNet(channels=channels, use_dc=use_dc, use_rama=use_rama, phase_input=phase_input, **TINY)
    fringe = torch.rand(2, channels, 40, 52)  # not a multiple of 32: padded and cropped back
    phase = torch.rand(2, 1, 40, 52) * 100
    out = net(fringe, phase)
    assert out.shape == fringe.shape
    assert out.min() >= 0 and out.max() <= 1
    net.eval()
    with torch.no_grad():
        out = net(fringe, phase if phase_input == "always" else None)
    assert out.shape == fringe.shape and out.min() >= 0 and out.max() <= 1


def test_ablation_variants_lack_their_modules():
    full = MAFusionNet(**TINY)
    assert count(full, DeformConv2d) == 1 and count(full, DeformableConv2d) == 1
    assert count(full, SpatialReductionAttention) == 4 and count(full, RAMABlock) == 4
    no_dc = MAFusionNet(use_dc=False, **TINY)
    assert count(no_dc, DeformConv2d) == 0 and count(no_dc, DeformableConv2d) == 0
    assert count(no_dc, RAMABlock) == 4
    no_rama = MAFusionNet(use_rama=False, **TINY)
    for kind in (RAMABlock, SpatialReductionAttention, TransformerBlock, nn.MultiheadAttention, nn.LayerNorm):
        assert count(no_rama, kind) == 0, kind
    assert count(no_rama, DeformConv2d) == 1
    lite = MAFusionNet(rama_stages=[4, 5], **TINY)
    assert count(lite, RAMABlock) == 2
    assert MAFusionNet(phase_input="never", **TINY).phase_encoder is None
    assert count(MAFusionNet(reflection_aware=False, **TINY), ReflectionGate) == 0
    for baseline in (DcMcNet(widths=(8, 8, 16)), UNet(widths=(8, 16))):
        assert count(baseline, SpatialReductionAttention) == 0 and count(baseline, RAMABlock) == 0
    assert count(UNet(widths=(8, 16)), DeformConv2d) == 0
    assert count(DcMcNet(widths=(8, 8, 16)), DeformConv2d) > 0


@pytest.mark.parametrize("kwargs", [dict(), dict(use_dc=False, use_rama=False), dict(channels=3)])
def test_mafusionnet_gradients_reach_every_parameter(kwargs):
    torch.manual_seed(0)
    net = MAFusionNet(phase_dropout=0.0, **{**TINY, **kwargs})
    perturb_heads(net)
    channels = kwargs.get("channels", 1)
    # 64 px: the deepest stage then attends over 2x2 tokens; over a single one (32 px) the query has no
    # effect on the output, so its gradient is zero up to rounding, which some CPUs' kernels round to 0
    fringe = torch.rand(2, channels, 64, 64)
    fringe[:, :, 5:12, 5:12] = 1.0  # a saturated patch so the gate sees both cases
    out = net(fringe, torch.rand(2, 1, 64, 64) * 50)
    assert_all_grads(net, ((out - 0.3) ** 2).mean())


@pytest.mark.parametrize(
    "net",
    [
        lambda: UNet(widths=(8, 16, 32)),
        lambda: UNet(channels=3, out_channels=1, widths=(8, 16), output="logits"),
        lambda: DcMcNet(widths=(8, 8, 16)),
        lambda: DcMcNet(channels=3, widths=(8, 8, 16)),
        lambda: UNet(widths=(8, 16, 32), output="sigmoid", dropout=0.5),
    ],
)
def test_baselines_shapes_range_gradients(net):
    torch.manual_seed(0)
    net = net()
    perturb_heads(net)
    fringe = torch.rand(2, net.channels, 36, 44)
    out = net(fringe)
    expected = getattr(net, "out_channels", net.channels)
    assert out.shape == (2, expected, 36, 44)
    if getattr(net, "output_mode", "residual") != "logits":
        assert out.min() >= 0 and out.max() <= 1
    assert_all_grads(net, (out**2).mean())
    with pytest.raises(ValueError, match="no phase"):
        net(fringe, torch.zeros(2, 1, 36, 44))


def test_patch_discriminator():
    torch.manual_seed(0)
    disc = PatchDiscriminator(channels=1, widths=(8, 16, 32))
    logits = disc(torch.rand(2, 1, 64, 64), torch.rand(2, 1, 64, 64))
    assert logits.shape[:2] == (2, 1) and logits.shape[-1] > 1  # one logit per patch
    assert_all_grads(disc, logits.mean())
    with pytest.raises(ValueError, match="PatchDiscriminator"):
        disc(torch.rand(2, 1, 64, 64), torch.rand(2, 3, 64, 64))


@pytest.mark.parametrize("stride", [1, 2])
def test_grid_deform_conv_matches_torchvision(stride):
    torch.manual_seed(0)
    x = torch.randn(2, 3, 9, 11, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(4, 3, 3, 3, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(4, dtype=torch.float64, requires_grad=True)
    out_h, out_w = (9 - 1) // stride + 1, (11 - 1) // stride + 1
    offset = (torch.randn(2, 18, out_h, out_w, dtype=torch.float64) * 2).requires_grad_()  # some taps leave the image
    mask = torch.rand(2, 9, out_h, out_w, dtype=torch.float64, requires_grad=True)
    inputs = (x, offset, weight, bias, mask)
    ref = deform_conv2d(x, offset, weight, bias, stride=stride, padding=1, mask=mask)
    ours = deform_conv2d_grid(x, offset, weight, bias, mask=mask, stride=stride, padding=1)
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-10)
    probe = torch.randn_like(ref)
    grads_ref = torch.autograd.grad((ref * probe).sum(), inputs)
    grads_ours = torch.autograd.grad((ours * probe).sum(), inputs)
    for a, b in zip(grads_ours, grads_ref):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-8)


def test_deformable_conv_impls_agree_and_start_as_plain_conv():
    torch.manual_seed(0)
    layer = DeformableConv2d(3, 5, stride=2, impl="grid")
    x = torch.randn(2, 3, 16, 16)
    grid = layer(x)
    layer.impl = "torchvision"
    torch.testing.assert_close(layer(x), grid, rtol=1e-5, atol=1e-5)
    # Zero-initialised offsets and mask 2*sigmoid(0) = 1: a plain strided convolution.
    plain = nn.functional.conv2d(x, layer.conv.weight, layer.conv.bias, stride=2, padding=1)
    torch.testing.assert_close(grid, plain, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="impl"):
        DeformableConv2d(3, 5, impl="cuda")


def test_residual_output_starts_at_identity_outside_saturation():
    net = MAFusionNet(**TINY).eval()
    fringe = torch.rand(1, 1, 32, 32) * 0.9
    fringe[..., 10:14, 10:14] = 1.0
    with torch.no_grad():
        out = net(fringe)
    saturated = fringe >= 254 / 255
    torch.testing.assert_close(out[~saturated], fringe[~saturated])
    assert torch.all(out[saturated] == 0.5)


def test_phase_input_modes():
    torch.manual_seed(0)
    fringe, phase = torch.rand(4, 1, 32, 32), torch.rand(4, 1, 32, 32) * 60
    net = MAFusionNet(phase_input="train_only", phase_dropout=0.0, **TINY)
    perturb_heads(net)
    net.train()
    assert not torch.allclose(net(fringe, phase), net(fringe, None))  # training: the phase is used
    net.eval()
    with torch.no_grad():  # inference: the phase is ignored (paper 3.2.1)
        torch.testing.assert_close(net(fringe, phase), net(fringe, None))
    always = MAFusionNet(phase_input="always", **TINY).eval()
    with pytest.raises(ValueError, match="always"):
        always(fringe, None)
    with pytest.raises(ValueError, match="phase must be"):
        MAFusionNet(**TINY)(fringe, phase[:, :, :, :5].expand(4, 2, 32, 5))


def test_phase_dropout_zeroes_whole_samples():
    torch.manual_seed(1)
    net = MAFusionNet(phase_dropout=0.5, **TINY).train()
    feats = net._phase_features(torch.rand(64, 1, 32, 32), torch.zeros(64, 1, 32, 32))
    dropped = (feats.flatten(1).abs().sum(1) == 0).float().mean()
    assert 0.25 < dropped < 0.75


def test_encode_phase_handles_nan():
    phase = torch.tensor([[[[0.0, float("nan")], [3.14159, 10.0]]]])
    enc = encode_phase(phase, scale=10.0)
    assert enc.shape == (1, 4, 2, 2) and torch.isfinite(enc).all()
    assert enc[0, :, 0, 1].abs().sum() == 0 and enc[0, 0, 1, 1] == 1 and enc[0, 3, 1, 1] == 1


def test_reflection_map_and_gate():
    fringe = torch.tensor([[[[0.0, 0.5], [1.0, 0.9]]], [[[0.5, 0.5], [0.5, 0.5]]]])
    refl = reflection_map(fringe)
    assert refl.shape == (2, 2, 2, 2)
    assert refl[0, 0].tolist() == [[0, 0], [1, 0]] and refl[0, 1].tolist() == [[1, 0], [0, 0]] and refl[1].sum() == 0
    gate = ReflectionGate(3, 2)
    out = gate(torch.ones(1, 3, 4, 4), torch.zeros(1, 2, 4, 4), torch.zeros(1, 2, 4, 4))
    assert out.shape == (1, 3, 4, 4) and (out > 0.8).all()  # open at initialisation


def test_input_validation_messages():
    net = MAFusionNet(**TINY)
    with pytest.raises(ValueError, match=r"\(B, 1, H, W\)"):
        net(torch.rand(2, 3, 32, 32))
    with pytest.raises(ValueError, match="widths"):
        MAFusionNet(widths=(8, 8))
    with pytest.raises(ValueError, match="phase_input"):
        MAFusionNet(phase_input="sometimes")
    with pytest.raises(ValueError, match="rama_stages"):
        MAFusionNet(rama_stages=[1])
    with pytest.raises(ValueError, match="divisible"):
        RAMABlock(6, heads=4)
