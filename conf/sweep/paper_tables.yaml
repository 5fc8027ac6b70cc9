# @package _global_
# The paper's study at CPU scale (docs/results.md): ablations (a)-(e) of paper table 3 and the
# GAN, DcMcNet-style and plain U-Net baselines, 3 seeds each, all under one training budget on
# the same data, tested on the twin's test split and the path-traced suite:
#   python -m src.generate renderer=pathtraced suite=validation        # once: the path-traced suite
#   python -m src.train sweep=paper_tables                             # 24 runs, ~80 min on 2 cores
#   python -m src.train sweep=paper_tables_convergence                 # one 120-epoch run, ~11 min
#   python -m src.report study=paper_tables publish=docs/results.md    # the tables, from MLflow
# The classic 3/4/12-step and multi-exposure rows come from the study's one baselines run.
# Paper scale on a GPU: sweep=paper_tables_gpu (docs/training.md, "The paper's scale on one GPU").
study: paper_tables
trainer:
  max_epochs: 30               # the budget of every net: 30 epochs of the same 26 steps each
  max_time: null               # epochs, not wall time: the same budget on any machine
  check_val_every_n_epoch: 5   # 6 points of the validation-loss curve
evaluate:
  suites:
    pathtraced_256: ${paths.data_dir}/suites/pathtraced_validation/256x256
  suite_options:               # the nets alone: reconstruct's phase refinement (one classic step for every net) is off
    model: {refine: none, clipped_share: null}  # and the shrink to the trained period is the plain anti-aliased one,
                               # so the suite columns compare the nets (what the two add: docs/evaluation.md)
    refined_classic: false

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      +experiment: full,ablation_noMGAF,ablation_noDC,ablation_noRAMA,ablation_noDC_noRAMA,baseline_gan,baseline_dcmcnet,baseline_unet
      seed: 1,2,3
