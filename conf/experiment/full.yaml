# @package _global_
# (e) of paper table 3: the full MA-FusionNet, MGAF + DC + RAMA (tiny preset on the CPU;
# combine with +experiment=paper or model=mafusionnet_paper for the paper's widths).
defaults:
  - override /model: mafusionnet_tiny
  - override /augment: mgaf
experiment_name: full
