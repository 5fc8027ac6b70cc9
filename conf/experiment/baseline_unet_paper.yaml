# @package _global_
# The plain U-Net baseline at paper scale (conf/experiment/paper.yaml: data, schedule, 100 epochs) with the
# paper-width net (conf/model/unet.yaml); the GPU study (conf/sweep/paper_tables_gpu.yaml) runs it.
defaults:
  - paper
  - override /model: unet
  - override /augment: none
experiment_name: baseline_unet
