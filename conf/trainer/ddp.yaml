# Several GPUs / nodes through Lightning's own DDP strategy.
# One node, all GPUs:   python -m src.train trainer=ddp
# torchrun / SLURM:     see docs/training.md (devices and num_nodes must match the launch).
defaults:
  - default
accelerator: gpu
strategy: ddp
devices: -1
num_nodes: 1
sync_batchnorm: true
use_distributed_sampler: true
