model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: epoch_{epoch:03d}
  monitor: ${monitor.metric}
  mode: ${monitor.mode}
  save_top_k: 1
  save_last: true         # ckpt_path=last resumes from it
  auto_insert_metric_name: false
rich_progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
mlflow_run:
  # Stores the MLflow run id in every checkpoint, so a resume continues that run.
  _target_: src.utils.callbacks.RunIdInCheckpoint
