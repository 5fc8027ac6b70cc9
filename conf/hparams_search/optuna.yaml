# @package _global_
# python -m src.train hparams_search=optuna [hydra.sweeper.n_trials=20]
# Sweeps the learning rate and the loss weights (paper eq. 12), minimising the
# validation phase error of the restored fringes.
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: val/aae_ref12
evaluate:
  enabled: false               # only the validation metric counts here

hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    storage: null
    study_name: mafusionnet_lr_loss
    n_jobs: 1
    direction: minimize
    n_trials: 12
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 6
    params:
      model.optimizer.lr: tag(log, interval(1e-4, 5e-3))
      model.loss.mse: interval(0.5, 2.0)
      model.loss.ssim: interval(0.0, 2.0)
      model.loss.grad: interval(0.0, 2.0)
      model.loss.npr_weight: interval(0.0, 8.0)
