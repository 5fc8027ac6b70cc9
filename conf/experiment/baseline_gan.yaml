# @package _global_
# pix2pix-style GAN baseline (paper ref. [17]), no MGAF; widths at the tiny preset's scale on the CPU.
defaults:
  - override /model: gan
  - override /augment: none
experiment_name: baseline_gan
model:
  crop_size: ${data.crop_size}
  scheduler: null
  net:
    widths: [12, 24, 32, 48, 64]
  discriminator:
    widths: [16, 32, 64, 64]
trainer:
  gradient_clip_val: null      # the GAN steps its two optimisers by hand (manual optimisation)
