# @package _global_
# The DcMcNet-style baseline at paper scale (conf/experiment/paper.yaml: data, schedule, 100 epochs) with the
# paper-width net (conf/model/dcmcnet.yaml); the GPU study (conf/sweep/paper_tables_gpu.yaml) runs it.
defaults:
  - paper
  - override /model: dcmcnet
  - override /augment: none
experiment_name: baseline_dcmcnet
