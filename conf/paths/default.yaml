# Where things live. Absolute, from the repository root, so the job works
# from any working directory (hydra.job.chdir is false).
root_dir: ${project_root:}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/outputs          # every run, the MLflow store and its artifacts
output_dir: ${hydra:runtime.output_dir}     # this run's unique folder
work_dir: ${hydra:runtime.cwd}
