# pix2pix-style GAN baseline sized like mafusionnet_tiny, for CPU comparisons.
defaults:
  - gan
  - _self_
crop_size: ${oc.select:data.crop_size,128}
scheduler: null
net:
  widths: [6, 12, 24, 32, 48, 64]
discriminator:
  widths: [16, 32, 64, 64]
