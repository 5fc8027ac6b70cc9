# Plain U-Net restoration baseline (same residual output and loss as MA-FusionNet).
defaults:
  - restoration_base
  - _self_
phase_input: never
net:
  _target_: src.models.components.unet.UNet
  widths: [16, 32, 64, 128, 256]   # same pyramid as mafusionnet_paper / dcmcnet
  output: residual
