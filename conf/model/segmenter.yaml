# MGAF step 1 (paper 3.1): U-Net foreground segmenter on the captured phase-shift frames, BCE + Dice, IoU.
defaults:
  - /loss@loss: segmentation
  - _self_

_target_: src.models.segmenter_module.SegmenterModule
_recursive_: false
sequence: ps3
input_prefix: shiny           # input = the N frames of shiny/<sequence>
target_key: truth/mask
threshold: 0.5
bit_depth: 8
crop_size: ${oc.select:data.crop_size,128}
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
  fused: true
scheduler: null
net:
  _target_: src.models.components.unet.UNet
  out_channels: 1
  widths: [8, 16, 32, 64]
  output: logits
