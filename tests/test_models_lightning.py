"""Lightning modules: configs, train/val steps with decode metrics, checkpoint contract, CPU overfit."""

from __future__ import annotations

import math
from pathlib import Path

import hydra
import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from torch.utils.data import DataLoader

from src.models.components.mafusionnet import MAFusionNet
from src.models.gan_module import GANModule
from src.models.losses import FringeLoss
from src.models.restoration_module import RestorationModule
from src.models.segmenter_module import SegmenterModule
from src.data.toy_fringes import toy_batch

CONF = str(Path(__file__).resolve().parents[1] / "conf")
PERIOD = 16.0
TINY_NET = {
    "_target_": "src.models.components.mafusionnet.MAFusionNet",
    "stem_width": 4, "phase_width": 4, "widths": [8, 8, 16, 16, 16],
    "depths": [1, 1, 1, 1], "heads": [1, 1, 2, 2], "mlp_ratio": 2.0,
}
CONTRACT_KEYS = {"model_kind", "net", "sequence", "steps", "frames", "bit_depth", "phase_input", "crop_size"}



pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

def toy_loader(n: int = 4, size: int = 32, seed: int = 0, batch_size: int = 2) -> DataLoader:
    batch = toy_batch(n, size, seed=seed)
    samples = [{k: v[i] for k, v in batch.items()} for i in range(n)]
    return DataLoader(samples, batch_size=batch_size)


def trainer(tmp_path: Path, **kwargs) -> L.Trainer:
    defaults = dict(
        accelerator="cpu", devices=1, max_steps=2, limit_val_batches=1, logger=False, enable_progress_bar=False,
        enable_model_summary=False, default_root_dir=str(tmp_path), num_sanity_val_steps=0,
    )
    return L.Trainer(**{**defaults, **kwargs})


def check_checkpoint(path: Path, kind: str) -> dict:
    ckpt = torch.load(path, weights_only=True, map_location="cpu")  # no pickled modules / partials / DictConfigs
    hparams = ckpt["hyper_parameters"]
    assert CONTRACT_KEYS <= set(hparams)
    assert hparams["model_kind"] == kind and "_target_" in hparams["net"]
    assert "optimizer" not in hparams and "scheduler" not in hparams
    return ckpt


@pytest.mark.parametrize(
    "name", ["mafusionnet_tiny", "mafusionnet_paper", "mafusionnet_lite", "mafusionnet_no_dc", "mafusionnet_no_rama",
             "mafusionnet_no_dc_rama", "unet", "dcmcnet", "gan", "segmenter", "unet_tiny", "dcmcnet_tiny", "gan_tiny"],
)
def test_model_configs_instantiate(name):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(overrides=[f"+model={name}"])
    module = hydra.utils.instantiate(cfg.model)
    assert isinstance(module, L.LightningModule)
    assert module.hparams.net["_target_"] == cfg.model.net._target_
    if name.startswith("mafusionnet"):
        # The tiny CPU preset drops E_phi (its fringe head starts from the capture's phase).
        assert module.hparams.phase_input == ("never" if name == "mafusionnet_tiny" else "train_only")
        assert isinstance(module.net, MAFusionNet)
        assert module.net.use_dc == ("no_dc" not in name) and module.net.use_rama == ("no_rama" not in name and "dc_rama" not in name)


def test_loss_config_override():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(overrides=["+model=mafusionnet_tiny", "loss@model.loss=fringe_npr", "model.net.use_dc=false"])
    module = hydra.utils.instantiate(cfg.model)
    assert isinstance(module.loss, FringeLoss) and module.loss.npr_weight == 4.0 and not module.net.use_dc


