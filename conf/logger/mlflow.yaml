# MLflow 3 refuses plain file stores: a local SQLite file by default.
# Team server: logger.mlflow.tracking_uri=http://mlflow.example:5000 (or set
# MLFLOW_TRACKING_URI) and logger.mlflow.artifact_location=null so the
# server decides where artifacts go.
mlflow:
  _target_: lightning.pytorch.loggers.MLFlowLogger
  experiment_name: ${study}                               # one experiment per study
  run_name: ${experiment_name}-s${seed}-${now:%m%d-%H%M%S}  # experiment, seed and start time
  tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.log_dir}/mlflow.db}
  artifact_location: file://${paths.log_dir}/mlartifacts
  tags:                   # src.train adds role, study, seed, model, ablation switches and budget
    experiment: ${experiment_name}
    output_dir: ${paths.output_dir}
  log_model: false        # the best checkpoint is logged once, at the end, by src.train
  run_id: null            # set by ckpt_path=last to continue a killed run
