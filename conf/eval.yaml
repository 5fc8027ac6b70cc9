# python -m src.eval ckpt_path=PATH [evaluate.methods=[...]] [data.*=... as in training]
# Evaluates a restoration checkpoint and the classic baselines through the
# whole pipeline on the test split of `data` (same data settings as training
# give the same test scenes). Without ckpt_path, drop `model` from the methods.
defaults:
  - _self_
  - data: synthetic
  - logger: mlflow
  - paths: default
  - hydra: default
  - decode@evaluate.decode: paper   # conf/decode/: one decode for every method (decode@evaluate.decode=strict: drop clipped pixels)

task_name: eval
study: shinyscan               # the MLflow experiment the evaluation run goes into
experiment_name: eval
seed: 42
ckpt_path: ???                 # a .ckpt, a training run folder, or "last" (newest training run)

evaluate:
  methods: [model, model_raw, model_npr, ps3, ps4, ps12, ps12_sat, me]
  max_scenes: null
  figure_scenes: 2
  device: null
  tile: 256
  overlap: 32
  self_ensemble: true          # as the main job's test: the mean over the 4 mirror images (false: one pass)
  order_ensemble: true         # ... and over the 2N orderings of the N-step stack (false: the mirrors only)
  keep_reliable: 1.5           # unclipped pixels with modulation >= this (grey levels) keep their captured frames
                               # (do no harm, src.models.period_scale); null: every pixel takes the model's output
