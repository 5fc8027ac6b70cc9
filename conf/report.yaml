# python -m src.report [study=NAME] [filter="tags.budget = '...'"]
# The paper's tables from one study's MLflow runs: Table 1 (coverage per
# scene family and mean), Table 2 (depth MAE and SSIM per family), Table 3
# (ablations), each cell the mean ± std over seeds, as Markdown, CSV and bar
# plots, logged as artifacts of a "report" run in the experiment <study>-reports.
defaults:
  - logger: mlflow
  - paths: default
  - hydra: default
  - _self_

task_name: report
study: shinyscan               # the MLflow experiment whose runs make the tables
experiment_name: report
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.log_dir}/mlflow.db}
filter: null                   # more MLflow search conditions, e.g. "tags.budget = 'max_epochs 45'"
table_experiments: [full, main, paper]   # Tables 1-2: runs tagged with these experiments (one row per budget)
methods: [model, model_npr, ps3, ps4, ps12, ps12_sat, me]
ablations:                     # Table 3 rows: every finished run of each (one row per budget)
  - ablation_noMGAF
  - ablation_noDC
  - ablation_noRAMA
  - ablation_noDC_noRAMA
  - full

logger:
  mlflow:
    experiment_name: ${study}-reports      # reports beside, not among, the study's runs
    run_name: report-${now:%m%d-%H%M%S}
    tracking_uri: ${tracking_uri}
