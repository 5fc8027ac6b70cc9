# @package _global_
# (d) of paper table 3: neither deformable conv nor RAMA, MGAF kept.
defaults:
  - override /augment: mgaf
experiment_name: ablation_noDC_noRAMA
model:
  net:
    use_dc: false
    use_rama: false
