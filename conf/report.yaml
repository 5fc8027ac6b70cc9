# python -m src.report [study=NAME] [publish=docs/results.md] [filter="tags.budget = '...'"]
# The paper's tables from one study's MLflow runs (src/report.py): budget and convergence, Table 1
# (coverage), Table 2 (depth MAE and SSIM), Table 3 (ablations), the paper's figures beside ours,
# conclusions against the seed noise, the AAE heatmap per test scene; each cell the mean ± std over
# seeds, as Markdown, CSV and plots, logged as artifacts of a "report" run in <study>-reports.
defaults:
  - logger: mlflow
  - paths: default
  - hydra: default
  - _self_

task_name: report
study: shinyscan               # the MLflow experiment whose runs make the tables
experiment_name: report
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.log_dir}/mlflow.db}
filter: null                   # more MLflow search conditions, e.g. "tags.budget = 'max_epochs 30'"
publish: null                  # a Markdown file (e.g. docs/results.md): the report, its figures in figures/results/ beside it
suite: pathtraced_256          # the suite whose columns sit beside the twin's (the runs' evaluate.suites); null: none
convergence_metric: val/aae_ref12   # the validation curve of the budget section
# Tables 1-2: runs tagged with these experiments (one row per experiment and budget), their outputs `methods`
table_experiments: [full, main, paper, baseline_gan, baseline_dcmcnet, baseline_unet]
methods: [model, model_raw, ps3, ps4, ps12, ps12_sat, me]
ablations:                     # Table 3 rows: every finished run of each (one row per budget)
  - ablation_noMGAF
  - ablation_noDC
  - ablation_noRAMA
  - ablation_noDC_noRAMA
  - full
reference: full                # the conclusions compare everything with this experiment
components:                    # component -> the ablation without it
  MGAF: ablation_noMGAF
  DC: ablation_noDC
  RAMA: ablation_noRAMA
  DC and RAMA: ablation_noDC_noRAMA
baseline_nets: [baseline_gan, baseline_dcmcnet, baseline_unet]
names:                         # row labels: experiments (their nets) and classic methods
  full: MA-FusionNet
  main: MA-FusionNet (main job)
  paper: MA-FusionNet (paper scale)
  baseline_gan: GAN (pix2pix)
  baseline_dcmcnet: DcMcNet-style
  baseline_unet: U-Net
  ablation_noMGAF: w/o MGAF
  ablation_noDC: w/o DC
  ablation_noRAMA: w/o RAMA
  ablation_noDC_noRAMA: w/o DC and RAMA
  ps3: classic 3-step
  ps4: classic 4-step
  ps12: classic 12-step
  ps12_sat: classic 12-step, saturation-aware
  me: multi-exposure
commands:                      # the commands that make a study, printed in its report's header
  paper_tables:
    - python -m src.generate renderer=pathtraced suite=validation
    - python -m src.train sweep=paper_tables
    - python -m src.train sweep=paper_tables_convergence
    - python -m src.report study=paper_tables publish=docs/results.md
  shinyscan:
    - python -m src.train
# The paper's figures (its real captures), by experiment for a net and by method for a classic one.
paper:
  table1_coverage: {ps3: 70.8, ps4: 79.9, ps12: 95.1, baseline_gan: 88.1, baseline_dcmcnet: 94.5, full: 98.4, main: 98.4, paper: 98.4}
  table2_depth_mae: {ps3: 0.1956, ps12: 0.0562, baseline_gan: 0.0897, baseline_dcmcnet: 0.0605, full: 0.0467, main: 0.0467, paper: 0.0467}
  table2_depth_ssim: {ps3: 0.3428, ps12: 0.8184, baseline_gan: 0.6858, baseline_dcmcnet: 0.7942, full: 0.8556, main: 0.8556, paper: 0.8556}
  # [MAE, SSIM] by the configurations its text defines: (a) w/o MGAF ... (e) full. Its table's
  # switch columns disagree with that text for (a) and (c); the rows are taken by letter.
  table3:
    ablation_noMGAF: [0.0613, 0.7634]
    ablation_noDC: [0.0611, 0.8129]
    ablation_noRAMA: [0.0792, 0.8291]
    ablation_noDC_noRAMA: [0.0893, 0.7335]
    full: [0.0484, 0.8632]

logger:
  mlflow:
    experiment_name: ${study}-reports      # reports beside, not among, the study's runs
    run_name: report-${now:%m%d-%H%M%S}
    tracking_uri: ${tracking_uri}
