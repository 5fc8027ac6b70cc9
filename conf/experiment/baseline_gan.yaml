# @package _global_
# pix2pix-style GAN baseline (paper ref. [17]; gan_tiny, sized like mafusionnet_tiny), no MGAF.
# Paper scale: python -m src.train +experiment=paper model=gan augment=none experiment_name=baseline_gan trainer.gradient_clip_val=null
defaults:
  - override /model: gan_tiny
  - override /augment: none
experiment_name: baseline_gan
trainer:
  gradient_clip_val: null      # the GAN steps its two optimisers by hand (manual optimisation)
