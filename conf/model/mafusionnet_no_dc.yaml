# Ablation (b) of paper table 3: stage-1 deformable conv replaced by a standard conv.
defaults:
  - mafusionnet_paper
  - _self_
net:
  use_dc: false
