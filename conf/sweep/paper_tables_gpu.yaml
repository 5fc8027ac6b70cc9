# @package _global_
# The paper's study at paper scale, for one GPU (docs/results.md, "Paper scale"): the same 8 nets x
# 3 seeds as sweep=paper_tables, each at conf/experiment/paper.yaml's settings (3000 scenes of
# 256x256, batch 64, 100 epochs, the paper-width nets), tested on the twin's test split and the
# path-traced suite:
#   python -m src.generate renderer=pathtraced suite=validation
#   python -m src.train sweep=paper_tables_gpu
#   python -m src.report study=paper_tables_gpu
defaults:
  - paper_tables
study: paper_tables_gpu
hydra:
  sweeper:
    params:
      +experiment: "[paper,full],[paper,ablation_noMGAF],[paper,ablation_noDC],[paper,ablation_noRAMA],[paper,ablation_noDC_noRAMA],baseline_gan_paper,baseline_dcmcnet_paper,baseline_unet_paper"
      seed: 1,2,3
