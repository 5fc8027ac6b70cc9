# @package _global_
# (c) of paper table 3: RAMA blocks replaced by residual conv blocks.
defaults:
  - override /augment: mgaf
experiment_name: ablation_noRAMA
model:
  net:
    use_rama: false
