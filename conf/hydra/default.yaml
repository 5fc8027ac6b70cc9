# Run folders are unique even for jobs started in the same second
# (microseconds + pid, or the SLURM / torchrun job id shared by all ranks).
run:
  dir: ${paths.log_dir}/${task_name}/runs/${run_stamp:}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${run_stamp:}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  # Creates/migrates the MLflow SQLite store and the experiment once,
  # before the first (possibly parallel) job opens it.
  mlflow_store:
    _target_: src.utils.mlflow_store.PrepareMLflowStore
