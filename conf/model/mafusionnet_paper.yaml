# MA-FusionNet, `paper` preset (paper 3.2): DC stage 1, RAMA in stages 2-5, reflection-gated decoder.
# Widths are ours (the paper gives none): PVT-tiny heads / SR ratios on a U-Net-sized pyramid.
defaults:
  - restoration_base
  - _self_

net:
  _target_: src.models.components.mafusionnet.MAFusionNet
  stem_width: 16
  phase_width: 8
  widths: [32, 64, 128, 256, 320]
  depths: [1, 1, 2, 1]
  heads: [1, 2, 4, 8]
  sr_ratios: [8, 4, 2, 1]
  mlp_ratio: 4.0
  reduction: 4
  decoder_depth: 2
  use_dc: true
  use_rama: true
  rama_stages: null           # null = all of stages 2-5
  reflection_aware: true
  phase_dropout: 0.5
  output: residual            # residual: clamp(input + correction) | sigmoid
  kernel_size: 0              # output fringe only: K > 0 filters the capture's phase by a predicted K x K kernel per pixel
  kernel_compensation: false  # output fringe only: rotate the neighbours by the local phase ramp before the kernel
  normalised_input: false     # also feed E_s the amplitude-normalised fringes + log modulation (needs frames: N)
  dc_impl: auto               # auto: torchvision on CUDA, grid_sample form on CPU (same numbers)
