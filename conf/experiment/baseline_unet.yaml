# @package _global_
# Plain U-Net restoration baseline (the models layer's unet_tiny: sized like mafusionnet_tiny), no MGAF.
# Paper scale: python -m src.train +experiment=paper model=unet augment=none experiment_name=baseline_unet
defaults:
  - override /model: unet_tiny
  - override /augment: none
experiment_name: baseline_unet
