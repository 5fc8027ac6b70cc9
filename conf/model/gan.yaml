# pix2pix-style GAN inpainting baseline (paper ref. [17]): U-Net generator, 70x70 PatchGAN, L1 x100 + adversarial.
defaults:
  - restoration_base
  - _self_
_target_: src.models.gan_module.GANModule
phase_input: never
l1: 100.0
adversarial: 1.0
optimizer:
  lr: 2.0e-4
  betas: [0.5, 0.999]
net:
  _target_: src.models.components.unet.UNet
  widths: [16, 32, 64, 128, 256]
  output: residual
  dropout: 0.5
discriminator:
  _target_: src.models.components.patchgan.PatchDiscriminator
  widths: [64, 128, 256, 512]
