_target_: lightning.pytorch.trainer.Trainer
default_root_dir: ${paths.output_dir}
min_epochs: 1
max_epochs: 12
max_time: null                 # "DD:HH:MM:SS": stop fitting after this wall time
accelerator: cpu
devices: 1
check_val_every_n_epoch: 1
log_every_n_steps: 10
num_sanity_val_steps: 0
deterministic: false
precision: 32-true
gradient_clip_val: 1.0
enable_model_summary: false
fast_dev_run: false            # true: one batch of train/val/test, no checkpoints or loggers (smoke test)
