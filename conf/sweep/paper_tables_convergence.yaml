# @package _global_
# How far below convergence the study's budget stops: the full net, one seed, at 4x the budget
# (120 epochs), into the same study; docs/results.md shows it as its own rows and curve.
#   python -m src.train sweep=paper_tables_convergence
defaults:
  - paper_tables
trainer:
  max_epochs: 120
hydra:
  sweeper:
    params:
      +experiment: full
      seed: 1
