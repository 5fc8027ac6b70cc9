# @package _global_
# (e) of paper table 3: the full MA-FusionNet, MGAF + DC + RAMA, at the model preset in use
# (tiny by default; paper scale: +experiment=[paper,full]).
defaults:
  - override /augment: mgaf
experiment_name: full
