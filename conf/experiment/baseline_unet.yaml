# @package _global_
# Plain U-Net restoration baseline, trained like the full model but without MGAF.
# Widths cut to the tiny preset's scale on the CPU (model.net.widths=[32,64,128,256,320] for the paper's).
defaults:
  - override /model: unet
  - override /augment: none
experiment_name: baseline_unet
model:
  crop_size: ${data.crop_size}
  optimizer:
    lr: 2.0e-3
  scheduler: null
  net:
    widths: [12, 24, 32, 48, 64]
