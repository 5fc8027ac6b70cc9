# @package _global_
# MGAF step 1: the U-Net foreground segmenter. Its checkpoint feeds
# augment.transform.mask_source=segmenter augment.transform.mask_checkpoint=<ckpt>.
defaults:
  - override /model: segmenter
  - override /augment: none
experiment_name: segmenter
monitor:
  metric: val/iou
  mode: max
data:
  keys:
    - shiny/${data.sequence}
    - truth/mask
  val_keys:
    - shiny/${data.sequence}
    - truth/mask
evaluate:
  enabled: false               # the pipeline evaluation is for restoration models
