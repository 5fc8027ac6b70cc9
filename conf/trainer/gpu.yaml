defaults:
  - default
accelerator: gpu
devices: 1
# Bilinear upsampling backward has no deterministic CUDA kernel: "warn", not true.
deterministic: false
