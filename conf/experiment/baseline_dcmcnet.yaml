# @package _global_
# DcMcNet-style baseline (paper ref. [19]), no MGAF; widths at the tiny preset's scale on the CPU.
defaults:
  - override /model: dcmcnet
  - override /augment: none
experiment_name: baseline_dcmcnet
model:
  crop_size: ${data.crop_size}
  optimizer:
    lr: 2.0e-3
  scheduler: null
  net:
    widths: [12, 24, 32, 48, 64]
