model_checkpoint:         # the best epoch on monitor.metric (what the pipeline test evaluates)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: epoch_{epoch:03d}
  monitor: ${monitor.metric}
  mode: ${monitor.mode}
  save_top_k: 1
  save_last: false
  auto_insert_metric_name: false
last_checkpoint:          # checkpoints/last.ckpt after every epoch: ckpt_path=last resumes from it
  # (Lightning's save_last only refreshes last.ckpt when a new best is saved)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  save_on_train_epoch_end: true  # at every epoch's end, even when validation runs only every n epochs
  enable_version_counter: false
rich_progress_bar:         # a time-boxed fit (trainer.max_time) shows its progress against the budget
  _target_: src.utils.callbacks.BudgetProgressBar
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
mlflow_run:
  # Stores the MLflow run id in every checkpoint, so a resume continues that run.
  _target_: src.utils.callbacks.RunIdInCheckpoint
budget_lr:
  # Cosine decay of the learning rate over max_time (or the step budget) for models without a
  # scheduler of their own (the CPU presets); a configured scheduler (the paper's StepLR) wins.
  _target_: src.utils.callbacks.BudgetCosineLR
  floor: 0.02
