# Plain U-Net baseline sized like mafusionnet_tiny, for CPU comparisons.
defaults:
  - unet
  - _self_
crop_size: ${oc.select:data.crop_size,128}
optimizer:
  lr: 2.0e-3
scheduler: null
net:
  widths: [6, 12, 24, 32, 48, 64]
