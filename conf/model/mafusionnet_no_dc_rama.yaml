# Ablation (d) of paper table 3: neither deformable conv nor RAMA.
defaults:
  - mafusionnet_paper
  - _self_
net:
  use_dc: false
  use_rama: false
