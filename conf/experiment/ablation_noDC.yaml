# @package _global_
# (b) of paper table 3: the stage-1 deformable conv replaced by a standard conv.
defaults:
  - override /augment: mgaf
experiment_name: ablation_noDC
model:
  net:
    use_dc: false
