# python -m src.train  [+experiment=NAME] [hparams_search=optuna] [key=value ...]
# The defaults are the main job: the full MA-FusionNet (tiny preset) with MGAF
# on the built-in digital twin, sized to train, test and print the results
# table within 10 minutes on 2 CPU cores. docs/training.md has every knob.
defaults:
  - data: synthetic
  - model: mafusionnet_tiny
  - augment: mgaf
  - trainer: cpu
  - logger: mlflow
  - callbacks: default
  - paths: default
  - hydra: default
  - decode@evaluate.decode: paper   # conf/decode/: the test's decode rules (evaluate.decode.min_modulation=... to change one)
  - simulate: main             # the twin, camera periods 7-18 px; simulate=wide: the widened twin (conf/simulate/, docs/simulate.md)
  - _self_                     # after the groups: the settings below win over theirs
  - hparams_search: null       # after _self_: a search sets optimized_metric and evaluate
  - sweep: null                # sweep=paper_tables: the paper's study (conf/sweep/, docs/results.md)
  # experiment/ is deliberately not listed: select one with +experiment=NAME

task_name: train
study: shinyscan               # the MLflow experiment: one per study (study=ablations groups a sweep's runs)
experiment_name: main          # experiment configs set their own; the run's name and `experiment` tag
seed: 42
threads: null                  # torch.set_num_threads; null = torch's default (all cores)
train: true
test: true                     # the whole-pipeline test of `evaluate` on full test images
lightning_test: false          # also Lightning's test loop (the module's own test/* metrics; ~1 min more on the CPU)
ckpt_path: null                # a .ckpt, a run folder, or "last" (newest run of this task): resume
monitor:                       # what ModelCheckpoint keeps as "best" (and the pipeline test evaluates)
  metric: val/loss             # any logged val/* metric (docs/training.md, "Config groups")
  mode: min                    # min | max
optimized_metric: null         # set by hparams_search (the value Optuna optimises)

model:
  frames: N                    # N: the whole 3-step stack per forward | 1: frame by frame (the paper;
                               # +experiment=paper sets it)

# Whole-pipeline test on full test images after training (src/eval.py).
evaluate:
  enabled: true
  methods: [model_fit, model, model_raw, model_npr, ps3, ps3_fit, ps4, ps12, ps12_sat, me]
  max_scenes: null             # null = the whole test split
  figure_scenes: 2             # scenes whose maps go into the figures
  device: null                 # null = cuda when available
  tile: 256
  overlap: 32
  self_ensemble: true          # restore each test image as the mean over its 4 mirror images (EDSR+'s self-ensemble;
                               # 4x the inference; docs/training.md)
  order_ensemble: true         # ... and over the 6 orderings of the 3-step stack that are 3-step stacks again (shifted or
                               # negated phase; FringeRestorer.order_ensemble): 24 passes with self_ensemble
  keep_reliable: 1.5           # unclipped pixels with modulation >= this (grey levels) keep their captured frames
                               # (do no harm, src.models.do_no_harm); null: every pixel takes the model's output
  suites: null                 # {name: folder of scan folders}: the best checkpoint is also tested on these
                               # (src.evaluation.suites; e.g. '{pathtraced_256: data/suites/pathtraced_validation/256x256}'),
                               # logged as test_suite/<name>/<method>/<metric>
  suite_options:               # as python -m src.eval's suite_options (the model at python -m src.reconstruct's defaults)
    classic: [ps3, ps4, ps12]
    classic_decode: paper
    refined_classic: true      # also classic 3-step with the default phase refinement (ps3_fit)
    unsure: false              # true: a second, ungated restoration per scan to measure the confidence rule
    depth: true                # depth MAE and SSIM too (scans with a calibration and truth depth)
    model: null
