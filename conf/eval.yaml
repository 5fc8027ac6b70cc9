# python -m src.eval ckpt_path=PATH [evaluate.methods=[...]] [data.*=... as in training]
# Evaluates a restoration checkpoint and the classic baselines through the
# whole pipeline on the test split of `data` (same data settings as training
# give the same test scenes). Without ckpt_path, drop `model` from the methods.
# suites='{name: folder, ...}': the checkpoint on folders of scan folders too, one table row per
# suite (docs/evaluation.md); `~data` leaves the test split out.
defaults:
  - _self_
  - data: synthetic
  - simulate: main             # the main job's twin: its test split (simulate=default, simulate=wide as trained)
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
  methods: [model_fit, model, model_raw, model_npr, ps3, ps3_fit, ps4, ps12, ps12_sat, me]
  max_scenes: null
  figure_scenes: 2
  device: null
  tile: 256
  overlap: 32
  self_ensemble: true          # as the main job's test: the mean over the 4 mirror images (false: one pass)
  order_ensemble: true         # ... and over the 2N orderings of the N-step stack (false: the mirrors only)
  keep_reliable: 1.5           # unclipped pixels with modulation >= this (grey levels) keep their captured frames
                               # (do no harm, src.models.do_no_harm); null: every pixel takes the model's output

suites: null                   # {name: folder of scan folders}: e.g. '{twin_256: data/suites/twin_rigs/256x256}'
                               # (python -m src.generate suite=rigs; renderer=pathtraced suite=validation)
suite_options:                 # how each suite scan is measured (src/evaluation/suites.py SuiteOptions)
  sequence: null               # the model's input sequence; null: the one it was trained on (main job: ps3).
                               # The model runs at python -m src.reconstruct's defaults
  classic: [ps3, ps4, ps12]    # classic baselines: the capture alone (no exposure fusion), the checkpoint's Gray rule
  classic_decode: paper        # conf/decode/ option of the classic decodes (B >= 1.5, clipped pixels kept, no phase refinement)
  refined_classic: true        # also classic 3-step with reconstruct's default phase refinement (ps3_fit: no network)
  unsure: true                 # measure the confidence rule (a second, ungated restoration per scan)
  depth: false                 # true: depth MAE and SSIM too (scans with a calibration and truth depth)
  model: null                  # reconstruct options over its defaults, e.g. {self_ensemble: false, order_ensemble: false}
