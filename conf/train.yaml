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
  - _self_                     # after the groups: the settings below win over theirs
  - hparams_search: null       # after _self_: a search sets optimized_metric and evaluate
  # experiment/ is deliberately not listed: select one with +experiment=NAME

task_name: train
experiment_name: main          # experiment configs set their own; MLflow run name and tag
seed: 42
threads: null                  # torch.set_num_threads; null = torch's default (all cores)
train: true
test: true                     # the whole-pipeline test of `evaluate` on full test images
lightning_test: false          # also Lightning's test loop (the module's own test/* metrics; ~1 min more on the CPU)
ckpt_path: null                # a .ckpt, a run folder, or "last" (newest run of this task): resume
monitor:                       # what ModelCheckpoint keeps as "best" (and the pipeline test evaluates)
  metric: val/loss             # the training objective; val/aae_ref12 would keep the untrained net when
  mode: min                    # training adds points (its AAE counts each method's own points)
optimized_metric: null         # set by hparams_search (the value Optuna optimises)

model:
  frames: N                    # the whole 3-step stack per forward: ~2x cheaper on the CPU than the
                               # paper's frame-by-frame (+experiment=paper sets frames: 1)

# Whole-pipeline test on full test images after training (src/eval.py).
evaluate:
  enabled: true
  methods: [model, model_npr, ps3, ps4, ps12, ps12_sat, me]
  max_scenes: null             # null = the whole test split
  figure_scenes: 2             # scenes whose maps go into the figures
  device: null                 # null = cuda when available
  tile: 256
  overlap: 32
  self_ensemble: true          # restore each test image as the mean over its 4 mirror images (EDSR+'s self-ensemble;
                               # 4x the inference, seconds here): +1.1 points, -6 % AAE on the validation split
  order_ensemble: true         # ... and over the 6 orderings of the 3-step stack that are 3-step stacks again (shifted or
                               # negated phase; FringeRestorer.order_ensemble): 24 passes, ~30 s here
  keep_reliable: 1.5           # unclipped pixels with modulation >= this (grey levels) keep their captured frames
                               # (do no harm, src.models.period_scale); null: every pixel takes the model's output
  validity: modulation         # modulation (paper eq. 16-17: B >= 1.5 makes a point) | modulation_unsaturated (also drop clipped pixels)
  decode:                      # one decode for every method, network and classic alike
    min_modulation: 1.5        # paper's B = 1.5 (8-bit grey levels)
    min_gray_contrast: 2.0     # grey levels: a Gray bit whose pattern and inverse differ less is unreliable
    order_repair: true         # unreliable pixels take their fringe order from reliable neighbours
