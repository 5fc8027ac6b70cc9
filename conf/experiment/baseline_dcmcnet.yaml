# @package _global_
# DcMcNet-style baseline (paper ref. [19]; dcmcnet_tiny, sized like mafusionnet_tiny), no MGAF.
# Paper scale: python -m src.train +experiment=paper model=dcmcnet augment=none experiment_name=baseline_dcmcnet
defaults:
  - override /model: dcmcnet_tiny
  - override /augment: none
experiment_name: baseline_dcmcnet
