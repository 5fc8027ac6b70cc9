# @package _global_
# Paper scale (section 4.2) for a GPU: Adam lr 1e-4 with StepLR, batch 64,
# 100 epochs, 3000 scenes split 70/20/10, the paper-width MA-FusionNet with MGAF.
#   python -m src.train +experiment=paper                 # one GPU
#   python -m src.train +experiment=paper trainer=ddp     # all GPUs of the node (docs/training.md)
defaults:
  - override /model: mafusionnet_paper
  - override /augment: mgaf
  - override /trainer: gpu
experiment_name: paper
data:
  scenes:
    n: 3000
    size: [256, 256]
    cache: disk                # rendered once, reused by every later paper-scale run
  crop_size: 256
  batch_size: 64
  eval_batch_size: 16
  num_workers: 8
  pin_memory: true
model:
  frames: 1                    # the paper restores one frame per forward
  optimizer:
    lr: 1.0e-4
  scheduler:
    _target_: torch.optim.lr_scheduler.StepLR
    _partial_: true
    step_size: 30
    gamma: 0.5
trainer:
  max_epochs: 100
  max_time: null
  log_every_n_steps: 20
