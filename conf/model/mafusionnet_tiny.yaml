# MA-FusionNet, `tiny` preset: same structure as `paper`, widths cut so it trains on 2 CPU cores.
defaults:
  - mafusionnet_paper
  - _self_

crop_size: ${oc.select:data.crop_size,128}
optimizer:
  lr: 2.0e-3
scheduler: null
net:
  stem_width: 4                 # full-resolution layers dominate the CPU time: keep them thin
  phase_width: 4
  widths: [12, 16, 24, 32, 48]
  depths: [1, 1, 1, 1]
  heads: [1, 1, 2, 2]
  mlp_ratio: 2.0
  decoder_depth: 1
