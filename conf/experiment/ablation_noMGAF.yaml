# @package _global_
# (a) of paper table 3: no MGAF augmentation, the net unchanged.
defaults:
  - override /augment: none
experiment_name: ablation_noMGAF
