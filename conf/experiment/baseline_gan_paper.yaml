# @package _global_
# The GAN (pix2pix) baseline at paper scale (conf/experiment/paper.yaml: data, schedule, 100 epochs) with the
# paper-width net (conf/model/gan.yaml); the GPU study (conf/sweep/paper_tables_gpu.yaml) runs it.
defaults:
  - paper
  - override /model: gan
  - override /augment: none
experiment_name: baseline_gan
trainer:
  gradient_clip_val: null      # the GAN steps its two optimisers by hand (manual optimisation)
