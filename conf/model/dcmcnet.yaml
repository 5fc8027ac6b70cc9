# DcMcNet-style baseline (paper ref. [19]): deformable + dilated multi-scale residual blocks, no attention.
defaults:
  - restoration_base
  - _self_
phase_input: never
net:
  _target_: src.models.components.dcmcnet.DcMcNet
  widths: [16, 32, 64, 128, 256]   # MA-FusionNet paper preset's pyramid (stem 16 at full res, then 32..256)
  blocks: 2
  dilations: [2, 4]
  output: residual
  dc_impl: auto
