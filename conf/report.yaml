# python -m src.report
# The paper's tables from the MLflow runs: Table 1 (coverage per scene family
# and mean), Table 2 (depth MAE and SSIM per family, mean and std) and
# Table 3 (ablations), as Markdown, CSV and bar plots, logged as artifacts
# of a new "report" run.
defaults:
  - _self_
  - logger: mlflow
  - paths: default
  - hydra: default

task_name: report
experiment_name: report
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.log_dir}/mlflow.db}
mlflow_experiment: shinyscan   # where the training runs are
main_run: null                 # run id for Tables 1-2; null = the newest finished run of `table_experiments`
table_experiments: [full, main, paper]
methods: [model, model_npr, ps3, ps4, ps12, ps12_sat, me]
ablations:                     # Table 3 rows, newest finished run of each
  - ablation_noMGAF
  - ablation_noDC
  - ablation_noRAMA
  - ablation_noDC_noRAMA
  - full
