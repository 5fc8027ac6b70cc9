"""pix2pix-style GAN fringe inpainting baseline (paper ref. [17]): U-Net generator, PatchGAN, L1 + adversarial."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F

from src.models.common import build, configure_optimizers, frames_to_net, plain
from src.models.restoration_module import RestorationModule


class GANModule(RestorationModule):
    """Conditional GAN trained with Lightning manual optimisation (one D step, then one G step per batch).

    D: ``loss_D = (BCE(D(x, y), 1) + BCE(D(x, G(x)), 0)) / 2``.
    G: ``loss_G = adversarial * BCE(D(x, G(x)), 1) + l1 * |G(x) - y|`` (pix2pix: 1 and 100).
    The generator is ``net`` (same checkpoint keys ``net.*`` as a restoration
    checkpoint, so the restorer can rebuild it from ``hyper_parameters.net``);
    the discriminator config is saved as ``discriminator``. Validation / test are
    the restoration module's (fringe loss for comparison, decode metrics).
    Batch keys: as ``RestorationModule``.

    Args:
        discriminator: ``PatchDiscriminator`` config (``channels`` filled in).
        l1, adversarial: generator loss weights.
        optimizer: partial config for both nets (default Adam(lr=2e-4, betas=(0.5, 0.999)), pix2pix).
        Other arguments: see ``RestorationModule``; ``phase_input`` must be ``never``.
    """

    model_kind = "gan"

    def __init__(
        self,
        net: Mapping,
        discriminator: Mapping,
        l1: float = 100.0,
        adversarial: float = 1.0,
        optimizer: Any = None,
        scheduler: Any = None,
        phase_input: str = "never",
        **kwargs: Any,
    ) -> None:
        disc_cfg = plain(discriminator, "discriminator")
        if disc_cfg is None:
            raise ValueError("GANModule: a discriminator config with _target_ is required")
        self._gan_hparams = {"discriminator": disc_cfg, "l1": float(l1), "adversarial": float(adversarial)}
        super().__init__(net, optimizer=optimizer, scheduler=scheduler, phase_input=phase_input, **kwargs)
        if phase_input != "never":
            raise ValueError(f"GANModule: phase_input must be 'never' (the pix2pix baseline sees only the fringe), got {phase_input!r}")
        if disc_cfg.setdefault("channels", self.hparams.frames) != self.hparams.frames:
            raise ValueError(f"GANModule: discriminator.channels={disc_cfg['channels']} but frames={self.hparams.frames}")
        self.discriminator = build(disc_cfg, "discriminator")
        self.automatic_optimization = False

    def _extra_hparams(self) -> dict:
        return dict(self._gan_hparams)

    def training_step(self, batch: Mapping[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        opt_g, opt_d = self.optimizers()
        per_call = self.hparams.frames
        condition = frames_to_net(self._batch_frames(batch, self.input_key), per_call)
        target = frames_to_net(self._target(batch), per_call)
        fake = self.net(condition)

        self.toggle_optimizer(opt_d)
        real_logits = self.discriminator(condition, target)
        fake_logits = self.discriminator(condition, fake.detach())
        loss_d = 0.5 * (
            F.binary_cross_entropy_with_logits(real_logits, torch.ones_like(real_logits))
            + F.binary_cross_entropy_with_logits(fake_logits, torch.zeros_like(fake_logits))
        )
        opt_d.zero_grad()
        self.manual_backward(loss_d)
        opt_d.step()
        self.untoggle_optimizer(opt_d)

        self.toggle_optimizer(opt_g)
        fool_logits = self.discriminator(condition, fake)
        adversarial = F.binary_cross_entropy_with_logits(fool_logits, torch.ones_like(fool_logits))
        l1 = F.l1_loss(fake, target)
        loss_g = self.hparams.adversarial * adversarial + self.hparams.l1 * l1
        opt_g.zero_grad()
        self.manual_backward(loss_g)
        opt_g.step()
        self.untoggle_optimizer(opt_g)

        size = condition.shape[0]
        self.log_dict(
            {"train/loss_d": loss_d, "train/loss_g": loss_g, "train/loss_adv": adversarial, "train/loss_l1": l1},
            on_step=True, on_epoch=True, batch_size=size,
        )
        self.log("train/loss", loss_g, prog_bar=True, on_step=True, on_epoch=True, batch_size=size)
        return loss_g.detach()

    def on_train_epoch_end(self) -> None:
        schedulers = self.lr_schedulers()
        for scheduler in schedulers if isinstance(schedulers, list) else [schedulers] if schedulers else []:
            scheduler.step()

    def configure_optimizers(self):
        default = {"_target_": "torch.optim.Adam", "lr": 2e-4, "betas": [0.5, 0.999], "fused": True}
        optimizer = self.optimizer_config if self.optimizer_config is not None else default
        gen = configure_optimizers(self, optimizer, self.scheduler_config, self.net.parameters())
        disc = configure_optimizers(self, optimizer, self.scheduler_config, self.discriminator.parameters())
        if isinstance(gen, dict):
            return [gen["optimizer"], disc["optimizer"]], [gen["lr_scheduler"], disc["lr_scheduler"]]
        return [gen, disc]