@pytest.mark.parametrize("frames", [1, "N"])
def test_restoration_fit_validate_checkpoint(tmp_path, frames):
    torch.manual_seed(0)
    module = RestorationModule(net=TINY_NET, sequence="ps3", frames=frames, period=PERIOD, crop_size=32)
    run = trainer(tmp_path)
    run.fit(module, toy_loader(), toy_loader(seed=1))
    metrics = run.callback_metrics
    for key in ("val/loss", "val/fringe_psnr", "val/fringe_ssim", "val/aae_truth", "val/aae_ref12", "val/coverage_raw",
                "val/coverage_accurate", "val/capture/coverage_raw", "val/capture/aae_truth", "val/aae_ref12_matte_gray",
                "val/coverage_matte_gray_accurate"):
        assert key in metrics and math.isfinite(float(metrics[key])), key
    # The capture itself (3-step on the shiny part) misses the clipped points.
    assert float(metrics["val/capture/coverage_raw"]) < 0.95
    path = tmp_path / "last.ckpt"
    run.save_checkpoint(path)
    ckpt = check_checkpoint(path, "restoration")
    hp = ckpt["hyper_parameters"]
    assert hp["frames"] == (1 if frames == 1 else 3) and hp["steps"] == 3 and hp["net"]["channels"] == hp["frames"]
    assert hp["phase_input"] == "train_only" and hp["net"]["phase_input"] == "train_only"
    # trained on a plain loader: the camera periods are measured on its dataset's samples
    assert hp["camera_period"]["low"] <= hp["camera_period"]["median"] <= hp["camera_period"]["high"]
    # Rebuild the way the restorer does: net from hyper_parameters.net, weights under "net.".
    net = hydra.utils.instantiate(hp["net"]).eval()
    net.load_state_dict({k[4:]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")})
    loaded = RestorationModule.load_from_checkpoint(path, map_location="cpu").eval()
    frames_in = toy_batch(1, 32, seed=5)["shiny/ps3"]
    with torch.no_grad():
        expected = loaded(frames_in)
        per_call = hp["frames"]
        direct = net(frames_in.reshape(-1, per_call, 32, 32)).reshape(1, 3, 32, 32)
    torch.testing.assert_close(direct, expected)
    module.eval()
    with torch.no_grad():
        torch.testing.assert_close(module(frames_in), expected)


def test_restoration_phase_from_capture_reaches_net(tmp_path):
    """phase_input=train_only decodes the capture in training; the net's E_phi gets gradients."""
    torch.manual_seed(0)
    net = dict(TINY_NET, phase_dropout=0.0)
    module = RestorationModule(net=net, period=PERIOD)
    batch = toy_batch(2, 32)
    module.train()
    phase = module._phase(batch, batch["shiny/ps3"])
    assert phase.shape == (2, 1, 32, 32)
    assert torch.isnan(phase).any() and torch.isfinite(phase).any()  # clipped pixels have no phase
    module.eval()
    assert module._phase(batch, batch["shiny/ps3"]) is None


def test_module_contract_errors():
    with pytest.raises(ValueError, match="channels"):
        RestorationModule(net=dict(TINY_NET, channels=3), frames=1)
    with pytest.raises(ValueError, match="phase_input"):
        RestorationModule(net=dict(TINY_NET, phase_input="never"), phase_input="train_only")
    with pytest.raises(ValueError, match="takes no phase"):
        RestorationModule(net={"_target_": "src.models.components.unet.UNet", "widths": [8, 16]}, phase_input="always")
    with pytest.raises(ValueError, match="model_kind"):
        RestorationModule(net=TINY_NET, model_kind="gan")
    with pytest.raises(ValueError, match="sequence"):
        RestorationModule(net=TINY_NET, sequence="gray")
    with pytest.raises(KeyError, match="shiny/ps4"):
        RestorationModule(net=TINY_NET, sequence="ps4", period=PERIOD).training_step(toy_batch(1, 32), 0)
    with pytest.raises(ValueError, match="period"):
        _ = RestorationModule(net=TINY_NET).period


def test_gan_manual_optimisation_and_checkpoint(tmp_path):
    torch.manual_seed(0)
    module = GANModule(
        net={"_target_": "src.models.components.unet.UNet", "widths": [8, 16], "dropout": 0.5},
        discriminator={"_target_": "src.models.components.patchgan.PatchDiscriminator", "widths": [8, 16]},
        period=PERIOD, crop_size=32,
    )
    before_g = [p.detach().clone() for p in module.net.parameters()]
    before_d = [p.detach().clone() for p in module.discriminator.parameters()]
    run = trainer(tmp_path, max_steps=4)  # manual optimisation: each batch counts one step per optimizer
    run.fit(module, toy_loader(), toy_loader(seed=1))
    assert any(not torch.equal(a, b) for a, b in zip(before_g, module.net.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(before_d, module.discriminator.parameters()))
    assert {"train/loss_d", "train/loss_g", "val/aae_truth"} <= set(run.callback_metrics)
    path = tmp_path / "gan.ckpt"
    run.save_checkpoint(path)
    ckpt = check_checkpoint(path, "gan")
    assert ckpt["hyper_parameters"]["discriminator"]["_target_"].endswith("PatchDiscriminator")
    loaded = GANModule.load_from_checkpoint(path, map_location="cpu")
    assert isinstance(loaded.discriminator, torch.nn.Module)


def test_segmenter_fit_iou_checkpoint(tmp_path):
    torch.manual_seed(0)
    module = SegmenterModule(
        net={"_target_": "src.models.components.unet.UNet", "out_channels": 1, "widths": [8, 16], "output": "logits"},
        optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-2}, crop_size=32,
    )
    run = trainer(tmp_path, max_epochs=15, max_steps=-1, limit_val_batches=2, check_val_every_n_epoch=15)
    run.fit(module, toy_loader(4), toy_loader(4, seed=1))
    assert float(run.callback_metrics["val/iou"]) > 0.6  # an ellipse on a dark background is easy
    path = tmp_path / "seg.ckpt"
    run.save_checkpoint(path)
    hp = check_checkpoint(path, "segmenter")["hyper_parameters"]
    assert hp["frames"] == 3 and hp["input_keys"] == ["shiny/ps3"]
    loaded = SegmenterModule.load_from_checkpoint(path, map_location="cpu").eval()
    mask = loaded.predict_mask(toy_batch(1, 32)["shiny/ps3"])
    assert mask.shape == (1, 32, 32) and mask.dtype == torch.bool


def recalibrated_eval(net: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Eval-mode output after re-estimating BatchNorm statistics on ``x`` (a 60-step run's EMA still lags)."""
    norms = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # cumulative average
    net.train()
    with torch.no_grad():
        net(x)
        net.eval()
        out = net(x)
    for norm in norms:
        norm.momentum = 0.1
    net.train()
    return out


def test_overfit_fringe_head_restores_the_phase_of_clipped_pixels():
    """The tiny preset as configured (fringe head, normalised target): a short CPU overfit
    puts the phase of clipped pixels far closer to the matte twin's than the capture's."""
    from src.models.components.fringe_space import ideal_fringes
    from src.structured_light.decode import phase_usable
    from src.structured_light.decode import wrapped_phase

    torch.manual_seed(0)
    batch = toy_batch(2, 48, sequences=(3,), seed=3)
    x, y = batch["shiny/ps3"].float(), batch["diffuse/ps3"].float()
    clipped = (x >= 254 / 255).any(1)
    assert clipped.float().mean() > 0.05
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(overrides=["+model=mafusionnet_tiny"])
    assert cfg.model.net.output == "fringe" and cfg.model.target == "normalised"
    net = hydra.utils.instantiate(cfg.model.net, channels=3, phase_input="never")
    target = ideal_fringes(y, phase_usable(y, underexposure=0.0))
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    loss_fn = FringeLoss()
    for _ in range(60):
        optimizer.zero_grad()
        loss_fn(net(x), target).backward()
        optimizer.step()

    def phase_error(frames):
        d = wrapped_phase(frames) - wrapped_phase(y)
        return float((torch.remainder(d + math.pi, 2 * math.pi) - math.pi).abs()[clipped].mean())

    restored = phase_error(recalibrated_eval(net, x))
    assert restored < 0.5 * phase_error(x), (restored, phase_error(x))


def test_overfit_restores_saturated_pixels_better_than_identity():
    """A short CPU overfit of the tiny preset on toy saturated fringes: loss falls, clipped pixels beat the capture."""
    torch.manual_seed(0)
    batch = toy_batch(2, 48, sequences=(3,), seed=3)
    x, y = batch["shiny/ps3"].reshape(-1, 1, 48, 48), batch["diffuse/ps3"].reshape(-1, 1, 48, 48)
    saturated = x >= 254 / 255
    assert saturated.float().mean() > 0.03
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(overrides=["+model=mafusionnet_tiny"])
    # the tiny preset's net body, with the paper's residual head (one frame per call)
    net = hydra.utils.instantiate(cfg.model.net, channels=1, phase_input="never", output="residual", confidence_floor=0.0,
                                  kernel_size=0)
    loss_fn = FringeLoss()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)

    def saturated_mse() -> float:
        return float(((recalibrated_eval(net, x) - y) ** 2)[saturated].mean())

    identity = float(((x - y) ** 2)[saturated].mean())
    start = saturated_mse()  # the untrained residual output: mid-grey fill in clipped pixels
    losses = []
    for _ in range(60):
        optimizer.zero_grad()
        loss = loss_fn(net(x), y)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    final = saturated_mse()
    assert sum(losses[-5:]) / 5 < 0.5 * losses[0], losses
    assert final < 0.25 * identity, (final, identity)
    assert final < 0.5 * start, (final, start)


def test_channels_last_and_order_augment_options_of_the_tiny_preset():
    """``channels_last``: the same net in oneDNN's layout gives the same outputs and gradients (up to
    rounding); ``order_augment``: each sample's input and target are reordered alike, in one of the
    stack's N-step orderings."""
    from src.models.components.fringe_space import stack_orderings

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(overrides=["+model=mafusionnet_tiny", "model.crop_size=32"])
    torch.manual_seed(0)
    plain = hydra.utils.instantiate({**cfg.model, "channels_last": False, "period": PERIOD}, _recursive_=False)
    fast = hydra.utils.instantiate({**cfg.model, "channels_last": True, "period": PERIOD}, _recursive_=False)
    fast.net.load_state_dict(plain.net.state_dict())
    for name, p in plain.net.named_parameters():      # leave the zero-initialised heads' identity start
        if "output" in name:
            torch.nn.init.normal_(p, std=0.05)
    fast.net.load_state_dict(plain.net.state_dict())
    fast.setup("fit")
    x = toy_batch(2, 64, sequences=(3,), seed=1)["shiny/ps3"].float()
    assert next(p for p in fast.net.parameters() if p.ndim == 4).is_contiguous(memory_format=torch.channels_last)
    out_plain, out_fast = plain(x), fast(x)
    assert torch.allclose(out_plain, out_fast, atol=1e-5)
    out_plain.square().mean().backward()
    out_fast.square().mean().backward()
    for (name, a), b in zip(plain.net.named_parameters(), fast.net.parameters()):
        assert torch.allclose(a.grad, b.grad, atol=1e-5, rtol=1e-3), name

    target = x.flip(-1)
    torch.manual_seed(1)
    frames, reordered = plain._reorder(x, target)
    orders = {tuple(o) for o in stack_orderings(3)}
    for i in range(x.shape[0]):
        order = next(o for o in orders if torch.equal(frames[i], x[i, list(o)]))
        assert torch.equal(reordered[i], target[i, list(order)])
