# python -m src.generate [n=N] [split=all|train|val|test] [out=DIR]      shards for training
# python -m src.generate scans=DIR n=8 split=test seed=0                 scan folders (shiny + diffuse)
# python -m src.generate sheet=PATH.png n=6                              contact sheet
# python -m src.generate renderer=pathtraced scans=DIR n=8 split=test    path-traced scan folders (docs/pathtraced.md)
# python -m src.generate renderer=pathtraced suite=validation            the cached path-traced test suite
# python -m src.generate suite=rigs                                      the cached twin suite at other rigs / sizes
# Simulator settings: conf/simulate/default.yaml (override e.g. simulate.camera.exposure=1.5).
# Documentation: docs/simulate.md.

defaults:
  - simulate: default
  - pathtraced: default
  - _self_
  - override hydra/hydra_logging: none
  - override hydra/job_logging: none

seed: 0
n: 100                 # samples (split=all: split 70/20/10 over train/val/test)
split: all             # train | val | test | all
size: [256, 256]       # [H, W] camera images
out: data/synthetic    # shard folder (resumable; a folder holding another dataset is refused)
shard_size: 32
render_batch: 4        # samples per renderer call
device: cpu            # cpu | cuda
noise: true
scans: null            # DIR: export n samples of `split` as scan folders instead of shards
sheet: null            # PATH.png: save a contact sheet of n samples of `split` instead
realism: 12            # print the realism check on this many test scenes (0: skip)
meshes: []             # user meshes (STL/PLY/OBJ): scenes show them instead of procedural objects
mesh_pose: random      # random | as_is (file coordinates are camera-frame mm)
threads: null          # torch CPU threads (null: torch's default)
renderer: fast         # fast (the training twin) | pathtraced (Mitsuba 3: scans= and suite= only)
suite: null            # NAME: build suites.NAME (renderer=fast) or pathtraced.suites.NAME (renderer=pathtraced)
# Fixed test suites of the fast twin: `python -m src.generate suite=NAME` writes each part as scan
# folders under root/<H>x<W>/ (suite.yaml: what it was rendered with) and keeps folders already
# written. The rigs' scene seed is not the training data's. Evaluation only (python -m src.eval suites=...,
# docs/evaluation.md): never train on them.
suites:
  rigs:                          # the twin at other camera sizes (rig scaled to the image)
    root: data/suites/twin_rigs
    split: test
    seed: 7
    parts:
      - {size: [256, 256], n: 8}
      - {size: [480, 640], n: 4}
      - {size: [1240, 1624], n: 3}
  own:                           # the main job's test scenes: the test split of conf/data/synthetic.yaml (its
    root: data/suites/twin_own   # scene count, size, seed and split) as scan folders, root/128x128/
    from_data: synthetic

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
