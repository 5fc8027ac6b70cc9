# MA-FusionNet, `lite` preset (paper 5.2: RAMA's cost is a limitation): RAMA only in the two
# coarsest stages (where attention is cheap), narrower high-resolution stages, one conv per decoder level.
defaults:
  - mafusionnet_paper
  - _self_

net:
  stem_width: 8
  phase_width: 4
  widths: [24, 48, 96, 192, 256]
  depths: [1, 1, 2, 1]
  mlp_ratio: 2.0
  rama_stages: [4, 5]
  decoder_depth: 1
