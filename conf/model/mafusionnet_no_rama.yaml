# Ablation (c) of paper table 3: RAMA blocks replaced by plain residual conv blocks (no attention at all).
defaults:
  - mafusionnet_paper
  - _self_
net:
  use_rama: false
